# Frame shards: estimate_pose, refine_bpr, render and score run once per shard of a scene's blurry
# frames (results/scenes/{scene}/shards/{k}of{n}/); merge_shards joins each table for the scene.
from gsrealblur.shards import DEFAULT_MIN_REGISTERED_SHARE


rule merge_shards:
    """One scene's shard tables -> results/scenes/{scene}/{table}.parquet (poses_initial: also the registration share check)."""
    input:
        shards=shard_files("results/scenes/{scene}/shards/{shard}/{table}.parquet"),
    output:
        table="results/scenes/{scene}/{table}.parquet",
    wildcard_constraints:
        table="poses_initial|poses_refined|renders|scores",
    params:
        scene="{scene}",
        table="{table}",
        # the scene-level registration check, on the merged poses_initial only
        min_registered_share=lambda w: scene_config(w.scene, "estimate_pose").get("min_registered_share", DEFAULT_MIN_REGISTERED_SHARE) if w.table == "poses_initial" else None,
    log:
        "results/logs/merge_shards/{scene}/{table}.log",
    benchmark:
        "results/benchmarks/merge_shards/{scene}/{table}.tsv"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=10,
    conda:
        "../../envs/gsrealblur.yaml"
    script:
        "../scripts/merge_shards.py"
