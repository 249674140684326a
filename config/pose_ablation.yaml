# The refinement ablation at two starts (docs/benchmarks.md): the pose benchmark with 8 held-out views x 3
# blurs = 24 synthetic paths of 64 poses each, each made into two frames (3DGS renders and the demo's exact scene: 48),
# every frame refined from its registered pose and from a
# worse one (turned 0.4 deg and moved 0.3 camera spacings in random directions), with the trajectory model
# fitted by Adam at 30 iterations beside the five variants, each path blurred twice: from the 3DGS model and by ray
# casting the demo's own scene (blur_source: both). Laid over config/config.yaml (only these keys change):
#   snakemake --cores 2 --configfile config/config.yaml config/pose_ablation.yaml -- results/scenes/demo/pose_benchmark/summary.md
# The tables are results/scenes/demo/pose_benchmark/summary.{md,parquet} (every frame's errors in
# errors.parquet). About an hour on 2 CPU cores after a demo build (half with blur_source: renders) (estimated from the seconds per frame in
# docs/benchmarks.md, not timed as a whole); a plain `snakemake` afterwards
# reruns the rule with the shipped settings.
pose_benchmark:
  views: 8
  blurs_per_view: 3
  samples: 64
  initial_offset_spacing: 0.3
  initial_offset_deg: 0.4
  trajectory_iterations: [30]
  blur_source: both
