"""Benchmark: 3DGS held-out PSNR against training wall time on the demo scene.

By default reads the training log of the last workflow build (results/scenes/demo/3dgs/train_log.parquet
under ``--work``, default this clone); ``--rerun`` trains again with the config's settings (about 8 minutes
on 2 cores for the demo) first, into results/bench/train_rerun; ``--quick`` with it: 20 steps.
Writes results/bench/train.json and train.md.

    python bench/bench_train.py                 # the last build's log
    python bench/bench_train.py --rerun         # train the demo scene again, then read that log
"""

from __future__ import annotations

import json
import os
import platform
import shutil
from dataclasses import replace

import pandas as pd
from output import build_arguments, open_build, out_dir, write_results


def main(argv: list[str] | None = None) -> None:
    parser = build_arguments(__doc__)
    parser.add_argument("--rerun", action="store_true", help="train the scene again with the config's train_3dgs settings first")
    parser.add_argument("--quick", action="store_true", help="with --rerun: 20 steps (a check of the script, not a measurement)")
    args = parser.parse_args(argv)
    scene_dir, config = open_build(args.work, args.config, args.scene)
    train_dir = scene_dir / "3dgs"
    if args.rerun:
        from gsrealblur.config import stage_section
        from gsrealblur.splat.trainer import TrainSettings, train_scene

        settings = TrainSettings.from_config(stage_section(config, "train_3dgs"))
        if args.quick:
            settings = replace(settings, max_steps=20, eval_every=10, checkpoint_every=0)
        train_dir = out_dir() / "train_rerun"
        shutil.rmtree(train_dir, ignore_errors=True)
        train_scene(args.scene, scene_dir / "sfm", pd.read_parquet(scene_dir / "sharp_poses.parquet"), train_dir, train_dir / "ckpt.pt",
                    settings, num_threads=args.threads)
    log = pd.read_parquet(train_dir / "train_log.parquet")
    gate = json.loads((train_dir / "gate.json").read_text())
    evals = log.dropna(subset=["holdout_psnr"])
    result = {
        "benchmark": "train_3dgs", "scene": args.scene, "rerun": args.rerun, "quick": args.quick, "machine": platform.platform(), "cpus": os.cpu_count(),
        "psnr_vs_time": [{"step": int(r.step), "elapsed_s": float(r.elapsed_s), "holdout_psnr": float(r.holdout_psnr), "gaussians": int(r.num_gaussians)} for r in evals.itertuples()],
        "final": gate, "steps_per_s": float(log.step.iloc[-1] / log.elapsed_s.iloc[-1]),
    }
    write_results("train", result, ["step", "training wall time (s)", "held-out PSNR (dB)", "Gaussians"],
                  [f"| {p['step']} | {p['elapsed_s']:.0f} | {p['holdout_psnr']:.2f} | {p['gaussians']} |" for p in result["psnr_vs_time"]])


if __name__ == "__main__":
    main()
