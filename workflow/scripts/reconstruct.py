"""Rule reconstruct: SfM of one scene's sharp frames."""
from gsrealblur.io import FRAMES_SCHEMA, read_table
from gsrealblur.logs import script_logging
from gsrealblur.sfm.reconstruct import SfMSettings, reconstruct_scene

with script_logging(snakemake.log[0], f"reconstruct scene '{snakemake.params.scene}'"):
    reconstruct_scene(
        snakemake.params.scene,
        read_table(snakemake.input.frames, FRAMES_SCHEMA),
        snakemake.output.sfm,
        snakemake.output.cameras,
        snakemake.output.poses,
        SfMSettings.from_config(snakemake.params.settings),
        num_threads=snakemake.threads,
    )
