"""Rule score: quality score and reliability indicators of one scene's pairs."""
from gsrealblur.bpr.kernel import BlurMeasureSettings
from gsrealblur.curate.score import ScoreSettings, score_scene
from gsrealblur.io import POSES_REFINED_SCHEMA, RENDERS_SCHEMA, SHARP_POSES_SCHEMA, read_table
from gsrealblur.logs import script_logging

with script_logging(snakemake.log[0], f"score scene '{snakemake.params.scene}' shard {snakemake.wildcards.shard}"):
    score_scene(
        snakemake.params.scene,
        read_table(snakemake.input.renders, RENDERS_SCHEMA),
        read_table(snakemake.input.refined, POSES_REFINED_SCHEMA),
        read_table(snakemake.input.sharp_poses, SHARP_POSES_SCHEMA),
        ScoreSettings.from_config(snakemake.params.settings),
        snakemake.output.scores,
        num_threads=snakemake.threads,
        kernel=BlurMeasureSettings.from_config(snakemake.params.kernel),
    )
