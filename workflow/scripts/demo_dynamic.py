"""Rule demo_dynamic: the demo's paired dynamic set (people with object-motion blur) for the CutMix-Dynamic bank."""
from gsrealblur.deblur.demo_pairs import DemoDynamicSettings, make_demo_pairs
from gsrealblur.logs import script_logging

with script_logging(snakemake.log[0], "demo_dynamic"):
    make_demo_pairs(list(snakemake.input.photos), DemoDynamicSettings.from_config(snakemake.params.settings), snakemake.output.pairs)
