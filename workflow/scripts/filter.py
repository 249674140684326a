"""Rule filter: gates, review decisions and patches of one scene."""
import json
from pathlib import Path

from gsrealblur.io import POSES_REFINED_SCHEMA
from gsrealblur.io import RENDERS_SCHEMA
from gsrealblur.curate.filter import FilterSettings, filter_scene, read_reviews
from gsrealblur.io import SCORES_SCHEMA
from gsrealblur.io import read_table
from gsrealblur.logs import script_logging

# a named input of one file is a str; of no files, an empty list
reviews = snakemake.input.reviews
reviews = reviews if isinstance(reviews, str) else (reviews[0] if reviews else None)

with script_logging(snakemake.log[0], f"filter scene '{snakemake.params.scene}'"):
    filter_scene(
        snakemake.params.scene,
        read_table(snakemake.input.refined, POSES_REFINED_SCHEMA),
        read_table(snakemake.input.scores, SCORES_SCHEMA),
        read_table(snakemake.input.renders, RENDERS_SCHEMA),
        json.loads(Path(snakemake.input.gate).read_text()),
        read_reviews(reviews),
        FilterSettings.from_config(snakemake.params.settings),
        snakemake.output.pairs,
        snakemake.output.patches,
        hole_alpha=snakemake.params.hole_alpha,
    )
