"""Rule extract: frames and frames.parquet for one scene."""
from gsrealblur.capture.frames import ExtractSettings, extract_scene
from gsrealblur.logs import script_logging

with script_logging(snakemake.log[0], f"extract scene '{snakemake.params.scene}'"):
    extract_scene(
        snakemake.params.scene,
        snakemake.input.sharp,
        snakemake.input.blurry,
        snakemake.output.frames,
        snakemake.output.table,
        ExtractSettings.from_config(snakemake.params.settings),
    )
