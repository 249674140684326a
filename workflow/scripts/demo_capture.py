"""Rule demo_capture: render the synthetic demo videos and their ground truth."""
from pathlib import Path

from gsrealblur.capture.demo import DemoSettings, make_demo_capture
from gsrealblur.logs import script_logging

with script_logging(snakemake.log[0], f"demo_capture {snakemake.wildcards.demo}"):
    from gsrealblur.tensors import set_torch_threads

    set_torch_threads(snakemake.threads)
    make_demo_capture(Path(snakemake.output.sharp).parent, DemoSettings.from_config(snakemake.params.settings))
