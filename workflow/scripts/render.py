"""Rule render: sharp counterparts at the refined poses."""
from gsrealblur.io import POSES_REFINED_SCHEMA
from gsrealblur.bpr.render import render_scene
from gsrealblur.io import CAMERAS_SCHEMA, POSES_INITIAL_SCHEMA, read_table
from gsrealblur.logs import script_logging

with script_logging(snakemake.log[0], f"render scene '{snakemake.params.scene}' shard {snakemake.wildcards.shard}"):
    render_scene(
        snakemake.params.scene,
        read_table(snakemake.input.refined, POSES_REFINED_SCHEMA),
        read_table(snakemake.input.poses, POSES_INITIAL_SCHEMA),
        read_table(snakemake.input.cameras, CAMERAS_SCHEMA),
        snakemake.input.ply,
        snakemake.output.renders,
        snakemake.output.table,
        backend=snakemake.params.settings["backend"],
        device=snakemake.params.settings["device"],
        num_threads=snakemake.threads,
    )
