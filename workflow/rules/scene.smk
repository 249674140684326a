# Per-scene geometry: SfM of the sharp frames, localisation of the blurry frames, accuracy vs ground truth.


rule reconstruct:
    """SIFT + matching + GLOMAP (incremental fallback) on the sharp frames; undistort to PINHOLE."""
    input:
        frames="results/scenes/{scene}/frames.parquet",
    output:
        sfm=directory("results/scenes/{scene}/sfm"),
        cameras="results/scenes/{scene}/cameras.parquet",
        poses="results/scenes/{scene}/sharp_poses.parquet",
    params:
        scene="{scene}",
        settings=scene_settings("reconstruct"),
    log:
        "results/logs/reconstruct/{scene}.log",
    benchmark:
        "results/benchmarks/reconstruct/{scene}.tsv"
    threads: config["reconstruct"]["num_threads"]
    resources:
        mem_mb=8000,
        runtime=120,
    conda:
        "../../envs/gsrealblur.yaml"
    script:
        "../scripts/reconstruct.py"


rule estimate_pose:
    """Place one shard of the blurry frames in the sharp model: mode register (2D-3D matches + absolute pose into the
    fixed model) or joint (one GLOMAP model with the sharp frames, Sim(3)-aligned to the sharp model)."""
    input:
        frames="results/scenes/{scene}/frames.parquet",
        sfm="results/scenes/{scene}/sfm",
    output:
        poses="results/scenes/{scene}/shards/{shard}/poses_initial.parquet",
        undistorted=directory("results/scenes/{scene}/shards/{shard}/blurry_undistorted"),
        summary="results/scenes/{scene}/shards/{shard}/localisation.json",
    params:
        scene="{scene}",
        shard="{shard}",
        settings=scene_settings("estimate_pose"),
    log:
        "results/logs/estimate_pose/{scene}/{shard}.log",
    benchmark:
        "results/benchmarks/estimate_pose/{scene}/{shard}.tsv"
    threads: config["estimate_pose"]["num_threads"]
    resources:
        mem_mb=8000,
        runtime=120,
    conda:
        "../../envs/gsrealblur.yaml"
    script:
        "../scripts/estimate_pose.py"


rule pose_accuracy:
    """Sharp and initial blurry pose errors against the ground truth of a synthetic (demo) scene."""
    input:
        ground_truth=lambda w: demo_ground_truth(w.scene),
        frames="results/scenes/{scene}/frames.parquet",
        sharp_poses="results/scenes/{scene}/sharp_poses.parquet",
        blurry_poses="results/scenes/{scene}/poses_initial.parquet",
    output:
        metrics="results/scenes/{scene}/pose_accuracy.json",
        table="results/scenes/{scene}/pose_errors.parquet",
        markdown="results/scenes/{scene}/pose_accuracy.md",
    params:
        scene="{scene}",
    log:
        "results/logs/pose_accuracy/{scene}.log",
    benchmark:
        "results/benchmarks/pose_accuracy/{scene}.tsv"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=10,
    conda:
        "../../envs/gsrealblur.yaml"
    script:
        "../scripts/pose_accuracy.py"


rule train_3dgs:
    """3DGS on the undistorted sharp frames; held-out PSNR/SSIM and the scene gate (pass/fail, recorded)."""
    input:
        sfm="results/scenes/{scene}/sfm",
        sharp_poses="results/scenes/{scene}/sharp_poses.parquet",
    output:
        ply="results/scenes/{scene}/3dgs/scene.ply",
        holdout="results/scenes/{scene}/3dgs/holdout.parquet",
        gate="results/scenes/{scene}/3dgs/gate.json",
        train_log="results/scenes/{scene}/3dgs/train_log.parquet",
        plot=report("results/scenes/{scene}/3dgs/training.png", caption="../report/training.rst", category="3DGS"),
    params:
        scene="{scene}",
        settings=scene_settings("train_3dgs"),
        # not an output: survives a killed job so that the rerun resumes
        checkpoint="results/scenes/{scene}/3dgs_checkpoint.pt",
    log:
        "results/logs/train_3dgs/{scene}.log",
    benchmark:
        "results/benchmarks/train_3dgs/{scene}.tsv"
    threads: config["train_3dgs"]["num_threads"]
    resources:
        mem_mb=train_3dgs_mem_mb,
        runtime=720,
        gpu=stage_gpus("train_3dgs"),
    conda:
        "../../envs/gsrealblur-gsplat.yaml"
    script:
        "../scripts/train_3dgs.py"


rule bpr_accuracy:
    """Blurry-frame pose errors before and after BPR against a synthetic scene's exact ground truth."""
    input:
        ground_truth=lambda w: demo_ground_truth(w.scene),
        frames="results/scenes/{scene}/frames.parquet",
        sharp_poses="results/scenes/{scene}/sharp_poses.parquet",
        blurry_poses="results/scenes/{scene}/poses_initial.parquet",
        refined="results/scenes/{scene}/poses_refined.parquet",
    output:
        metrics="results/scenes/{scene}/bpr_accuracy.json",
        markdown="results/scenes/{scene}/bpr_accuracy.md",
    params:
        scene="{scene}",
    log:
        "results/logs/bpr_accuracy/{scene}.log",
    benchmark:
        "results/benchmarks/bpr_accuracy/{scene}.tsv"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=10,
    conda:
        "../../envs/gsrealblur.yaml"
    script:
        "../scripts/bpr_accuracy.py"


rule alignment:
    """Alignment in pixels against a synthetic scene's exact ground truth: optical flow and PSNR/SSIM of every refined
    pair's target (and of the render at its initial pose) against the true sharp image at the mean and mid exposure pose."""
    input:
        ground_truth=lambda w: demo_ground_truth(w.scene),
        frames="results/scenes/{scene}/frames.parquet",
        cameras="results/scenes/{scene}/cameras.parquet",
        sfm="results/scenes/{scene}/sfm",
        ply="results/scenes/{scene}/3dgs/scene.ply",
        poses_initial="results/scenes/{scene}/poses_initial.parquet",
        refined="results/scenes/{scene}/poses_refined.parquet",
        renders="results/scenes/{scene}/renders.parquet",
    output:
        table="results/scenes/{scene}/alignment.parquet",
        summary="results/scenes/{scene}/alignment.json",
        markdown=report("results/scenes/{scene}/alignment.md", caption="../report/alignment.rst", category="Alignment"),
    params:
        scene="{scene}",
        demo=lambda w: demo_settings(DEMO_PATH.match(SHEET.loc[w.scene, "sharp"])["name"]),
        hole_alpha=config["score"].get("hole_alpha", HOLE_ALPHA),
        backend=config["render"]["backend"],
        device=config["render"]["device"],
    log:
        "results/logs/alignment/{scene}.log",
    benchmark:
        "results/benchmarks/alignment/{scene}.tsv"
    threads: config["render"]["num_threads"]
    resources:
        mem_mb=2000,
        runtime=30,
    conda:
        "../../envs/gsrealblur-gsplat.yaml"
    script:
        "../scripts/alignment.py"
