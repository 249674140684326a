"""Rule train_deblur: NAFNet on the packed dataset's train split, validated on its val split (on train_deblur.processes ranks when > 1)."""
from gsrealblur.deblur.data import manifest_pairs
from gsrealblur.deblur.settings import TrainDeblurSettings
from gsrealblur.deblur.train_rule import train_deblur
from gsrealblur.logs import script_logging

with script_logging(snakemake.log[0], "train_deblur"):
    train_deblur(
        manifest_pairs(snakemake.input.dataset, "train"),
        manifest_pairs(snakemake.input.dataset, "val"),  # validation never sees the test split
        snakemake.input.bank,
        TrainDeblurSettings.from_config(snakemake.params.settings),
        snakemake.output.model,
        snakemake.output.log_table,
        snakemake.output.plot,
        snakemake.params.checkpoint,
        num_threads=snakemake.threads,
        cache_dir=snakemake.params.cache_dir,
    )
