"""Benchmark: the refinement ablation at two starts (issue 16) — none / appearance / centroid / both (BPR) /
trajectory, on GS-Blur-style synthetic blurry frames of a built scene, from the registered poses and from a
worse start (each registered pose pushed by a documented random offset, as the paper's less accurate
starts), against the path's mean and midpoint poses.

It runs the workflow's pose benchmark (``gsrealblur.analysis.pose_benchmark``) with more frames than the
demo's rule does (default 8 held-out views x 3 blurs, 64 renders per frame) and the offset start on, and
writes results/bench/pose_ablation.{json,md} (every frame's errors in the JSON; the summary per start,
reference and variant in the table: misalignment in pixels, pose errors, seconds per frame).

    python bench/bench_pose_ablation.py                  # the demo build in results/ (snakemake --cores 2 first)
    python bench/bench_pose_ablation.py --offset-spacing 0.3 --offset-deg 0.4 --views 8 --blurs 3
    python bench/bench_pose_ablation.py --trajectory-iterations 30    # also trajectory@30: the model with 30 iterations
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from output import build_arguments, stage_settings, start_on_build, write_results  # noqa: E402

from gsrealblur.analysis.pose_benchmark import VARIANTS, BenchmarkSettings, frame_counts, run_pose_benchmark, summary_markdown, summary_table  # noqa: E402
from gsrealblur.bpr.refine import scene_scale_from_poses  # noqa: E402
from gsrealblur.bpr.settings import BPRSettings  # noqa: E402
from gsrealblur.io import CAMERAS_SCHEMA, SHARP_POSES_SCHEMA, read_table  # noqa: E402
from gsrealblur.sfm.register import RegisterSettings  # noqa: E402

def positive_int(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"'{text}': expected a whole number of iterations >= 1")
    return int(text)


def main() -> None:
    ap = build_arguments(__doc__)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--blurs", type=int, default=3, help="synthetic blurry frames per held-out view")
    ap.add_argument("--samples", type=int, default=64, help="renders averaged per synthetic frame")
    ap.add_argument("--offset-spacing", type=float, default=0.3, help="worse start: camera-centre offset, x mean camera spacing")
    ap.add_argument("--offset-deg", type=float, default=0.4, help="worse start: rotation offset (degrees)")
    ap.add_argument("--trajectory-iterations", type=positive_int, nargs="*", default=[], help="extra variants trajectory@N: the trajectory model with N iterations")
    args = ap.parse_args()
    variants = {**VARIANTS, **{f"trajectory@{n}": {"model": "trajectory", "trajectory_iterations": n} for n in args.trajectory_iterations}}
    scene_dir, cfg = start_on_build(args)
    bench_cfg = stage_settings(cfg, "pose_benchmark")
    bench_cfg.update(views=args.views, blurs_per_view=args.blurs, samples=args.samples, initial_offset_spacing=args.offset_spacing, initial_offset_deg=args.offset_deg)
    settings = BenchmarkSettings.from_config(bench_cfg)
    sharp = read_table(scene_dir / "sharp_poses.parquet", SHARP_POSES_SCHEMA)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as work:
        errors, frames = run_pose_benchmark(args.scene, scene_dir / "sfm", sharp, read_table(scene_dir / "cameras.parquet", CAMERAS_SCHEMA), scene_dir / "3dgs" / "scene.ply",
                                            BPRSettings.from_config(stage_settings(cfg, "refine_bpr")), RegisterSettings.from_config(stage_settings(cfg, "estimate_pose")), settings, work,
                                            scene_scale_from_poses(sharp), num_threads=args.threads, variants=variants)
    summary = summary_table(errors)
    counts = frame_counts(frames, errors, settings, variants)
    ran_on = f"{errors.device.iloc[0]}, rasterizer {errors.backend.iloc[0]}" if len(errors) else ""
    header = ["start", "reference", "variant", "frames", "misalignment median (px)", "misalignment mean (px)", "translation mean (spacings)", "rotation mean (deg)",
              "reduction transl. / rot. vs none", "s per frame"]
    rows = []
    for _, r in summary.iterrows():
        base = summary[(summary.start == r.start) & (summary.reference == r.reference) & (summary.variant == "none")].iloc[0]
        red = "—" if r.variant == "none" else f"{1 - r.translation_spacing_mean / base.translation_spacing_mean:+.0%} / {1 - r.rotation_deg_mean / base.rotation_deg_mean:+.0%}"
        rows.append(f"| {r.start} | {r.reference} | {r.variant} | {r.frames} | {r.misalignment_px_median:.3f} | {r.misalignment_px_mean:.3f} | {r.translation_spacing_mean:.3f} | "
                    f"{r.rotation_deg_mean:.4f} | {red} | {r.seconds_mean:.1f} |")
    notes = [f"Scene {args.scene}; ran on {ran_on}, {args.threads} threads; {time.perf_counter() - t0:.0f} s in all. "
             f"{counts['registered']} of {counts['total']} synthetic frames registered ({args.views} views x {args.blurs} blurs, {args.samples} renders each, "
             f"blur {settings.blur_px[0]:g}-{settings.blur_px[1]:g} px). Worse start: each registered pose rotated by {args.offset_deg:g} deg and its centre moved by "
             f"{args.offset_spacing:g} mean camera spacings, in random directions. misalignment: mean image displacement of the view's SfM points (one per cell of "
             "an 8 x 6 grid) between the estimate and the reference pose; the trajectory variant's estimate is its path's mean pose."]
    result = {"scene": args.scene, "settings": {**bench_cfg, "blur_px": list(settings.blur_px)}, "counts": counts, "ran_on": ran_on,
              "summary": summary.to_dict(orient="records"), "errors": errors.drop(columns=["device", "backend"]).to_dict(orient="records"),
              "frames": frames.to_dict(orient="records"), "markdown": summary_markdown(args.scene, summary, ran_on, counts, frames)}
    write_results("pose_ablation", result, header, rows, notes)


if __name__ == "__main__":
    main()
