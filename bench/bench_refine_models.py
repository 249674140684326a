"""Benchmark: the refinement models on the demo's own blurry frames — BPR (the paper's) and the exposure-trajectory
model (``refine_bpr.model: trajectory``) — measured in pixels against the exact ground truth.

On a built demo scene (``snakemake --cores 2`` first), every registered blurry frame is refined from its
registered pose by each model (``bpr.refine.refine_scene``, settings from the config's ``refine_bpr`` with
``model`` switched), its target rendered (``bpr.render``), and the alignment rule's measure applied
(``analysis.alignment``: DIS optical flow median of the target against the exact sharp image at the
frame's mean and mid exposure pose, on the pair's undistorted grid; PSNR / SSIM over covered pixels).
Writes results/bench/refine_models.{json,md}: per model and reference, the median over pairs, and the
seconds per frame of the refinement on this machine. Work files go to a temporary folder.

    python bench/bench_refine_models.py                    # all 40 demo frames, bpr and trajectory
    python bench/bench_refine_models.py --frames 10 --models trajectory
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from output import build_arguments, stage_settings, start_on_build, write_results  # noqa: E402

from gsrealblur.analysis.alignment import AlignmentSettings, alignment_summary, scene_alignment  # noqa: E402
from gsrealblur.bpr.refine import refine_scene, scene_scale_from_poses  # noqa: E402
from gsrealblur.bpr.render import render_scene  # noqa: E402
from gsrealblur.bpr.settings import BPRSettings  # noqa: E402
from gsrealblur.capture.demo import scene_seed  # noqa: E402
from gsrealblur.io import (CAMERAS_SCHEMA, FRAMES_SCHEMA, GROUND_TRUTH_SCHEMA, POSES_INITIAL_SCHEMA, SHARP_POSES_SCHEMA, read_table)  # noqa: E402


def main() -> None:
    ap = build_arguments(__doc__)
    ap.add_argument("--models", nargs="+", default=["bpr", "trajectory"], choices=["bpr", "trajectory"])
    ap.add_argument("--frames", type=int, default=0, help="only this many registered frames, evenly spread (0: all)")
    args = ap.parse_args()
    scene_dir, cfg = start_on_build(args)
    base = BPRSettings.from_config(stage_settings(cfg, "refine_bpr"))
    initial = read_table(scene_dir / "poses_initial.parquet", POSES_INITIAL_SCHEMA)
    todo = initial[initial.status == "registered"].sort_values("index")
    if args.frames:
        todo = todo.iloc[np.unique(np.linspace(0, len(todo) - 1, args.frames).round().astype(int))]
    cameras = read_table(scene_dir / "cameras.parquet", CAMERAS_SCHEMA)
    frames = read_table(scene_dir / "frames.parquet", FRAMES_SCHEMA)
    gt = read_table(Path("results") / "demo" / args.scene / "ground_truth.parquet", GROUND_TRUTH_SCHEMA)
    ply = scene_dir / "3dgs" / "scene.ply"
    gate = json.loads((scene_dir / "3dgs" / "gate.json").read_text())
    scale = scene_scale_from_poses(read_table(scene_dir / "sharp_poses.parquet", SHARP_POSES_SCHEMA))
    demo = {**cfg["demo"], "seed": scene_seed(cfg["demo"]["seed"], args.scene)}
    result, rows = {"scene": args.scene, "frames": int(len(todo)), "models": {}}, []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for model in args.models:
            s = replace(base, model=model)
            t0 = time.perf_counter()
            refined = refine_scene(args.scene, todo, cameras, ply, gate, scale, s, tmp / f"{model}_refined.parquet", num_threads=args.threads)
            seconds = time.perf_counter() - t0
            renders = render_scene(args.scene, refined, todo, cameras, ply, tmp / f"{model}_render", tmp / f"{model}_renders.parquet", num_threads=args.threads)
            table = scene_alignment(args.scene, gt, frames, todo, refined, renders, cameras, ply, scene_dir / "sfm", demo,
                                    AlignmentSettings(hole_alpha=cfg["score"]["hole_alpha"]), tmp / f"{model}_alignment.parquet")
            summary = alignment_summary(table)
            per_frame = refined.loc[refined.status != "skipped", "seconds"]
            result["models"][model] = {"summary": summary, "seconds_total": seconds, "seconds_per_frame_mean": float(per_frame.mean()),
                                       "refined": int((refined.status == "refined").sum()), "flagged": int((refined.status == "flagged").sum()),
                                       "settings": {k: getattr(s, k) for k in ("model", "iterations", "trajectory_samples", "trajectory_iterations", "trajectory_downsample",
                                                                               "trajectory_lr_factor", "trajectory_order")}}
            for ref in ("mean", "mid"):
                for pose in ("initial", "refined"):
                    e = summary[ref][pose]
                    rows.append(f"| {model} | {ref} | {pose} | {e['pairs']} | {e['flow_median_px']:.3f} | {e['flow_p90_px']:.3f} | {e['psnr']:.2f} | {e['ssim']:.4f} | "
                                f"{per_frame.mean():.1f} |")
    header = ["model", "ground truth at", "target at", "pairs", "flow median (px)", "flow p90 (px)", "PSNR (dB)", "SSIM", "s per frame (refinement)"]
    notes = [f"Scene {args.scene}: {len(todo)} registered blurry frames, refined from their registered poses; CPU, {args.threads} threads. "
             "Medians over pairs of the per-pair median DIS flow magnitude (covered, textured pixels) against the exact sharp image at the mean / mid "
             "exposure pose (the alignment rule's measure). The trajectory model's target is rendered at its fitted path's mean pose."]
    write_results("refine_models", result, header, rows, notes)


if __name__ == "__main__":
    main()
