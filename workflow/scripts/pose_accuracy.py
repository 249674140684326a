"""Rule pose_accuracy: pose errors of a synthetic scene against its ground truth."""
import json
from pathlib import Path

from gsrealblur.analysis.pose_accuracy import metrics_markdown, pose_accuracy
from gsrealblur.io import FRAMES_SCHEMA, GROUND_TRUTH_SCHEMA, POSE_ERRORS_SCHEMA, POSES_INITIAL_SCHEMA, SHARP_POSES_SCHEMA, read_table, write_table
from gsrealblur.logs import script_logging

with script_logging(snakemake.log[0], f"pose_accuracy scene '{snakemake.params.scene}'") as log:
    metrics, errors = pose_accuracy(
        read_table(snakemake.input.ground_truth, GROUND_TRUTH_SCHEMA),
        read_table(snakemake.input.frames, FRAMES_SCHEMA),
        read_table(snakemake.input.sharp_poses, SHARP_POSES_SCHEMA),
        read_table(snakemake.input.blurry_poses, POSES_INITIAL_SCHEMA),
    )
    write_table(errors, snakemake.output.table, POSE_ERRORS_SCHEMA)
    Path(snakemake.output.markdown).write_text(metrics_markdown(snakemake.params.scene, metrics))
    Path(snakemake.output.metrics).write_text(json.dumps(metrics, indent=2))
    log.info("%s", json.dumps(metrics))
