"""Benchmark on a GPU: 3DGS training steps/s, BPR seconds per frame at 1920x1080 and the paper's NAFNet at
batch 8 x 256^2, with gsplat's build (timed by ``bench/device_check.sh``, passed as ``--gsplat-build``) and
first call. Run by ``bench/device_check.sh`` on a GPU machine; runs on the CPU too (``--device cpu``,
smaller sizes with ``--quick``) to check the script.

Each section (gsplat, 3DGS per backend, NAFNet, BPR per backend) runs on its own: a failure is recorded
(``errors``) and the next section runs; results/bench/device.json and device.md (or the folder named by
``GSREALBLUR_BENCH_OUT``) are rewritten after every section, so a run cut short keeps what it measured.
Every number states the device it came from.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch
from output import write_results

from gsrealblur.tensors import describe_device, gsplat_importable, pick_backend


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def gaussian_cloud(n: int, device: torch.device, seed: int = 0) -> dict[str, torch.Tensor]:
    """Raw 3DGS parameters of ``n`` Gaussians in a slab 3-6 units in front of the origin camera (SH degree 3)."""
    from gsrealblur.splat.sh import num_sh_bases

    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=g) * torch.tensor([6.0, 3.5, 3.0]) - torch.tensor([3.0, 1.75, -3.0])
    raw = {"means": means, "quats": torch.randn(n, 4, generator=g), "scales": torch.log(torch.rand(n, 3, generator=g) * 0.02 + 0.005),
           "opacities": torch.randn(n, generator=g), "sh0": torch.rand(n, 1, 3, generator=g) - 0.5,
           "shN": torch.zeros(n, num_sh_bases(3) - 1, 3)}
    return {k: torch.nn.Parameter(v.to(device)) for k, v in raw.items()}


def gsplat_first_call(device: torch.device, build: dict) -> dict:
    """gsplat's state in this run: the build step's record (``build``: seconds, ok, reason, from
    bench/device_check.sh) and, when it imports, the seconds of loading the built extension and of a first
    rasterization at SH degree 3."""
    from gsrealblur.tensors import gsplat_unavailable_reason

    out = {"build": build, "gsplat": False, "load_s": None, "first_call_s": None}
    if device.type != "cuda":
        return {**out, "reason": "not on CUDA"}
    t0 = time.perf_counter()
    if not gsplat_importable():
        return {**out, "reason": gsplat_unavailable_reason()}
    load_s = time.perf_counter() - t0
    import gsplat

    p = gaussian_cloud(100, device)
    vm, K = torch.eye(4, device=device)[None], torch.tensor([[[100.0, 0, 32], [0, 100.0, 32], [0, 0, 1]]], device=device)
    t0 = time.perf_counter()
    gsplat.rasterization(p["means"], p["quats"], torch.exp(p["scales"]), torch.sigmoid(p["opacities"]), torch.cat([p["sh0"], p["shN"]], 1), vm, K, 64, 64, sh_degree=3)
    sync(device)
    return {**out, "gsplat": True, "version": gsplat.__version__, "load_s": load_s, "first_call_s": time.perf_counter() - t0}


def bench_3dgs(device: torch.device, backend: str, n: int, width: int, height: int, steps: int) -> dict:
    """Training steps/s of :class:`gsrealblur.splat.trainer.Trainer`'s step (render, loss, backward, Adam) on
    random Gaussians against a random target, densification off."""
    from gsrealblur.splat.gaussians import activated
    from gsrealblur.splat.losses import photometric_loss
    from gsrealblur.splat.rasterize import rasterize

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    params = gaussian_cloud(n, device)
    opt = torch.optim.Adam(params.values(), lr=1e-3, eps=1e-15)
    target = torch.rand(3, height, width, generator=torch.Generator().manual_seed(1)).to(device)[None]
    vm = torch.eye(4, device=device)[None]
    K = torch.tensor([[[0.8 * width, 0, width / 2], [0, 0.8 * width, height / 2], [0, 0, 1]]], device=device)
    times = []
    for i in range(steps + 2):
        sync(device)
        t0 = time.perf_counter()
        p = activated(params)
        img, _, meta = rasterize(p["means"], p["quats"], p["scales"], p["opacities"], p["colors"], vm, K, width, height, sh_degree=3, backend=backend)
        loss = photometric_loss(img.permute(0, 3, 1, 2), target, 0.2)
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        sync(device)
        if i >= 2:  # two warm-up steps
            times.append(time.perf_counter() - t0)
    peak = torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else None
    return {"gaussians": n, "width": width, "height": height, "backend": backend, "steps": steps, "steps_per_s": 1.0 / float(np.median(times)),
            "peak_gpu_mb": peak}


def bench_bpr(device: torch.device, backend: str, n: int, width: int, height: int, iterations: int, kernel_size: int) -> dict:
    """Seconds per BPR frame (``iterations`` Adam steps of the full objective, paper's kernel size)."""
    import tempfile

    from gsrealblur.bpr.objective import FrameObjective
    from gsrealblur.bpr.optimise import refine_frame
    from gsrealblur.bpr.scene import Camera, FrozenScene
    from gsrealblur.bpr.settings import BPRSettings
    from gsrealblur.splat.ply import save_ply

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    with tempfile.TemporaryDirectory() as tmp:
        ply = Path(tmp) / "scene.ply"
        save_ply(ply, {k: v.detach().cpu() for k, v in gaussian_cloud(n, torch.device("cpu")).items()})
        cam = Camera(width, height, 0.8 * width, 0.8 * width, width / 2, height / 2)
        scene = FrozenScene(ply, cam, backend, device)
    blurry = torch.rand(height, width, 3, generator=torch.Generator().manual_seed(2))
    s = BPRSettings(model="bpr", iterations=iterations, kernel_size=kernel_size, min_coverage=0.0, device=device.type, backend=backend)
    rot0, t0 = torch.eye(3), torch.zeros(3)
    warm = BPRSettings(model="bpr", iterations=1, kernel_size=kernel_size, min_coverage=0.0)
    refine_frame(FrameObjective(scene, blurry, rot0, t0, warm), warm, 1.0)  # warm-up (one forward + backward)
    sync(device)
    start = time.perf_counter()
    out = refine_frame(FrameObjective(scene, blurry, rot0, t0, s), s, 1.0)
    sync(device)
    seconds = time.perf_counter() - start
    return {"gaussians": n, "width": width, "height": height, "backend": backend, "iterations": out["iterations"], "kernel_size": kernel_size,
            "seconds_per_frame": seconds, "seconds_per_iteration": seconds / max(1, out["iterations"]),
            "peak_gpu_mb": torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else None}


def bench_nafnet(device: torch.device, batch: int, crop: int, steps: int, width: int, enc: list[int]) -> dict:
    """Iterations/s of a NAFNet training step (PSNR loss, AdamW) at ``batch`` x ``crop``^2."""
    from gsrealblur.deblur.nafnet import NAFNet, NAFNetConfig
    from gsrealblur.deblur.train import psnr_loss

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    model = NAFNet(NAFNetConfig(width=width, enc_blocks=enc, middle_blocks=1, dec_blocks=[1] * len(enc))).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, betas=(0.9, 0.999))
    x = torch.rand(batch, 3, crop, crop, device=device)
    y = torch.rand(batch, 3, crop, crop, device=device)
    times = []
    for i in range(steps + 2):
        sync(device)
        t0 = time.perf_counter()
        loss = psnr_loss(model(x), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sync(device)
        if i >= 2:
            times.append(time.perf_counter() - t0)
    return {"width": width, "enc_blocks": enc, "batch": batch, "crop": crop, "iterations_per_s": 1.0 / float(np.median(times)),
            "hours_for_200k": 200_000 * float(np.median(times)) / 3600, "peak_gpu_mb": torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else None}


def report(result: dict) -> None:
    """Write what has been measured so far (each section is saved as soon as it ends: a run cut short by
    its time limit keeps its numbers)."""
    rows = [f"| 3DGS training step ({r['backend']}, {r['gaussians']} Gaussians, {r['width']}x{r['height']}) | {r['steps_per_s']:.2f} steps/s | {r['peak_gpu_mb'] or 0:.0f} |"
            for r in result.get("train_3dgs", [])]
    rows += [f"| BPR frame ({r['backend']}, {r['gaussians']} Gaussians, {r['iterations']} its, kernel {r['kernel_size']}, {r['width']}x{r['height']}) | "
             f"{r['seconds_per_frame']:.2f} s/frame ({r['seconds_per_iteration'] * 1000:.0f} ms/it) | {r['peak_gpu_mb'] or 0:.0f} |" for r in result.get("refine_bpr", [])]
    if "train_deblur" in result:
        d = result["train_deblur"]
        rows.append(f"| NAFNet width {d['width']} {d['enc_blocks']}, batch {d['batch']} x {d['crop']}^2 | {d['iterations_per_s']:.2f} it/s "
                    f"({d['hours_for_200k']:.1f} h for 200k) | {d['peak_gpu_mb'] or 0:.0f} |")
    notes = [f"Device: {result['device']}; torch {result['torch']} (CUDA {result['cuda']}), Python {result['python']}."]
    c = result.get("gsplat", {})
    build = c.get("build") or {}
    if build:
        notes.append(f"gsplat build step: {'built' if build.get('ok') else 'FAILED'} in {build.get('seconds', float('nan')):.0f} s"
                     + ("" if build.get("ok") else f" ({build.get('reason', '')}): gsplat disabled for the rest of the run") + ".")
    if c.get("gsplat"):
        notes.append(f"gsplat {c['version']}: loading the built extension {c['load_s']:.1f} s, first call {c['first_call_s']:.2f} s.")
    elif c:
        notes.append(f"gsplat not used: {c.get('reason', '')}.")
    for section, error in result.get("errors", {}).items():
        notes.append(f"Section {section} FAILED: {error}")
    notes.append("Sections done: " + (", ".join(result.get("done", [])) or "none") + ".")
    write_results("device", result, ["what", "speed", "peak GPU MB"], rows, notes)


def run_section(result: dict, name: str, fn) -> None:
    """``fn()``, its failure recorded (type, message, last frame) instead of ending the run; the results so far
    written either way (``report``)."""
    import traceback

    try:
        fn()
        result.setdefault("done", []).append(name)
    except Exception as exc:  # one section's failure must not lose the others' numbers
        frame = traceback.extract_tb(exc.__traceback__)[-1]
        result.setdefault("errors", {})[name] = f"{type(exc).__name__}: {exc} ({Path(frame.filename).name}:{frame.lineno})"
        print(f"section {name} failed: {result['errors'][name]}", flush=True)
    report(result)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--quick", action="store_true", help="small sizes (a check of the script on the CPU, not a measurement)")
    parser.add_argument("--gsplat-build", type=Path, help="the build step's record (JSON: ok, seconds, reason), from bench/device_check.sh")
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    quick = args.quick
    build = {}
    if args.gsplat_build and args.gsplat_build.exists():
        try:
            build = json.loads(args.gsplat_build.read_text())
        except ValueError as exc:  # the build step's record must not stop the timings
            build = {"ok": False, "reason": f"unreadable record {args.gsplat_build}: {exc}"}
    result = {"benchmark": "device", "quick": args.quick, "device": describe_device(device), "torch": torch.__version__, "cuda": torch.version.cuda,
              "python": platform.python_version(), "machine": platform.platform(), "train_3dgs": [], "refine_bpr": []}
    run_section(result, "gsplat", lambda: result.update(gsplat=gsplat_first_call(device, build)))
    # gsplat first (the production path on CUDA), then the torch rasterizer on the same device with fewer
    # Gaussians and steps (it is the fallback, and much slower)
    backends = (["gsplat"] if pick_backend("auto", device, "bench") == "gsplat" else []) + ["torch"]
    size = (320, 180) if quick else (1920, 1080)
    gaussians = {"gsplat": 2000 if quick else 500_000, "torch": 2000 if quick else 100_000}
    for b in backends:
        run_section(result, f"train_3dgs/{b}", lambda b=b: result["train_3dgs"].append(
            bench_3dgs(device, b, gaussians[b], *size, 3 if quick else (20 if b == "gsplat" else 5))))
    run_section(result, "train_deblur", lambda: result.update(train_deblur=bench_nafnet(
        device, 2 if quick else 8, 64 if quick else 256, 2 if quick else 20, 8 if quick else 32, [1, 1] if quick else [1, 1, 1, 28])))
    for b in backends:
        run_section(result, f"refine_bpr/{b}", lambda b=b: result["refine_bpr"].append(
            bench_bpr(device, b, gaussians[b], *size, 3 if quick else (30 if b == "gsplat" else 5), 25 if quick else 101)))


if __name__ == "__main__":
    main()
