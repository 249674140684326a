# Curation and packing: scores and indicators, gates and manual review, patches, the dataset folder.
import os

from gsrealblur.curate.filter import HOLE_ALPHA


def review_file(scene):
    """The scene's manual decisions when the file exists (editing it reruns filter and pack only)."""
    path = f"{REVIEWS}/{scene}.tsv"
    return path if os.path.exists(path) else []


def sheet_lineage():
    """What the manifest records of each scene's sheet row (pack's lineage): its captures and notes, in sheet order."""
    return stable([{"scene": s, "sharp": str(SHEET.loc[s, "sharp"]), "blurry": str(SHEET.loc[s, "blurry"]),
                    "notes": str(SHEET.loc[s].get("notes", "") or "")} for s in SCENES])


rule score:
    """No-reference quality of one shard's renders (MUSIQ with local weights, else PIQE) and reliability indicators."""
    input:
        renders="results/scenes/{scene}/shards/{shard}/renders.parquet",
        refined="results/scenes/{scene}/shards/{shard}/poses_refined.parquet",
        sharp_poses="results/scenes/{scene}/sharp_poses.parquet",
        weights=optional_file("score", "weights"),  # MUSIQ checkpoint (score.weights; not per scene)
    output:
        scores="results/scenes/{scene}/shards/{shard}/scores.parquet",
    params:
        scene="{scene}",
        settings=stage_settings("score"),
        kernel=stage_settings("blur_kernel"),  # the blur measure, shared with blur_stats
    log:
        "results/logs/score/{scene}/{shard}.log",
    benchmark:
        "results/benchmarks/score/{scene}/{shard}.tsv"
    threads: config["score"]["num_threads"]
    resources:
        mem_mb=frame_stage_mem_mb("score", with_gaussians=False),
        runtime=60,
    conda:
        "../../envs/gsrealblur-learned.yaml"
    script:
        "../scripts/score.py"


rule filter:
    """Keep or reject every pair with all reasons that apply (gates + review decisions); cut patches."""
    input:
        refined="results/scenes/{scene}/poses_refined.parquet",
        scores="results/scenes/{scene}/scores.parquet",
        renders="results/scenes/{scene}/renders.parquet",
        gate="results/scenes/{scene}/3dgs/gate.json",
        reviews=lambda w: review_file(w.scene),
    output:
        pairs="results/scenes/{scene}/pairs.parquet",
        patches="results/scenes/{scene}/patches.parquet",
    params:
        scene="{scene}",
        settings=stable(config["filter"]),
        hole_alpha=config["score"].get("hole_alpha", HOLE_ALPHA),  # score's threshold, for the patches' hole share
    log:
        "results/logs/filter/{scene}.log",
    benchmark:
        "results/benchmarks/filter/{scene}.tsv"
    resources:
        mem_mb=2000,
        runtime=30,
    conda:
        "../../envs/gsrealblur.yaml"
    script:
        "../scripts/filter.py"


rule pack:
    """All scenes' kept pairs and patches -> results/dataset (manifest.parquet with lineage, README.md card, scene tables,
    figures), split into train/val/test by scene (two or more scenes) or by frames (one scene)."""
    input:
        pairs=expand("results/scenes/{scene}/pairs.parquet", scene=SCENES),
        patches=expand("results/scenes/{scene}/patches.parquet", scene=SCENES),
        scores=expand("results/scenes/{scene}/scores.parquet", scene=SCENES),
        refined=expand("results/scenes/{scene}/poses_refined.parquet", scene=SCENES),
        renders=expand("results/scenes/{scene}/renders.parquet", scene=SCENES),
        gates=expand("results/scenes/{scene}/3dgs/gate.json", scene=SCENES),
        # lineage: the extraction table, the undistorted camera and the SfM summary of each scene
        frames=expand("results/scenes/{scene}/frames.parquet", scene=SCENES),
        cameras=expand("results/scenes/{scene}/cameras.parquet", scene=SCENES),
        sfm=expand("results/scenes/{scene}/sfm", scene=SCENES),
        # scenes with ground truth (demo captures): the alignment in pixels, for the dataset card
        alignment=expand("results/scenes/{scene}/alignment.json", scene=DEMO_SCENES),
    output:
        dataset=directory("results/dataset"),
        holdout=report("results/report/holdout_psnr.png", caption="../report/holdout_psnr.rst", category="Dataset"),
        corrections=report("results/report/pose_corrections.png", caption="../report/pose_corrections.rst", category="Dataset"),
        blur=report("results/report/blur_distribution.png", caption="../report/blur_distribution.rst", category="Dataset"),
        reasons=report("results/report/reasons.png", caption="../report/reasons.rst", category="Dataset"),
        contact=report("results/report/contact_sheet.png", caption="../report/contact_sheet.rst", category="Dataset"),
    params:
        scenes=SCENES,
        alignment_scenes=DEMO_SCENES,
        sheet=sheet_lineage(),
        settings=stable(config["pack"]),
        hole_alpha=config["score"].get("hole_alpha", HOLE_ALPHA),  # score's threshold: the packed coverage masks
    log:
        "results/logs/pack/pack.log",
    benchmark:
        "results/benchmarks/pack/pack.tsv"
    resources:
        mem_mb=4000,
        runtime=60,
    conda:
        "../../envs/gsrealblur.yaml"
    script:
        "../scripts/pack.py"


rule review:
    """Interactive review page for one scene on 127.0.0.1 (not part of `all`): snakemake review --config scene=NAME."""
    input:
        pairs=lambda w: f"results/scenes/{config['scene']}/pairs.parquet" if "scene" in config else [],
    params:
        scene=config.get("scene", ""),
        port=config["review"]["port"],
        results="results",
        reviews=REVIEWS,
    conda:
        "../../envs/gsrealblur.yaml"
    script:
        "../scripts/review.py"
