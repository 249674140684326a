# Start-up checks and helpers shared by all rules. Nothing here reads config inside a job:
# every setting a rule uses reaches its script through `params:`.
import json

from gsrealblur.capture.demo import scene_seed
from gsrealblur.config import DEMO_PATH, ConfigError, load_scene_sheet, validate_config
from gsrealblur.shards import shard_names

_CONFIG_FILES = [str(f) for f in workflow.configfiles] or ["config/config.yaml"]
try:
    validate_config(config, workflow.source_path("../schemas/config.schema.yaml"), _CONFIG_FILES)
    SHEET = load_scene_sheet(config["scenes"], workflow.source_path("../schemas/scenes.schema.yaml"))
except ConfigError as exc:
    raise WorkflowError(str(exc)) from None

SCENES = SHEET.scene.tolist()


wildcard_constraints:
    scene=r"[A-Za-z0-9][A-Za-z0-9_-]*",
    demo=r"[A-Za-z0-9][A-Za-z0-9_-]*",
    shard=r"[1-9][0-9]*of[1-9][0-9]*",


def stable(value):
    """Params in canonical form (sorted keys), so reruns trigger only on real changes."""
    return json.loads(json.dumps(value, sort_keys=True))


def scene_input(scene, role):
    return SHEET.loc[scene, role]


def demo_settings(name):
    settings = dict(config["demo"])
    settings["seed"] = scene_seed(config["demo"]["seed"], name)
    return stable(settings)


def demo_ground_truth(scene):
    """Ground truth of a scene whose captures are the demo's (rule demo_capture), else no input."""
    match = DEMO_PATH.match(SHEET.loc[scene, "sharp"])
    return f"results/demo/{match['name']}/ground_truth.parquet" if match else []


DEMO_SCENES = [s for s in SCENES if demo_ground_truth(s)]


def frame_shards(scene):
    """Shard names ("1of3", ...) of a scene's per-frame stages: the sheet's frame_shards, else sharding.frame_shards."""
    value = str(SHEET.loc[scene].get("frame_shards", "") or "").strip()
    return shard_names(int(value) if value else config["sharding"]["frame_shards"])


def shard_files(pattern):
    """Input function: ``pattern`` (with {scene}, {shard} and maybe {table}) for every shard of the job's scene."""
    return lambda w: expand(pattern, shard=frame_shards(w.scene), allow_missing=True)
