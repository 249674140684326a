"""Rule dynamic_bank: the CutMix-Dynamic patch bank."""
from gsrealblur.deblur.bank_rule import run_dynamic_bank
from gsrealblur.logs import script_logging

with script_logging(snakemake.log[0], "dynamic_bank"):
    dataset = snakemake.input.get("dataset")  # only with dynamic_bank.own_dataset
    run_dynamic_bank(dataset or None, snakemake.params.settings, snakemake.output.bank)
