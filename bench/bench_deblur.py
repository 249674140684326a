"""Benchmark: NAFNet training throughput (iterations/s, images/s) and peak memory at 256 crops, and inference
seconds per megapixel, for the demo model and the paper-size model (width 32, [1,1,1,28] / 1 / [1,1,1,1]).

Each configuration runs in its own process (peak RSS is that configuration's). Writes
results/bench/deblur.json and deblur.md.

    python bench/bench_deblur.py
    python bench/bench_deblur.py --quick    # the demo model, batch 2 x 64^2 (a check of the script)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

import torch
from output import write_results

MODELS = {
    "demo": {"width": 8, "enc_blocks": [1, 1], "middle_blocks": 1, "dec_blocks": [1, 1]},
    "paper": {"width": 32, "enc_blocks": [1, 1, 1, 28], "middle_blocks": 1, "dec_blocks": [1, 1, 1, 1]},
}


def run_one(model_name: str, batch: int, crop: int, steps: int, infer_size: tuple[int, int] = (720, 1280)) -> dict:
    from gsrealblur.deblur.nafnet import NAFNet, NAFNetConfig, count_parameters
    from gsrealblur.deblur.train import psnr_loss

    torch.set_num_threads(int(os.environ.get("BENCH_THREADS", "2")))
    torch.manual_seed(0)
    model = NAFNet(NAFNetConfig(**MODELS[model_name]))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, betas=(0.9, 0.999))
    x, y = torch.rand(batch, 3, crop, crop), torch.rand(batch, 3, crop, crop)
    times = []
    for i in range(steps + 1):  # the first step warms up
        t0 = time.perf_counter()
        loss = psnr_loss(model(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    step = sum(times[1:]) / steps
    model.eval()
    img = torch.rand(1, 3, *infer_size)
    with torch.no_grad():
        model(img[..., :256, :256])
        t0 = time.perf_counter()
        model(img)
        infer = time.perf_counter() - t0
    return {"model": model_name, "parameters": count_parameters(model), "batch": batch, "crop": crop, "seconds_per_iteration": step,
            "iterations_per_s": 1 / step, "images_per_s": batch / step, "inference_s_per_megapixel": infer / (infer_size[0] * infer_size[1] / 1e6),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="the demo model at batch 2 x 64^2, inference at 180x320 (a check of the script)")
    parser.add_argument("--one", nargs=6, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        m, b, c, s, ih, iw = args.one
        print(json.dumps(run_one(m, int(b), int(c), int(s), (int(ih), int(iw)))))
        return
    configs = [("demo", 8, 256, 5), ("paper", 8, 256, 2), ("demo", 4, 96, 10)]
    infer = (180, 320) if args.quick else (720, 1280)
    if args.quick:
        configs = [("demo", 2, 64, 2)]
    rows = []
    for m, b, c, s in configs:
        out = subprocess.run([sys.executable, __file__, "--one", m, str(b), str(c), str(s), *map(str, infer)], capture_output=True, text=True)
        if out.returncode != 0:
            print(out.stderr[-3000:], file=sys.stderr)
            raise SystemExit(f"{m} batch {b} crop {c} failed")
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"{m:5s} batch {b} x {c}^2: {row['seconds_per_iteration']:.3f} s/it ({row['images_per_s']:.1f} images/s), "
              f"inference {row['inference_s_per_megapixel']:.2f} s/MP, peak {row['peak_rss_mb']:.0f} MB", flush=True)
    result = {"benchmark": "deblur", "quick": args.quick, "inference_size": list(infer), "threads": int(os.environ.get("BENCH_THREADS", "2")), "machine": platform.platform(), "cpus": os.cpu_count(), "rows": rows}
    write_results("deblur", result, ["model", "parameters", "batch x crop", "s / iteration", "iterations/s", "images/s", "inference s / MP", "peak RSS (MB)"],
                  [f"| {r['model']} | {r['parameters'] / 1e6:.2f} M | {r['batch']} x {r['crop']}² | {r['seconds_per_iteration']:.3f} | {r['iterations_per_s']:.2f} | "
              f"{r['images_per_s']:.1f} | {r['inference_s_per_megapixel']:.2f} | {r['peak_rss_mb']:.0f} |" for r in rows])


if __name__ == "__main__":
    main()
