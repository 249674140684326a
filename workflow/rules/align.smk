# Alignment of the blurry frames: blur-aware pose refinement and the sharp renders at the refined poses.


rule refine_bpr:
    """Blur-aware pose refinement of one shard of the registered blurry frames in the frozen 3DGS model."""
    input:
        poses="results/scenes/{scene}/poses_initial.parquet",  # the merged table: the scene passed its registration check
        cameras="results/scenes/{scene}/cameras.parquet",
        sharp_poses="results/scenes/{scene}/sharp_poses.parquet",
        ply="results/scenes/{scene}/3dgs/scene.ply",
        gate="results/scenes/{scene}/3dgs/gate.json",
    output:
        poses="results/scenes/{scene}/shards/{shard}/poses_refined.parquet",
    params:
        scene="{scene}",
        shard="{shard}",
        settings=stage_settings("refine_bpr"),
        progress="results/scenes/{scene}/shards/{shard}/poses_refined.progress.parquet",  # per-frame resume after a kill
    log:
        "results/logs/refine_bpr/{scene}/{shard}.log",
    benchmark:
        "results/benchmarks/refine_bpr/{scene}/{shard}.tsv"
    threads: config["refine_bpr"]["num_threads"]
    resources:
        mem_mb=frame_stage_mem_mb("refine_bpr"),
        runtime=240,
        gpu=stage_gpus("refine_bpr"),
    conda:
        "../../envs/gsrealblur-gsplat.yaml"
    script:
        "../scripts/refine_bpr.py"


rule render:
    """Sharp counterpart, coverage and an inspection anaglyph for one shard of the refined frames."""
    input:
        refined="results/scenes/{scene}/shards/{shard}/poses_refined.parquet",
        poses="results/scenes/{scene}/poses_initial.parquet",
        cameras="results/scenes/{scene}/cameras.parquet",
        ply="results/scenes/{scene}/3dgs/scene.ply",
    output:
        renders=directory("results/scenes/{scene}/shards/{shard}/render"),
        table="results/scenes/{scene}/shards/{shard}/renders.parquet",
    params:
        scene="{scene}",
        settings=stage_settings("render"),
    log:
        "results/logs/render/{scene}/{shard}.log",
    benchmark:
        "results/benchmarks/render/{scene}/{shard}.tsv"
    threads: config["render"]["num_threads"]
    resources:
        mem_mb=frame_stage_mem_mb("render"),
        runtime=60,
        gpu=stage_gpus("render"),
    conda:
        "../../envs/gsrealblur-gsplat.yaml"
    script:
        "../scripts/render.py"


rule pose_benchmark:
    """The loss-term ablation on synthetic GS-Blur-style blur (sized in pixels or camera spacings): none / appearance / centroid / both."""
    input:
        sfm="results/scenes/{scene}/sfm",
        sharp_poses="results/scenes/{scene}/sharp_poses.parquet",
        cameras="results/scenes/{scene}/cameras.parquet",
        ply="results/scenes/{scene}/3dgs/scene.ply",
        # blur_source exact / both: the demo scene's ground truth and frames (the exact scene's ray caster)
        ground_truth=lambda w: exact_blur_truth(w.scene),
        frames=lambda w: f"results/scenes/{w.scene}/frames.parquet" if exact_pose_benchmark() else [],
    output:
        table="results/scenes/{scene}/pose_benchmark/errors.parquet",
        frames="results/scenes/{scene}/pose_benchmark/frames.parquet",  # every synthetic frame: blur px, registered or why not
        summary="results/scenes/{scene}/pose_benchmark/summary.parquet",
        counts="results/scenes/{scene}/pose_benchmark/summary.json",  # frames total / registered / per variant
        markdown="results/scenes/{scene}/pose_benchmark/summary.md",
    params:
        scene="{scene}",
        settings=stage_settings("pose_benchmark"),
        bpr=stage_settings("refine_bpr"),
        register=scene_settings("estimate_pose"),
        demo=lambda w: demo_settings(DEMO_PATH.match(SHEET.loc[w.scene, "sharp"])["name"]) if exact_pose_benchmark() and demo_ground_truth(w.scene) else {},
        work="results/scenes/{scene}/pose_benchmark/work",
    log:
        "results/logs/pose_benchmark/{scene}.log",
    benchmark:
        "results/benchmarks/pose_benchmark/{scene}.tsv"
    threads: config["refine_bpr"]["num_threads"]
    resources:
        mem_mb=frame_stage_mem_mb("pose_benchmark"),
        runtime=240,
        gpu=stage_gpus("pose_benchmark"),
    conda:
        "../../envs/gsrealblur-gsplat.yaml"
    script:
        "../scripts/pose_benchmark.py"
