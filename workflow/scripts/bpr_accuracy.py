"""Rule bpr_accuracy: blurry-frame pose errors before and after BPR against ground truth."""
import json
from pathlib import Path

from gsrealblur.analysis.pose_accuracy import refinement_accuracy, refinement_markdown
from gsrealblur.io import POSES_REFINED_SCHEMA
from gsrealblur.io import FRAMES_SCHEMA, GROUND_TRUTH_SCHEMA, POSES_INITIAL_SCHEMA, SHARP_POSES_SCHEMA, read_table
from gsrealblur.logs import script_logging

with script_logging(snakemake.log[0], f"bpr_accuracy scene '{snakemake.params.scene}'") as log:
    metrics = refinement_accuracy(
        read_table(snakemake.input.ground_truth, GROUND_TRUTH_SCHEMA),
        read_table(snakemake.input.frames, FRAMES_SCHEMA),
        read_table(snakemake.input.sharp_poses, SHARP_POSES_SCHEMA),
        read_table(snakemake.input.blurry_poses, POSES_INITIAL_SCHEMA),
        read_table(snakemake.input.refined, POSES_REFINED_SCHEMA),
    )
    Path(snakemake.output.metrics).write_text(json.dumps(metrics, indent=2))
    Path(snakemake.output.markdown).write_text(refinement_markdown(snakemake.params.scene, metrics))
    log.info("%s", json.dumps(metrics))
