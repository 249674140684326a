"""Rule pose_benchmark: pose errors of synthetic blurry frames (from 3DGS renders and/or the demo's exact scene: pose_benchmark.blur_source) under the refinement variants (none, appearance, centroid, both, trajectory, and trajectory@N per pose_benchmark.trajectory_iterations)."""
import json
import shutil
from pathlib import Path

from gsrealblur.analysis.pose_benchmark import BenchmarkSettings, ExactBlur, frame_counts, run_pose_benchmark, summary_markdown, summary_table
from gsrealblur.bpr.refine import scene_scale_from_poses
from gsrealblur.bpr.settings import BPRSettings
from gsrealblur.io import CAMERAS_SCHEMA, FRAMES_SCHEMA, GROUND_TRUTH_SCHEMA, POSE_BENCH_ERRORS_SCHEMA, POSE_BENCH_FRAMES_SCHEMA, POSE_BENCH_SUMMARY_SCHEMA, SHARP_POSES_SCHEMA, atomic_path, read_table, write_table
from gsrealblur.logs import script_logging
from gsrealblur.sfm.register import RegisterSettings

with script_logging(snakemake.log[0], f"pose_benchmark scene '{snakemake.params.scene}'"):
    from gsrealblur.tensors import set_torch_threads

    set_torch_threads(snakemake.threads)
    sharp = read_table(snakemake.input.sharp_poses, SHARP_POSES_SCHEMA)
    work = Path(snakemake.params.work)
    settings = BenchmarkSettings.from_config(snakemake.params.settings)
    exact = None
    if "exact" in settings.sources() and snakemake.input.get("ground_truth"):  # a demo scene: its own scene's ray caster
        exact = ExactBlur(read_table(snakemake.input.ground_truth, GROUND_TRUTH_SCHEMA), read_table(snakemake.input.frames, FRAMES_SCHEMA), sharp,
                          snakemake.input.sfm, snakemake.params.demo)
    bench, frames = run_pose_benchmark(
        snakemake.params.scene, snakemake.input.sfm, sharp, read_table(snakemake.input.cameras, CAMERAS_SCHEMA), snakemake.input.ply,
        BPRSettings.from_config(snakemake.params.bpr), RegisterSettings.from_config(snakemake.params.register),
        settings, work, scene_scale_from_poses(sharp), num_threads=snakemake.threads, exact=exact,
    )
    write_table(bench, snakemake.output.table, POSE_BENCH_ERRORS_SCHEMA)
    write_table(frames, snakemake.output.frames, POSE_BENCH_FRAMES_SCHEMA)
    summary = summary_table(bench)
    write_table(summary, snakemake.output.summary, POSE_BENCH_SUMMARY_SCHEMA)
    counts = frame_counts(frames, bench, settings)
    with atomic_path(snakemake.output.counts) as tmp:
        tmp.write_text(json.dumps(counts, indent=2) + "\n")
    ran_on = f"{bench.device.iloc[0]}, rasterizer {bench.backend.iloc[0]}" if len(bench) else ""
    with atomic_path(snakemake.output.markdown) as tmp:
        tmp.write_text(summary_markdown(snakemake.params.scene, summary, ran_on, counts, frames))
    shutil.rmtree(work, ignore_errors=True)
