"""Rule refine_bpr: blur-aware pose refinement of one shard of a scene's blurry frames."""
import json
from pathlib import Path

from gsrealblur.bpr.refine import refine_scene, scene_scale_from_poses
from gsrealblur.bpr.settings import BPRSettings
from gsrealblur.io import CAMERAS_SCHEMA, POSES_INITIAL_SCHEMA, SHARP_POSES_SCHEMA, read_table
from gsrealblur.logs import script_logging
from gsrealblur.shards import Shard

shard = Shard.parse(snakemake.params.shard)
with script_logging(snakemake.log[0], f"refine_bpr scene '{snakemake.params.scene}' shard {shard.name}"):
    refine_scene(
        snakemake.params.scene,
        shard.select(read_table(snakemake.input.poses, POSES_INITIAL_SCHEMA)),
        read_table(snakemake.input.cameras, CAMERAS_SCHEMA),
        snakemake.input.ply,
        json.loads(Path(snakemake.input.gate).read_text()),
        scene_scale_from_poses(read_table(snakemake.input.sharp_poses, SHARP_POSES_SCHEMA)),
        BPRSettings.from_config(snakemake.params.settings),
        snakemake.output.poses,
        progress_path=snakemake.params.progress,
        num_threads=snakemake.threads,
    )
