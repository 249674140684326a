"""Benchmark: forward + backward time and peak memory of the CPU rasterizer (native C++ composite and the pure-torch
fused composite) against the number of
Gaussians and the resolution, with a straightforward tile-loop renderer as the reference in the same run.

Writes results/bench/raster.json and raster.md. Each configuration runs in its own process so that the
peak RSS is that configuration's.

    python bench/bench_raster.py
    python bench/bench_raster.py --quick    # 1,000 Gaussians at 160x120, each implementation (a check of the script)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time

import torch
from output import write_results


def scene(n: int, width: int, height: int, seed: int = 0):
    """Gaussians filling the view at depth 3-7 with sizes typical of a trained scene (~2-6 px)."""
    g = torch.Generator().manual_seed(seed)
    f = 0.8 * width
    z = 3 + 4 * torch.rand(n, generator=g)
    u = (torch.rand(n, generator=g) - 0.5) * width / f * 1.1
    v = (torch.rand(n, generator=g) - 0.5) * height / f * 1.1
    means = torch.stack([u * z, v * z, z], -1)
    quats = torch.randn(n, 4, generator=g)
    scales = (0.3 + torch.rand(n, 3, generator=g)) * 4.0 / f * z[:, None] * math.sqrt(30000 / n) * (width / 320)
    opac = 0.2 + 0.7 * torch.rand(n, generator=g)
    colors = torch.rand(n, 3, generator=g)
    K = torch.tensor([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])[None]
    return means, quats, scales, opac, colors, torch.eye(4)[None], K


def naive_rasterize(means, quats, scales, opacities, colors, viewmats, Ks, width, height, tile_size=16):
    """A straightforward tile loop: for every tile, find its Gaussians, sort them, composite (autograd)."""
    from gsrealblur.splat.rasterize import project_gaussians, quat_scale_to_covar

    covars = quat_scale_to_covar(quats, scales)
    m2d, cov2d, _, depth, valid = project_gaussians(means, covars, viewmats, Ks, width, height, 0.3, 0.01, 1e10)
    m2d, cov2d, depth, valid = m2d[0], cov2d[0], depth[0], valid[0]
    a, b, c = cov2d[:, 0, 0], cov2d[:, 0, 1], cov2d[:, 1, 1]
    det = (a * c - b * b).clamp(min=1e-12)
    conic = torch.stack([c / det, -b / det, a / det], -1)
    radius = 3.0 * torch.sqrt(torch.maximum(a, c)).detach()
    rows = []
    for ty in range(math.ceil(height / tile_size)):
        row = []
        for tx in range(math.ceil(width / tile_size)):
            x0, y0 = tx * tile_size, ty * tile_size
            hit = valid & (m2d[:, 0].detach() + radius > x0) & (m2d[:, 0].detach() - radius < x0 + tile_size) & (m2d[:, 1].detach() + radius > y0) & (m2d[:, 1].detach() - radius < y0 + tile_size)
            ids = torch.nonzero(hit).flatten()
            ids = ids[torch.argsort(depth[ids].detach())]
            yy, xx = torch.meshgrid(torch.arange(y0, y0 + tile_size) + 0.5, torch.arange(x0, x0 + tile_size) + 0.5, indexing="ij")
            dx = xx.reshape(-1, 1) - m2d[ids, 0][None]
            dy = yy.reshape(-1, 1) - m2d[ids, 1][None]
            power = -0.5 * (conic[ids, 0] * dx**2 + conic[ids, 2] * dy**2) - conic[ids, 1] * dx * dy
            alpha = torch.clamp_max(opacities[ids] * torch.exp(power), 0.99)
            alpha = torch.where((power <= 0) & (alpha >= 1 / 255), alpha, torch.zeros_like(alpha))
            T = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1 - alpha[:, :-1]], 1), 1)
            w = alpha * T * (T * (1 - alpha) > 1e-4)
            row.append((w @ colors[ids]).reshape(tile_size, tile_size, 3))
        rows.append(torch.cat(row, 1))
    return torch.cat(rows, 0)[:height, :width]


def run_one(n: int, width: int, height: int, impl: str, repeats: int) -> dict:
    from gsrealblur.splat.rasterize import rasterize

    torch.set_num_threads(int(os.environ.get("BENCH_THREADS", "2")))
    args = [t.requires_grad_() for t in scene(n, width, height)]
    fwd, bwd = [], []
    for _ in range(repeats + 1):  # first run warms up
        for t in args:
            t.grad = None
        t0 = time.perf_counter()
        if impl == "naive":
            img = naive_rasterize(*args, width, height)
        else:
            img = rasterize(*args, width, height, backend="torch", composite=impl)[0]
        t1 = time.perf_counter()
        img.sum().backward()
        t2 = time.perf_counter()
        fwd.append(t1 - t0)
        bwd.append(t2 - t1)
    return {"gaussians": n, "width": width, "height": height, "impl": impl, "forward_s": min(fwd[1:]), "backward_s": min(bwd[1:]),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="1,000 Gaussians at 160x120 per implementation (a check of the script, not a measurement)")
    parser.add_argument("--one", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        n, w, h, impl, rep = args.one
        print(json.dumps(run_one(int(n), int(w), int(h), impl, int(rep))))
        return
    small = [(n, 160, 120, impl) for impl in ("naive", "fused", "native") for n in (1000, 3000)]
    sweep = [(n, w, h, "native") for n, w, h in ((10000, 160, 120), (30000, 160, 120), (10000, 320, 240), (30000, 320, 240),
                                                  (100000, 320, 240), (30000, 640, 480), (100000, 640, 480))]
    configs = small + [(3000, 160, 120, "autograd"), (30000, 320, 240, "fused"), (100000, 640, 480, "fused")] + sweep
    if args.quick:
        configs = [c for c in small if c[0] == 1000]
    rows = []
    for n, w, h, impl in configs:
        rep = 2 if impl == "naive" or n >= 100000 else 3
        out = subprocess.run([sys.executable, __file__, "--one", str(n), str(w), str(h), impl, str(rep)], capture_output=True, text=True)
        if out.returncode != 0:
            print(out.stderr[-3000:], file=sys.stderr)
            raise SystemExit(f"{n} Gaussians {w}x{h} {impl} failed")
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"{impl:8s} {n:6d} Gaussians {w}x{h}: forward {row['forward_s']:.3f} s, backward {row['backward_s']:.3f} s, peak {row['peak_rss_mb']:.0f} MB", flush=True)
    ratios = {}
    for impl in ("native", "fused"):
        for n in (1000, 3000):
            ref = next((r for r in rows if r["impl"] == "naive" and r["gaussians"] == n), None)
            new = next((r for r in rows if r["impl"] == impl and r["gaussians"] == n and r["width"] == 160), None)
            if ref and new:
                ratios[f"{impl} {n}@160x120"] = (ref["forward_s"] + ref["backward_s"]) / (new["forward_s"] + new["backward_s"])
    result = {"benchmark": "raster", "quick": args.quick, "threads": int(os.environ.get("BENCH_THREADS", "2")), "machine": platform.platform(), "cpus": os.cpu_count(),
              "rows": rows, "speedup_vs_naive_tile_loop": ratios}
    write_results("raster", result, ["impl", "Gaussians", "size", "forward (s)", "backward (s)", "peak RSS (MB)"],
                  [f"| {r['impl']} | {r['gaussians']} | {r['width']}x{r['height']} | {r['forward_s']:.3f} | {r['backward_s']:.3f} | {r['peak_rss_mb']:.0f} |" for r in rows],
                  ["Speed-up over the naive tile loop (forward + backward): " + ", ".join(f"{k}: {v:.1f}x" for k, v in ratios.items())])


if __name__ == "__main__":
    main()
