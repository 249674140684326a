"""Rule pack: the dataset folder of all scenes, its manifest (with lineage), card, scene tables and report figures."""
import json
import shutil
from pathlib import Path

import pandas as pd

from gsrealblur.curate.pack import PackSettings, SceneInputs, pack_dataset
from gsrealblur.io import CAMERAS_SCHEMA, FRAMES_SCHEMA, PAIRS_SCHEMA, PATCHES_SCHEMA, POSES_REFINED_SCHEMA, RENDERS_SCHEMA, SCORES_SCHEMA, read_table
from gsrealblur.logs import script_logging


def checked(path, schema):
    """The whole table (extra columns too, e.g. a newer frames.parquet's), after checking ``schema``'s columns."""
    read_table(path, schema)
    return pd.read_parquet(path)


def sfm_summary(sfm_dir):
    path = Path(sfm_dir) / "summary.json"
    return json.loads(path.read_text()) if path.exists() else {}


i = snakemake.input
with script_logging(snakemake.log[0], "pack"):
    sheet = {row["scene"]: row for row in snakemake.params.sheet}
    alignment = {scene: json.loads(Path(path).read_text()) for scene, path in zip(snakemake.params.alignment_scenes, i.alignment)}
    scenes = [
        SceneInputs(scene, read_table(i.pairs[k], PAIRS_SCHEMA), read_table(i.patches[k], PATCHES_SCHEMA), read_table(i.scores[k], SCORES_SCHEMA),
                    read_table(i.refined[k], POSES_REFINED_SCHEMA), read_table(i.renders[k], RENDERS_SCHEMA), json.loads(Path(i.gates[k]).read_text()),
                    frames=checked(i.frames[k], FRAMES_SCHEMA), cameras=checked(i.cameras[k], CAMERAS_SCHEMA), sfm=sfm_summary(i.sfm[k]),
                    sheet={key: v for key, v in sheet[scene].items() if key != "scene"}, alignment=alignment.get(scene, {}),
                    files={"frames.parquet": i.frames[k], "cameras.parquet": i.cameras[k]})
        for k, scene in enumerate(snakemake.params.scenes)
    ]
    pack_dataset(scenes, PackSettings.from_config(snakemake.params.settings), snakemake.output.dataset, snakemake.params.hole_alpha,
                 build_config=snakemake.config)
    for key in ("holdout", "corrections", "blur", "reasons", "contact"):
        out = Path(snakemake.output[key])
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(snakemake.output.dataset) / "figures" / out.name, out)
