# Start-up checks and helpers shared by all rules. Nothing here reads config inside a job:
# every setting a rule uses reaches its script through `params:`.
import json
import os

from snakemake.logging import logger

from gsrealblur import memory
from gsrealblur.cluster import refuse_without_controller


from gsrealblur.config import DEFAULT_SCENE_OVERRIDES, DEMO_PATH, ConfigError, joint_shards_problem, load_scene_overrides, load_scene_sheet, scene_section, scene_seed, stage_section, validate_config
from gsrealblur.curate.filter import HOLE_ALPHA
from gsrealblur.curate.splits import check_split_settings
from gsrealblur.deblur.settings import check_settings as check_deblur_settings
from gsrealblur.shards import shard_names

_CONFIG_FILES = [str(f) for f in workflow.configfiles] or ["config/config.yaml"]
try:
    validate_config(config, workflow.source_path("../schemas/config.schema.yaml"), _CONFIG_FILES)
    _problems = check_deblur_settings(config)  # train_deblur's own start-up checks (batch_size vs processes)
    if _problems:
        raise ConfigError(f"invalid configuration ({', '.join(_CONFIG_FILES)}):\n  " + "\n  ".join(_problems))
    SHEET = load_scene_sheet(config["scenes"], workflow.source_path("../schemas/scenes.schema.yaml"))
    _problems = check_split_settings(config, SHEET.scene.tolist())  # pack's train/val/test splits against the sheet's scenes
    if _problems:
        raise ConfigError(f"invalid configuration ({', '.join(_CONFIG_FILES)}, scene sheet {config['scenes']}):\n  " + "\n  ".join(_problems))
    # per-scene settings: <scene_overrides>/<scene>.yaml, checked like the config (file and key named)
    SCENE_OVERRIDES, _orphans = load_scene_overrides(config.get("scene_overrides", DEFAULT_SCENE_OVERRIDES), SHEET.scene.tolist(),
                                                     workflow.source_path("../schemas/scene_overrides.schema.yaml"),
                                                     workflow.source_path("../schemas/config.schema.yaml"))
except ConfigError as exc:
    raise WorkflowError(str(exc)) from None

SCENES = SHEET.scene.tolist()
for _orphan in _orphans:
    logger.warning(f"per-scene settings {_orphan}: no scene of that name in {config['scenes']}; the file is ignored")


wildcard_constraints:
    scene=r"[A-Za-z0-9][A-Za-z0-9_-]*",
    demo=r"[A-Za-z0-9][A-Za-z0-9_-]*",
    shard=r"[1-9][0-9]*of[1-9][0-9]*",


def stable(value):
    """Params in canonical form (sorted keys), so reruns trigger only on real changes."""
    return json.loads(json.dumps(value, sort_keys=True))


def stage_gpus(section):
    """GPUs a torch stage asks the scheduler for: none when its config section's device is cpu, else one (auto
    may find one; a SLURM job without a GPU falls back to the CPU)."""
    return 0 if config[section].get("device", "auto") == "cpu" else 1


def stage_settings(section):
    """A stage's config section as its ``settings`` param (``gsrealblur.config.stage_section``: without
    ``num_threads``): thread counts reach a job through ``threads:`` and its script reads ``snakemake.threads``
    (the threads Snakemake granted, at most ``--cores``), so changing one reruns nothing."""
    return stable(stage_section(config, section))


# The manual review decisions, <REVIEWS>/<scene>.tsv: written by rule review (and `gsrealblur review`, whose
# --reviews default is the same folder), read by rule filter (curate.smk's review_file).
REVIEWS = "config/reviews"
# The demo's paired dynamic set (rule demo_dynamic), which dynamic_bank.extra may name like any paired dataset.
DEMO_DYNAMIC = "results/demo/dynamic"
# What the workflow itself builds and other rules take as input: never an external file (no existence check).
_BUILT = {os.path.abspath("results/dataset"), *(os.path.abspath(f"{DEMO_DYNAMIC}/{role}") for role in ("blurry", "sharp"))}


def _unique(paths):
    return list(dict.fromkeys(p for p in paths if p))


def optional_file(section, key):
    """Input: the file at config ``section.key`` (local weights) when set, else none. As an input, Snakemake
    refuses to start when it is missing (naming it) and reruns the rule (and what follows) when it changes;
    the script still gets the path through the section's ``settings`` param."""
    value = config[section].get(key)
    return [str(value)] if value else []


def local_yaml(section, key):
    """Input: the file at config ``section.key`` when it names a local file (a path, or a file that exists here),
    else none: a bare name such as ``yolov8n.yaml`` is a model yaml bundled with its library."""
    value = str(config[section].get(key) or "")
    return [value] if value and (os.sep in value or os.path.isfile(value)) else []


def external_folders(entries, roles=("blurry", "sharp")):
    """Input: the folders ``roles`` of config entries ({name, blurry, sharp} ...), so a missing one fails
    the dry run and a changed one reruns the rule. Folders the workflow builds stay out (they are outputs of
    other rules, listed as those rules' inputs already)."""
    return _unique(str(e[r]) for e in entries or [] for r in roles
                   if e.get(r) and os.path.abspath(str(e[r])) not in _BUILT)


def demo_dynamic_pairs(entries):
    """Input: rule demo_dynamic's folder when a ``dynamic_bank.extra`` entry reads from it, else none."""
    inside = lambda p: os.path.abspath(str(p)).startswith(os.path.abspath(DEMO_DYNAMIC) + os.sep)  # noqa: E731
    return [DEMO_DYNAMIC] if any(inside(e[r]) for e in entries or [] for r in ("blurry", "sharp", "root") if e.get(r)) else []


def scene_config(scene, section):
    """Config section ``section`` as one scene sees it: its override file (``scene_overrides``/<scene>.yaml,
    keys of workflow/schemas/scene_overrides.schema.yaml) merged over the config."""
    return scene_section(config, SCENE_OVERRIDES, scene, section)


def scene_settings(section):
    """Params function: ``stage_settings(section)`` for the job's scene (its override merged), so editing one
    scene's override file reruns only that scene's jobs."""
    return lambda wildcards: stable(stage_section({section: scene_config(wildcards.scene, section)}, section))


def _scene_table(scene, name):
    """A scene's table when an earlier job wrote it (resources are evaluated when a job is about to run), else None."""
    import pandas as pd

    path = f"results/scenes/{scene}/{name}.parquet"
    return pd.read_parquet(path) if os.path.exists(path) else None


def scene_frame_size(scene):
    """(width, height) of the scene's undistorted frames when reconstructed, else a bound: the demo's size
    for a demo scene, a 4K capture after extract.downscale otherwise (a dry run before extraction)."""
    cams = _scene_table(scene, "cameras")
    if cams is not None and len(cams):
        return int(cams.width.iloc[0]), int(cams.height.iloc[0])
    width, height = (config["demo"]["width"], config["demo"]["height"]) if demo_ground_truth(scene) else (3840, 2160)
    scale = float(scene_config(scene, "extract").get("downscale", 1.0))
    return int(width / scale), int(height / scale)


def sharp_frame_bound(scene):
    """At most this many sharp frames reach 3DGS (before extraction: the scene's extract.sharp.max_frames, else
    the demo's video length for a demo scene, else 300 as paper.yaml)."""
    cap = scene_config(scene, "extract").get("sharp", {}).get("max_frames")
    if cap:
        return int(cap)
    return int(config["demo"]["sharp_frames"]) if demo_ground_truth(scene) else 300


def train_3dgs_mem_mb(wildcards, attempt):
    """Host memory of train_3dgs from the registered sharp frames and their size (gsrealblur.memory);
    more on a retry after running out."""
    poses = _scene_table(wildcards.scene, "sharp_poses")
    frames = int(poses.registered.sum()) if poses is not None else sharp_frame_bound(wildcards.scene)
    s = scene_config(wildcards.scene, "train_3dgs")
    mb = memory.train_3dgs_mem_mb(frames, *scene_frame_size(wildcards.scene), int(s["densify"]["max_gaussians"]), s.get("device", "auto"))
    return mb * attempt


def frame_stage_mem_mb(section, with_gaussians=True):
    """Resource function: host memory of a per-frame stage (one frame at a time and, for the stages that
    render, the frozen Gaussians: at most train_3dgs.densify.max_gaussians)."""
    def mem_mb(wildcards, attempt):
        gaussians = int(scene_config(wildcards.scene, "train_3dgs")["densify"]["max_gaussians"]) if with_gaussians else 0
        return memory.frame_stage_mem_mb(*scene_frame_size(wildcards.scene), gaussians, config[section].get("device", "auto")) * attempt
    return mem_mb


def train_deblur_mem_mb(wildcards, attempt):
    """Host memory of train_deblur from the packed train split (kept pairs x their size; before packing, a
    bound of 200 pairs per scene at the scenes' frame size), x processes for the in-memory cache."""
    import pandas as pd

    s = config["train_deblur"]
    path = "results/dataset/manifest.parquet"
    if os.path.exists(path):
        m = pd.read_parquet(path, columns=["kind", "kept", "split", "image_width", "image_height"])
        train = m[(m.kind == "pair") & m.kept & (m.split == "train")]
        pairs = len(train)
        width, height = (int(train.image_width.max()), int(train.image_height.max())) if pairs else (1, 1)
    else:
        pairs = 200 * len(SCENES)
        width, height = max(scene_frame_size(sc) for sc in SCENES)
    return memory.train_deblur_mem_mb(pairs, width, height, s.get("cache", "memory"), int(s.get("processes", 1))) * attempt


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


def exact_pose_benchmark():
    """Whether the pose benchmark ray casts exact-scene blur (pose_benchmark.blur_source exact or both): then its
    rule reads the demo scene's ground truth."""
    return config["pose_benchmark"].get("blur_source", "renders") != "renders"


def exact_blur_truth(scene):
    """The pose benchmark's ground-truth input: the demo scene's ground truth with exact-scene blur, none without;
    a scene that is not a demo capture cannot have exact blur, and its job is refused when the workflow is planned."""
    if not exact_pose_benchmark():
        return []
    truth = demo_ground_truth(scene)
    if not truth:
        raise WorkflowError(f"pose_benchmark.blur_source is {config['pose_benchmark']['blur_source']!r}, but scene '{scene}' is not a demo capture: "
                            "exact-scene blur ray casts the demo's own scene; set pose_benchmark.blur_source: renders to benchmark this scene")
    return truth


def frame_shards(scene):
    """Shard names ("1of3", ...) of a scene's per-frame stages: the sheet's frame_shards column, else the scene's
    override file (sharding.frame_shards), else the config's sharding.frame_shards."""
    value = str(SHEET.loc[scene].get("frame_shards", "") or "").strip()
    return shard_names(int(value) if value else scene_config(scene, "sharding")["frame_shards"])


# estimate_pose.mode joint with frame shards, per scene (the sheet's column or the scene's override file; the
# config-wide sharding.frame_shards is refused by gsrealblur.config.cross_checks): refused before any job.
if config["estimate_pose"].get("mode") == "joint":
    _sharded = [f"{s} ({len(frame_shards(s))})" for s in SCENES if len(frame_shards(s)) > 1]
    if _sharded:
        raise WorkflowError(f"invalid configuration ({', '.join(_CONFIG_FILES)}, scene sheet {config['scenes']}):\n  "
                            + joint_shards_problem("these scenes have frame shards: " + ", ".join(_sharded)))


def shard_files(pattern):
    """Input function: ``pattern`` (with {scene}, {shard} and maybe {table}) for every shard of the job's scene."""
    return lambda w: expand(pattern, shard=frame_shards(w.scene), allow_missing=True)
