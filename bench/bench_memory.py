"""Benchmark: peak host memory (RSS) of 3DGS training and of the NAFNet loader against frame count and size,
extrapolated to ``config/paper.yaml`` (300 frames of 3840x2160) and compared with the rules' declared
``mem_mb`` (``gsrealblur.memory``).

Each point runs in a fresh process: N frames of W x H are written as PNG, read the way ``load_scene`` reads
them (``io.read_image_uint8``), and a few training steps of :class:`gsrealblur.splat.trainer.Trainer` run on
the CPU (``GAUSSIANS`` Gaussians, the same in every point, so that only the frames change). The NAFNet
point decodes N pairs into :class:`gsrealblur.deblur.data.PairCache` (memory and disk modes) and draws
a few batches. Peak RSS is ``ru_maxrss`` of that process.

Fits per resolution: RSS = a + b x (frames x bytes per uint8 frame); b is the host memory per extra frame in
units of its uint8 size (target <= 1.1). a grows with the pixels of one frame (the step's working memory):
a = base + c x pixels. The extrapolation to paper.yaml is base + c x 4K pixels + 300 x 4K uint8 frames +
the Gaussians of paper.yaml's densification cap held on the host (CPU training).

Writes results/bench/memory.json and memory.md. ``--quick``: fewer, smaller points with 2,000 Gaussians (a
check of the script, not a measurement: its extrapolation means nothing).

    python bench/bench_memory.py
    python bench/bench_memory.py --quick
    python bench/bench_memory.py --summarise results/bench/memory_points.json   # the summary again from saved points
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml
from output import ROOT, out_dir, write_results

GAUSSIANS = 20_000
STEPS = 3


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def write_frames(folder: Path, n: int, width: int, height: int, seed: int = 0) -> list[Path]:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    paths = []
    for i in range(n):
        img = np.roll(base, 7 * i, axis=1)
        paths.append(folder / f"{i:06d}.png")
        cv2.imwrite(str(paths[-1]), img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    return paths


def child_3dgs(n: int, width: int, height: int, tmp: Path, gaussians: int = GAUSSIANS) -> dict:
    """In a fresh process: load n frames as uint8 views, train STEPS steps; peak RSS before and after."""
    import torch

    from gsrealblur.io import read_image_uint8
    from gsrealblur.splat.strategy import DensifySettings
    from gsrealblur.splat.trainer import SceneData, Trainer, TrainSettings, View
    from gsrealblur.tensors import set_torch_threads

    set_torch_threads(2)
    paths = write_frames(tmp / "frames", n, width, height)
    rng = np.random.default_rng(1)
    points = np.stack([rng.uniform(-3, 3, gaussians), rng.uniform(-1.7, 1.7, gaussians), rng.uniform(3, 6, gaussians)], -1)
    colors = rng.uniform(0, 1, (gaussians, 3)).astype(np.float32)
    before = peak_rss_mb()
    K = torch.tensor([[0.8 * width, 0, width / 2], [0, 0.8 * width, height / 2], [0, 0, 1]], dtype=torch.float32)
    views = [View(p.name, i, torch.from_numpy(read_image_uint8(p)), torch.eye(4), K) for i, p in enumerate(paths)]
    data = SceneData(views[1:], views[:1], points, colors, width, height, 1.0)
    loaded = peak_rss_mb()
    s = TrainSettings(max_steps=STEPS, sh_degree=3, sh_degree_interval=1, eval_every=10**6, checkpoint_every=0, log_every=10**6, device="cpu",
                      densify=DensifySettings(refine_start=10**6))
    trainer = Trainer(data, s, "bench")
    trainer.train()
    return {"frames": n, "width": width, "height": height, "frame_bytes": width * height * 3, "host_frame_bytes": data.host_bytes(),
            "rss_before_frames_mb": before, "rss_frames_loaded_mb": loaded, "peak_rss_mb": peak_rss_mb(), "gaussians": gaussians, "steps": STEPS}


def child_nafnet(n: int, width: int, height: int, tmp: Path, cache: str) -> dict:
    """In a fresh process: decode n pairs into the NAFNet loader's cache and draw batches; peak RSS."""
    from gsrealblur.deblur.data import PairCache, PairRecord

    blurry = write_frames(tmp / "blurry", n, width, height, seed=2)
    sharp = write_frames(tmp / "sharp", n, width, height, seed=3)
    pairs = [PairRecord(b.name, b, s) for b, s in zip(blurry, sharp)]
    before = peak_rss_mb()
    kwargs = {"mode": cache, "cache_dir": tmp / "cache"} if cache == "disk" else {"mode": "memory"}
    data = PairCache(pairs, **kwargs)
    rng = np.random.default_rng(0)
    for _ in range(32):
        data.random_crop(256, rng)
    return {"frames": n, "width": width, "height": height, "cache": cache, "pair_bytes": 2 * width * height * 3,
            "rss_before_mb": before, "peak_rss_mb": peak_rss_mb(),
            "host_bytes": int(data.host_bytes()) if hasattr(data, "host_bytes") else None}


def run_child(kind: str, *args) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", json.dumps([kind, *args])], capture_output=True, text=True,
                         env=dict(os.environ, GSREALBLUR_BENCH_CHILD="1"))
    if out.returncode != 0:
        raise RuntimeError(f"benchmark point {kind} {args} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_points(specs, workers: int = 1):
    """Benchmark points (``run_child`` argument tuples), ``workers`` at a time; yields their results in the order given."""
    if workers <= 1:
        for spec in specs:
            yield run_child(*spec)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(workers) as pool:
        yield from pool.map(lambda spec: run_child(*spec), list(specs))


def fit_line(x: list[float], y: list[float]) -> tuple[float, float]:
    slope, intercept = np.polyfit(np.asarray(x, float), np.asarray(y, float), 1)
    return float(slope), float(intercept)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--quick", action="store_true", help="fewer, smaller points (a check of the script, not a measurement)")
    parser.add_argument("--summarise", metavar="JSON", help="recompute the summary from saved points (results/bench/memory_points.json)")
    args = parser.parse_args(argv)
    if args.child:
        kind, *rest = json.loads(args.child)
        with tempfile.TemporaryDirectory() as tmp:
            fn = child_3dgs if kind == "3dgs" else child_nafnet
            print(json.dumps(fn(*rest[:3], Path(tmp), *rest[3:])))
        return

    counts = [2, 4] if args.quick else [20, 40, 80]
    sizes = [(160, 90), (320, 180)] if args.quick else [(960, 540), (1920, 1080)]
    gaussians = 2_000 if args.quick else GAUSSIANS
    if args.summarise:  # recompute the fits and the extrapolation from a saved run's points
        saved = json.loads(Path(args.summarise).read_text())
        summarise(saved["points_3dgs"], saved["gaussian_points"], saved["points_nafnet"], saved.get("quick", False))
        return
    # --quick: two points at a time (each is its own process and measures its own peak; the full points run one by
    # one, so that two large ones never share the machine's memory)
    workers = 2 if args.quick else 1
    points = []
    for point in run_points([("3dgs", n, w, h, gaussians) for w, h in sizes for n in counts], workers):
        points.append(point)
        print(f"3DGS {point['frames']} frames {point['width']}x{point['height']}: peak RSS {point['peak_rss_mb']:.0f} MB", flush=True)
        save_points(points_3dgs=points, quick=args.quick)
    # host bytes per Gaussian (CPU training: parameters, gradients, Adam moments, activations, projection); NAFNet's loader
    more = list(run_points([("3dgs", counts[0], *sizes[0], 10 * gaussians)] + [("nafnet", n, *sizes[0], cache) for cache in ("memory", "disk") for n in counts], workers))
    gaussian_points = [points[0], more[0]]  # points[0]: counts[0] frames of sizes[0], `gaussians`
    nafnet = more[1:]
    for p in nafnet:
        print(f"NAFNet loader ({p['cache']}) {p['frames']} pairs {p['width']}x{p['height']}: peak RSS {p['peak_rss_mb']:.0f} MB", flush=True)
    save_points(points_3dgs=points, gaussian_points=gaussian_points, points_nafnet=nafnet, quick=args.quick)
    summarise(points, gaussian_points, nafnet, args.quick)


def save_points(**points) -> None:
    """The measured points so far, in results/bench/memory_points.json (``--summarise`` reads them back)."""
    folder = out_dir()
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "memory_points.json").write_text(json.dumps(points, indent=1))


def summarise(points: list[dict], gaussian_points: list[dict], nafnet: list[dict], quick: bool = False) -> None:
    """Fits, the extrapolation to paper.yaml and the comparison with the declared mem_mb; writes the results."""
    from gsrealblur import memory

    sizes = sorted({(p["width"], p["height"]) for p in points}, key=lambda wh: wh[0] * wh[1])
    fits = {}
    for w, h in sizes:
        pts = [p for p in points if (p["width"], p["height"]) == (w, h)]
        slope, intercept = fit_line([p["frames"] * p["frame_bytes"] / 2**20 for p in pts], [p["peak_rss_mb"] for p in pts])
        fits[f"{w}x{h}"] = {"per_frame_ratio": slope, "intercept_mb": intercept, "pixels": w * h}
    (pa_, fa), (pb, fb) = [(f["pixels"], f["intercept_mb"]) for f in fits.values()][:2]
    per_pixel_mb = (fb - fa) / (pb - pa_)
    base_mb = fa - per_pixel_mb * pa_
    few, many = gaussian_points
    per_gaussian_bytes = (many["peak_rss_mb"] - few["peak_rss_mb"]) * 2**20 / (many["gaussians"] - few["gaussians"])
    paper = yaml.safe_load((ROOT / "config" / "paper.yaml").read_text())
    frames_4k, w4k, h4k = int(paper["extract"]["sharp"]["max_frames"]), 3840, 2160
    max_gauss = int(paper["train_3dgs"]["densify"]["max_gaussians"])
    ratio = max(f["per_frame_ratio"] for f in fits.values())
    # the frames at no less than their uint8 size: a slope under 1 only means the step reused heap that
    # decoding had freed, which a longer run cannot count on
    extrapolated = (base_mb + per_pixel_mb * w4k * h4k + max(ratio, 1.0) * frames_4k * w4k * h4k * 3 / 2**20
                    + max_gauss * max(per_gaussian_bytes, 0.0) / 2**20)
    declared = memory.train_3dgs_mem_mb(frames_4k, w4k, h4k, max_gauss, "cpu")
    declared_cuda = memory.train_3dgs_mem_mb(frames_4k, w4k, h4k, max_gauss, "cuda")
    loader_fits = {}
    for cache in ("memory", "disk"):
        pts = [p for p in nafnet if p["cache"] == cache]
        slope, intercept = fit_line([p["frames"] * p["pair_bytes"] / 2**20 for p in pts], [p["peak_rss_mb"] for p in pts])
        loader_fits[cache] = {"per_pair_ratio": slope, "intercept_mb": intercept}

    gaussians = points[0].get("gaussians", GAUSSIANS)  # points saved before the count was recorded: the default
    result = {"benchmark": "memory", "quick": quick, "machine": os.uname().nodename, "gaussians": gaussians, "steps": STEPS, "points_3dgs": points, "fits_3dgs": fits,
              "base_mb": base_mb, "working_mb_per_megapixel": per_pixel_mb * 1e6, "host_bytes_per_gaussian": per_gaussian_bytes,
              "gaussian_points": gaussian_points,
              "paper": {"frames": frames_4k, "width": w4k, "height": h4k, "max_gaussians": max_gauss, "extrapolated_peak_mb": extrapolated,
                        "declared_mem_mb_cpu": declared, "declared_mem_mb_cuda": declared_cuda, "fits": extrapolated <= declared},
              "points_nafnet": nafnet, "fits_nafnet": loader_fits}
    rows = [f"| 3DGS, {p['frames']} x {p['width']}x{p['height']} | {p['frames'] * p['frame_bytes'] / 2**20:.0f} | {p['host_frame_bytes'] / 2**20:.0f} | {p['peak_rss_mb']:.0f} |" for p in points]
    rows += [f"| NAFNet loader ({p['cache']}), {p['frames']} pairs x {p['width']}x{p['height']} | {p['frames'] * p['pair_bytes'] / 2**20:.0f} | {(p['host_bytes'] or 0) / 2**20:.0f} | {p['peak_rss_mb']:.0f} |" for p in nafnet]
    notes = ["Host memory per extra frame (3DGS), in units of its uint8 size: " + ", ".join(f"{k}: {v['per_frame_ratio']:.3f}" for k, v in fits.items()) + " (target <= 1.1).",
             f"NAFNet loader per extra pair, in units of its uint8 size: memory cache {loader_fits['memory']['per_pair_ratio']:.3f}, disk cache {loader_fits['disk']['per_pair_ratio']:.3f}.",
             f"Step working memory {per_pixel_mb * 1e6:.0f} MB per megapixel, base {base_mb:.0f} MB ({gaussians} Gaussians, {STEPS} steps, CPU); "
             f"{per_gaussian_bytes:.0f} host bytes per Gaussian (SH degree 3; gsrealblur.memory declares {memory.GAUSSIAN_HOST_BYTES}).",
             f"paper.yaml (300 x 3840x2160, up to {max_gauss} Gaussians on the host; frames counted at >= 1.0x their uint8 size): extrapolated peak "
             f"{extrapolated / 1024:.1f} GiB; train_3dgs declares {declared / 1024:.1f} GiB on the CPU ({'fits' if extrapolated <= declared else 'DOES NOT FIT'}), "
             f"{declared_cuda / 1024:.1f} GiB with device cuda."]
    write_results("memory", result, ["what", "uint8 frames (MiB)", "held on the host (MiB)", "peak RSS (MiB)"], rows, notes)


if __name__ == "__main__":
    main()
