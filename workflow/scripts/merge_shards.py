"""Rule merge_shards: join one scene's frame-shard tables into the scene table."""
from gsrealblur.logs import script_logging
from gsrealblur.shards import merge_scene_shards

with script_logging(snakemake.log[0], f"merge_shards scene '{snakemake.params.scene}' {snakemake.params.table}"):
    merge_scene_shards(snakemake.params.scene, snakemake.params.table, list(snakemake.input.shards), snakemake.output.table,
                       min_registered_share=snakemake.params.min_registered_share)
