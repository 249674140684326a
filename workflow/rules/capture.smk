# Inputs: the synthetic demo capture and frame extraction.


rule demo_capture:
    """Render the embedded demo: a sharp (gimbal) and a blurry (handheld) video of a synthetic room."""
    output:
        sharp="results/demo/{demo}/sharp.mp4",
        blurry="results/demo/{demo}/blurry.mp4",
        ground_truth="results/demo/{demo}/ground_truth.parquet",
    params:
        settings=lambda w: demo_settings(w.demo),
    log:
        "results/logs/demo_capture/{demo}.log",
    benchmark:
        "results/benchmarks/demo_capture/{demo}.tsv"
    threads: 2
    resources:
        mem_mb=2000,
        runtime=30,
    conda:
        "../../envs/gsrealblur.yaml"
    script:
        "../scripts/demo_capture.py"


rule extract:
    """Decode both captures of a scene into PNG frames + frames.parquet (sharpness, held-out split)."""
    input:
        sharp=lambda w: scene_input(w.scene, "sharp"),
        blurry=lambda w: scene_input(w.scene, "blurry"),
    output:
        frames=directory("results/scenes/{scene}/frames"),
        table="results/scenes/{scene}/frames.parquet",
    params:
        scene="{scene}",
        settings=scene_settings("extract"),
    log:
        "results/logs/extract/{scene}.log",
    benchmark:
        "results/benchmarks/extract/{scene}.tsv"
    threads: 1
    resources:
        mem_mb=4000,
        runtime=60,
    conda:
        "../../envs/gsrealblur.yaml"
    script:
        "../scripts/extract.py"


rule check_capture:
    """Report on a scene's two captures before the heavy stages (frames, fps, resolution, rotation, codec,
    sharpness, brightness and colour ratio) with warnings saying what to refilm. Rule all asks for it; no
    stage takes it as input, so it never causes a rerun of anything else."""
    input:
        sharp=lambda w: scene_input(w.scene, "sharp"),
        blurry=lambda w: scene_input(w.scene, "blurry"),
    output:
        json="results/scenes/{scene}/capture_check.json",
        md="results/scenes/{scene}/capture_check.md",
    params:
        scene="{scene}",
        settings=stable(config.get("check_capture", {})),
        extract=lambda w: stable({k: v for k, v in scene_config(w.scene, "extract").items() if k in ("sharp", "held_out_every")}),  # frames kept for 3DGS
    log:
        "results/logs/check_capture/{scene}.log",
    benchmark:
        "results/benchmarks/check_capture/{scene}.tsv"
    priority: 100
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    conda:
        "../../envs/gsrealblur.yaml"
    script:
        "../scripts/check_capture.py"
