"""Rule pack: the dataset folder of all scenes, its manifest, card and report figures."""
import json
import shutil
from pathlib import Path

from gsrealblur.io import POSES_REFINED_SCHEMA
from gsrealblur.io import RENDERS_SCHEMA
from gsrealblur.curate.filter import PAIRS_SCHEMA, PATCHES_SCHEMA
from gsrealblur.curate.pack import PackSettings, SceneInputs, pack_dataset
from gsrealblur.io import SCORES_SCHEMA
from gsrealblur.io import read_table
from gsrealblur.logs import script_logging

i = snakemake.input
with script_logging(snakemake.log[0], "pack"):
    scenes = [
        SceneInputs(scene, read_table(i.pairs[k], PAIRS_SCHEMA), read_table(i.patches[k], PATCHES_SCHEMA), read_table(i.scores[k], SCORES_SCHEMA),
                    read_table(i.refined[k], POSES_REFINED_SCHEMA), read_table(i.renders[k], RENDERS_SCHEMA), json.loads(Path(i.gates[k]).read_text()))
        for k, scene in enumerate(snakemake.params.scenes)
    ]
    pack_dataset(scenes, PackSettings.from_config(snakemake.params.settings), snakemake.output.dataset)
    for key in ("holdout", "corrections", "blur", "reasons", "contact"):
        out = Path(snakemake.output[key])
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(snakemake.output.dataset) / "figures" / out.name, out)
