"""Benchmark: 3DGS held-out PSNR against training wall time on the demo scene.

By default reads the training log of the last workflow build (results/scenes/demo/3dgs/train_log.parquet);
``--rerun`` trains again with config/config.yaml's settings (about 8 minutes on 2 cores) first.
Writes results/bench/train.json and train.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

import pandas as pd
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from output import write_results  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scene", default="demo")
    parser.add_argument("--rerun", action="store_true")
    args = parser.parse_args()
    scene_dir = ROOT / "results" / "scenes" / args.scene
    out_dir = scene_dir / "3dgs"
    if args.rerun:
        sys.path.insert(0, str(ROOT / "src"))
        from gsrealblur.config import stage_section
        from gsrealblur.splat.trainer import TrainSettings, train_scene

        config = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
        out_dir = ROOT / "results" / "bench" / "train_rerun"
        train_scene(args.scene, scene_dir / "sfm", pd.read_parquet(scene_dir / "sharp_poses.parquet"), out_dir, out_dir / "ckpt.pt",
                    TrainSettings.from_config(stage_section(config, "train_3dgs")), num_threads=config["train_3dgs"]["num_threads"])
    log = pd.read_parquet(out_dir / "train_log.parquet")
    gate = json.loads((out_dir / "gate.json").read_text())
    evals = log.dropna(subset=["holdout_psnr"])
    result = {
        "benchmark": "train_3dgs", "scene": args.scene, "machine": platform.platform(), "cpus": os.cpu_count(),
        "psnr_vs_time": [{"step": int(r.step), "elapsed_s": float(r.elapsed_s), "holdout_psnr": float(r.holdout_psnr), "gaussians": int(r.num_gaussians)} for r in evals.itertuples()],
        "final": gate, "steps_per_s": float(log.step.iloc[-1] / log.elapsed_s.iloc[-1]),
    }
    write_results("train", result, ["step", "training wall time (s)", "held-out PSNR (dB)", "Gaussians"],
                  [f"| {p['step']} | {p['elapsed_s']:.0f} | {p['holdout_psnr']:.2f} | {p['gaussians']} |" for p in result["psnr_vs_time"]])


if __name__ == "__main__":
    main()
