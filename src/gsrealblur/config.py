"""Start-up checks of the workflow configuration and the scene sheet.

Both are validated against the JSON schemas in ``workflow/schemas`` (through
``snakemake.utils.validate``) before any job starts; errors name the file and the key or row. So are the
per-scene settings files (``<scene_overrides>/<scene>.yaml``, a subset of the config's keys, see
``scene_overrides.schema.yaml``), merged over the config for their scene by :func:`scene_section`.
"""

from __future__ import annotations

import copy
import re
import zlib
from functools import lru_cache
from pathlib import Path

import pandas as pd

DEMO_PATH = re.compile(r"^results/demo/(?P<name>[A-Za-z0-9][A-Za-z0-9_-]*)/(?P<role>sharp|blurry)\.mp4$")


def scene_seed(base_seed: int, name: str) -> int:
    """Seed of the demo variant ``name`` (``results/demo/<name>/``): ``base_seed`` for the default ``demo``, else a
    stable mix (CRC-32 of the name: the same on every machine and Python)."""
    return int(base_seed) if name == "demo" else (int(base_seed) + zlib.crc32(name.encode())) % (2**31)


JOB_ONLY_KEYS = ("num_threads",)  # a section's keys a rule reads for its job (threads:), not part of the stage's settings


def stage_section(config: dict, section: str) -> dict:
    """Config section ``section`` as its stage's settings take it: without the job-only keys (``num_threads``
    reaches a job through its rule's ``threads:``, so a thread change reruns nothing). The workflow's
    ``stage_settings``, the benches and the tests all hand a stage its settings through this."""
    return {k: v for k, v in (config.get(section) or {}).items() if k not in JOB_ONLY_KEYS}


class ConfigError(ValueError):
    """The configuration or the scene sheet is invalid; the message names the file and the key/row."""


def settings_from_config(cls, cfg: dict, key: str, **extra):
    """Build the settings dataclass ``cls`` from config section ``key``; unknown keys raise KeyError."""
    unknown = set(cfg) - set(cls.__dataclass_fields__)
    if unknown:
        raise KeyError(f"unknown {key} settings {sorted(unknown)}")
    return cls(**cfg, **extra)


def settings_digest(settings) -> str:
    """A short hash of a settings dataclass (checkpoints record it: resume only with the same settings)."""
    import hashlib
    import json
    from dataclasses import asdict

    return hashlib.sha256(json.dumps(asdict(settings), sort_keys=True).encode()).hexdigest()[:16]


def _key_path(error) -> str:
    parts = [str(p) for p in error.absolute_path]
    return ".".join(parts) if parts else "(top level)"


def _describe(error) -> str:
    """One line for a jsonschema error: the offending key and what is wrong."""
    if error.validator == "additionalProperties":
        extra = sorted(set(error.instance) - set(error.schema.get("properties", {})))
        where = _key_path(error)
        keys = ", ".join(f"'{k}'" if where == "(top level)" else f"'{where}.{k}'" for k in extra)
        allowed = ", ".join(sorted(error.schema.get("properties", {})))
        return f"unknown key {keys} (a typo?); allowed here: {allowed}"
    if error.validator == "required":
        return f"key '{_key_path(error)}': {error.message}"
    if error.validator == "pattern" and error.schema.get("description"):  # a regex says little: say what is expected
        return f"key '{_key_path(error)}': {error.instance!r} is not valid; expected {error.schema['description']}"
    return f"key '{_key_path(error)}': {error.message}"


@lru_cache(maxsize=16)
def _read_schema(path: str, mtime_ns: int) -> dict:
    import yaml

    return yaml.load(Path(path).read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))  # libyaml: ~8x faster


def load_schema(path: str | Path) -> dict:
    """A schema file (YAML), parsed once per process and file version. Read only: callers must not change it."""
    path = Path(path).resolve()
    return _read_schema(str(path), path.stat().st_mtime_ns)


def _validator_filling_defaults(schema: dict):
    """A Draft 2020-12 validator that also writes each missing property's ``default`` into the instance, as it
    validates (the jsonschema FAQ's ``extend_with_default``, what ``snakemake.utils.validate`` does)."""
    import jsonschema
    from jsonschema import validators

    base = jsonschema.Draft202012Validator
    validate_properties = base.VALIDATORS["properties"]

    def set_defaults(validator, properties, instance, subschema):
        if isinstance(instance, dict):
            for name, node in properties.items():
                if "default" in node:
                    instance.setdefault(name, copy.deepcopy(node["default"]))
        yield from validate_properties(validator, properties, instance, subschema)

    return validators.extend(base, {"properties": set_defaults})(schema)


def validate_config(config: dict, schema_path: str | Path, config_files: list[str]) -> None:
    """Validate ``config`` against the schema, filling its defaults in place (one pass); raise
    :class:`ConfigError` naming the key."""
    validator = _validator_filling_defaults(load_schema(schema_path))
    errors = sorted(validator.iter_errors(config), key=lambda e: list(e.absolute_path))
    if errors:
        lines = "\n  ".join(_describe(e) for e in errors[:10])
        raise ConfigError(f"invalid configuration ({', '.join(config_files) or 'config'}):\n  {lines}")
    problems = cross_checks(config)
    if problems:
        raise ConfigError(f"invalid configuration ({', '.join(config_files) or 'config'}):\n  " + "\n  ".join(problems))


# (section whose device runs it, section whose backend it uses): the stages that rasterize
_RASTER_STAGES = (("train_3dgs", "train_3dgs"), ("refine_bpr", "refine_bpr"), ("render", "render"), ("pose_benchmark", "refine_bpr"))


def joint_shards_problem(what: str) -> str:
    """The start-up refusal of estimate_pose.mode joint with frame shards: each shard would build its own joint
    model from its own blurry frames, so the poses would depend on the shard count."""
    return (f"key 'estimate_pose.mode' is joint but {what}: a joint model is built from all of a scene's blurry frames at once, and "
            "shards would each build their own (poses that depend on the shard count); set frame_shards to 1 or estimate_pose.mode to register")


def cross_checks(config: dict) -> list[str]:
    """Combinations of keys that can only fail late (in a job, after the stages before it ran): one line each."""
    problems = []
    for dev_key, backend_key in _RASTER_STAGES:
        device = config.get(dev_key, {}).get("device", "auto")
        backend = config.get(backend_key, {}).get("backend", "auto")
        if backend == "gsplat" and device == "cpu":
            problems.append(f"key '{backend_key}.backend' is gsplat, which runs on CUDA only, but '{dev_key}.device' is cpu; "
                            "set the backend to auto or torch, or the device to auto or cuda")
    shards = config.get("sharding", {}).get("frame_shards", 1)
    if config.get("estimate_pose", {}).get("mode") == "joint" and shards > 1:
        problems.append(joint_shards_problem(f"'sharding.frame_shards' is {shards}"))
    low, high = config.get("pose_benchmark", {}).get("blur_px", [0, 0])
    if low > high:
        problems.append(f"key 'pose_benchmark.blur_px': [{low}, {high}] is not a range; expected [min, max] with min <= max")
    return problems


def load_scene_sheet(path: str | Path, schema_path: str | Path, workdir: str | Path = ".") -> pd.DataFrame:
    """Read and check the scene sheet: schema per row, unique names, inputs that exist.

    Paths are relative to ``workdir``. A path of the form ``results/demo/<name>/{sharp,blurry}.mp4`` is
    the output of rule ``demo_capture`` and need not exist yet.
    """
    import jsonschema

    path = Path(path)
    if not path.exists():
        raise ConfigError(f"scene sheet {path} not found; set 'scenes' in the config to your TSV file")
    try:
        sheet = pd.read_csv(path, sep="\t", dtype=str, keep_default_na=False, comment="#")
    except Exception as exc:
        raise ConfigError(f"scene sheet {path}: not a readable TSV file ({exc})") from exc
    sheet.columns = [c.strip() for c in sheet.columns]
    missing = [c for c in ("scene", "sharp", "blurry") if c not in sheet.columns]
    if missing:
        raise ConfigError(f"scene sheet {path}: columns {missing} missing; the header must be: scene<TAB>sharp<TAB>blurry<TAB>notes")
    if sheet.empty:
        raise ConfigError(f"scene sheet {path} has no rows; add one line per capture")
    schema = load_schema(schema_path)
    validator = jsonschema.Draft202012Validator(schema)
    problems = []
    for i, row in sheet.iterrows():
        record = {k: (v.strip() if isinstance(v, str) else v) for k, v in row.items()}
        for err in validator.iter_errors(record):
            problems.append(f"row {i + 2} (scene '{record.get('scene', '')}'): {_describe(err)}")
    dups = sheet.scene[sheet.scene.duplicated()].unique().tolist()
    for name in dups:
        rows = [str(i + 2) for i in sheet.index[sheet.scene == name]]
        problems.append(f"scene name '{name}' appears on rows {', '.join(rows)}; scene names must be unique")
    workdir = Path(workdir)
    for i, row in sheet.iterrows():
        for role in ("sharp", "blurry"):
            value = row[role].strip()
            if not value or DEMO_PATH.match(value):
                continue
            if not (workdir / value).exists():
                problems.append(f"row {i + 2} (scene '{row.scene}'): {role} capture '{value}' does not exist")
    if problems:
        raise ConfigError(f"invalid scene sheet {path}:\n  " + "\n  ".join(problems))
    sheet = sheet.apply(lambda col: col.str.strip())
    return sheet.set_index("scene", drop=False)


# --------------------------------------------------------------------------------------------------
# Per-scene settings: <scene_overrides>/<scene>.yaml merged over the config for that scene's jobs
# --------------------------------------------------------------------------------------------------

DEFAULT_SCENE_OVERRIDES = "config/scenes"


def _schema_registry(config_schema_path: str | Path):
    """A registry holding config.schema.yaml, so the override schema's ``$ref: config.schema.yaml#/...`` resolve."""
    from referencing import Registry, Resource
    from referencing.jsonschema import DRAFT202012

    contents = load_schema(config_schema_path)
    return contents, Registry().with_resource("config.schema.yaml", Resource.from_contents(contents, default_specification=DRAFT202012))


def _node_at(schema: dict, parts: list[str]) -> dict:
    """The (config) schema node of key path ``parts`` (local $refs followed), {} when there is none."""
    node = schema
    for part in parts:
        node = node.get("properties", {}).get(part, {})
        ref = node.get("$ref", "")
        if ref.startswith("#/"):
            node = schema
            for step in ref[2:].split("/"):
                node = node.get(step, {})
    return node


def override_keys(schema: dict) -> list[str]:
    """The per-scene keys of the override schema as dotted names; a whole section is ``section.*``."""
    keys = []
    for section, node in schema.get("properties", {}).items():
        if "$ref" in node:
            keys.append(f"{section}.*")
        else:
            keys += [f"{section}.{k}" for k in node.get("properties", {})]
    return keys


def _describe_override(error, config_schema: dict) -> str:
    """Like :func:`_describe`; a key the config has but a scene may not set is named as such, with the keys it may."""
    if error.validator != "additionalProperties":
        return _describe(error)
    parts = [str(p) for p in error.absolute_path]
    allowed = ", ".join(sorted(error.schema.get("properties", {})))
    known = set(_node_at(config_schema, parts).get("properties", {}))
    lines = []
    for key in sorted(set(error.instance) - set(error.schema.get("properties", {}))):
        name = ".".join(parts + [key])
        if key in known:
            lines.append(f"key '{name}' cannot be set per scene; per-scene keys {'in ' + '.'.join(parts) if parts else 'here'}: {allowed}")
        else:
            lines.append(f"unknown key '{name}' (a typo?); per-scene keys {'in ' + '.'.join(parts) if parts else 'here'}: {allowed}")
    return "\n  ".join(lines)


def load_scene_overrides(directory: str | Path, scenes: list[str], schema_path: str | Path, config_schema_path: str | Path,
                         workdir: str | Path = ".") -> tuple[dict[str, dict], list[str]]:
    """Read and check ``<directory>/<scene>.yaml`` of every scene that has one.

    Returns (scene -> its override mapping, the files that name no scene of the sheet: the caller warns).
    A missing directory means no overrides. Each file is checked against the override schema (the
    allowed keys, with the types and ranges of config.schema.yaml); errors name the file and the key.
    """
    import jsonschema
    import yaml

    folder = Path(workdir) / directory
    if not folder.is_dir():
        return {}, []
    schema = load_schema(schema_path)
    config_schema, registry = _schema_registry(config_schema_path)
    validator = jsonschema.Draft202012Validator(schema, registry=registry)
    overrides, orphans, problems = {}, [], []
    for path in sorted(folder.glob("*.yaml")):
        shown = Path(directory) / path.name
        if path.stem not in scenes:
            orphans.append(str(shown))
            continue
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            problems.append(f"{shown}: not valid YAML ({exc})".replace("\n", " "))
            continue
        data = {} if data is None else data
        if not isinstance(data, dict):
            problems.append(f"{shown}: expected a mapping of config sections (e.g. 'extract: {{downscale: 2}}'), got {type(data).__name__}")
            continue
        errors = sorted(validator.iter_errors(data), key=lambda e: list(e.absolute_path))
        if errors:
            problems.append(f"invalid scene settings ({shown}):\n  " + "\n  ".join(_describe_override(e, config_schema) for e in errors[:10]))
            continue
        overrides[path.stem] = data
    if problems:
        raise ConfigError("\n".join(problems))
    return overrides, orphans


def merge_settings(base: dict, override: dict) -> dict:
    """``override`` merged over ``base`` key by key (nested mappings merged, anything else replaced); inputs untouched."""
    import copy

    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_settings(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def scene_section(config: dict, overrides: dict[str, dict], scene: str, section: str) -> dict:
    """Config section ``section`` as scene ``scene`` sees it: its override file merged over the config."""
    return merge_settings(config.get(section, {}), overrides.get(scene, {}).get(section, {}))
