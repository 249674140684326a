"""Rule alignment: the misalignment in pixels of every refined pair against the exact ground truth (synthetic scenes)."""
import json
from pathlib import Path

from gsrealblur.analysis.alignment import AlignmentSettings, alignment_markdown, alignment_summary, refinement_outcome, scene_alignment
from gsrealblur.io import (CAMERAS_SCHEMA, FRAMES_SCHEMA, GROUND_TRUTH_SCHEMA, POSES_INITIAL_SCHEMA, POSES_REFINED_SCHEMA, RENDERS_SCHEMA,
                           read_table)
from gsrealblur.logs import script_logging
from gsrealblur.tensors import set_torch_threads

i, p = snakemake.input, snakemake.params
with script_logging(snakemake.log[0], f"alignment scene '{p.scene}'") as log:
    set_torch_threads(snakemake.threads)
    refined = read_table(i.refined, POSES_REFINED_SCHEMA)
    table = scene_alignment(p.scene, read_table(i.ground_truth, GROUND_TRUTH_SCHEMA), read_table(i.frames, FRAMES_SCHEMA),
                            read_table(i.poses_initial, POSES_INITIAL_SCHEMA), refined,
                            read_table(i.renders, RENDERS_SCHEMA), read_table(i.cameras, CAMERAS_SCHEMA), i.ply, i.sfm, p.demo,
                            AlignmentSettings(hole_alpha=p.hole_alpha), snakemake.output.table, backend=p.backend, device=p.device)
    summary = alignment_summary(table)
    Path(snakemake.output.summary).write_text(json.dumps(summary, indent=2))
    Path(snakemake.output.markdown).write_text(alignment_markdown(p.scene, summary, refinement_outcome(refined)))
    log.info("%s", json.dumps(summary))
