"""Rule train_3dgs: train, evaluate and gate one scene's Gaussian splatting model."""
from pathlib import Path

from gsrealblur.logs import script_logging
from gsrealblur.io import SHARP_POSES_SCHEMA, read_table
from gsrealblur.splat.trainer import TrainSettings, train_scene

with script_logging(snakemake.log[0], f"train_3dgs scene '{snakemake.params.scene}'"):
    train_scene(
        snakemake.params.scene,
        snakemake.input.sfm,
        read_table(snakemake.input.sharp_poses, SHARP_POSES_SCHEMA),
        Path(snakemake.output.ply).parent,
        snakemake.params.checkpoint,
        TrainSettings.from_config(snakemake.params.settings),
        num_threads=snakemake.threads,
    )
