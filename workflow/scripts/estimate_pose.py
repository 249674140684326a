"""Rule estimate_pose: place one shard of a scene's blurry frames in its sharp model (mode register or joint)."""
from gsrealblur.io import FRAMES_SCHEMA, read_table
from gsrealblur.logs import script_logging
from gsrealblur.sfm.register import RegisterSettings, estimate_scene_poses
from gsrealblur.shards import Shard

shard = Shard.parse(snakemake.params.shard)
with script_logging(snakemake.log[0], f"estimate_pose scene '{snakemake.params.scene}' shard {shard.name}"):
    frames = read_table(snakemake.input.frames, FRAMES_SCHEMA)
    estimate_scene_poses(
        snakemake.params.scene,
        frames[(frames.role != "blurry") | shard.holds(frames["index"])],
        snakemake.input.sfm,
        snakemake.output.poses,
        snakemake.output.undistorted,
        RegisterSettings.from_config(snakemake.params.settings),
        check_share=False,  # the scene-level share is checked when merge_shards joins the shards
        num_threads=snakemake.threads,
        summary_path=snakemake.output.summary,
    )
