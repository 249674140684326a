"""Rule evaluate: deblurring benchmarks."""
from gsrealblur.deblur.evaluate import EvaluateSettings, evaluate
from gsrealblur.logs import script_logging

with script_logging(snakemake.log[0], "evaluate"):
    evaluate(
        snakemake.input.model,
        EvaluateSettings.from_config(snakemake.params.settings),
        snakemake.output.table,
        snakemake.output.summary,
        snakemake.output.markdown,
        snakemake.output.outputs,
        num_threads=snakemake.threads,
    )
