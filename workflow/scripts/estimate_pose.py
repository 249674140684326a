"""Rule estimate_pose: register one scene's blurry frames into its fixed sharp model."""
from gsrealblur.io import FRAMES_SCHEMA, read_table
from gsrealblur.logs import script_logging
from gsrealblur.sfm.register import RegisterSettings, estimate_scene_poses

with script_logging(snakemake.log[0], f"estimate_pose scene '{snakemake.params.scene}'"):
    estimate_scene_poses(
        snakemake.params.scene,
        read_table(snakemake.input.frames, FRAMES_SCHEMA),
        snakemake.input.sfm,
        snakemake.output.poses,
        snakemake.output.undistorted,
        RegisterSettings.from_config(snakemake.params.settings),
    )
