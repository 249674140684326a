"""Per-scene settings (<scene_overrides>/<scene>.yaml): the schema check, the merge, and that editing one
scene's file reruns only that scene's jobs."""

import re

import pytest
import yaml

from conftest import ROOT, make_workdir, run_snakemake, write_sheet
from gsrealblur.config import ConfigError, _node_at, load_scene_overrides, merge_settings, override_keys, scene_section

CONFIG_SCHEMA = ROOT / "workflow" / "schemas" / "config.schema.yaml"
OVERRIDE_SCHEMA = ROOT / "workflow" / "schemas" / "scene_overrides.schema.yaml"
TWO_SCENES = [(s, f"results/demo/{s}/sharp.mp4", f"results/demo/{s}/blurry.mp4") for s in ("a", "b")]


def overrides(tmp_path, files: dict[str, str], scenes=("a", "b")):
    folder = tmp_path / "config" / "scenes"
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (folder / name).write_text(text)
    return load_scene_overrides("config/scenes", list(scenes), OVERRIDE_SCHEMA, CONFIG_SCHEMA, workdir=tmp_path)


def test_an_override_merges_over_the_config_for_its_scene_only(tmp_path):
    config = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    found, orphans = overrides(tmp_path, {"b.yaml": "extract:\n  downscale: 2.0\n  sharp: {stride: 3}\ntrain_3dgs: {max_steps: 7}\n",
                                          "c.yaml": "{}\n", "notes.txt": "not a settings file"})
    assert set(found) == {"b"} and orphans == ["config/scenes/c.yaml"]
    b, a = scene_section(config, found, "b", "extract"), scene_section(config, found, "a", "extract")
    assert a == config["extract"]
    assert b["downscale"] == 2.0 and b["sharp"]["stride"] == 3
    assert b["sharp"]["sharpest_of"] == config["extract"]["sharp"]["sharpest_of"] and b["blurry"] == config["extract"]["blurry"]  # merged, not replaced
    assert scene_section(config, found, "b", "train_3dgs") == {**config["train_3dgs"], "max_steps": 7}
    assert config["extract"]["downscale"] == 1.0 and config["train_3dgs"]["max_steps"] == 1500  # the config itself is untouched
    assert merge_settings({"x": {"y": 1, "z": 2}}, {"x": {"y": None}}) == {"x": {"y": None, "z": 2}}  # null is a value (max_frames: null)


def test_no_folder_means_no_overrides(tmp_path):
    assert load_scene_overrides("config/scenes", ["a"], OVERRIDE_SCHEMA, CONFIG_SCHEMA, workdir=tmp_path) == ({}, [])


@pytest.mark.parametrize(
    "text, message",
    [
        ("train_3dgs: {max_steps: 10, sh_degree: 2}\n", r"key 'train_3dgs.sh_degree' cannot be set per scene; per-scene keys in train_3dgs: gate_psnr, max_steps"),
        ("refine_bpr: {alpha: 0.2}\n", r"key 'refine_bpr' cannot be set per scene; per-scene keys here: estimate_pose, extract, reconstruct, sharding, train_3dgs"),
        ("extract: {strde: 2}\n", r"unknown key 'extract.strde' \(a typo\?\); per-scene keys in extract: blurry, downscale, held_out_every, sharp"),
        ("extract: {sharp: {stride: two}}\n", r"key 'extract.sharp.stride': 'two' is not of type 'integer'"),
        ("reconstruct: {camera_model: FISH}\n", r"key 'reconstruct.camera_model': 'FISH' is not one of"),
        ("sharding: {frame_shards: 0}\n", r"key 'sharding.frame_shards': 0 is less than the minimum of 1"),
        ("[1, 2]\n", r"b.yaml: expected a mapping of config sections"),
        ("extract: {downscale: [\n", r"b.yaml: not valid YAML"),
    ],
)
def test_override_errors_name_the_file_and_key(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message) as info:
        overrides(tmp_path, {"b.yaml": text})
    assert "config/scenes/b.yaml" in str(info.value)


def test_every_per_scene_key_exists_in_the_config_schema_and_is_documented():
    """Each $ref of the override schema points at a key of config.schema.yaml (a renamed key fails here, not
    when a scene first uses it), and README.md and config/scenes/README.md list every per-scene key."""
    schema, config_schema = yaml.safe_load(OVERRIDE_SCHEMA.read_text()), yaml.safe_load(CONFIG_SCHEMA.read_text())
    keys = override_keys(schema)
    assert {"extract.*", "reconstruct.camera_model", "train_3dgs.max_steps", "sharding.frame_shards"} <= set(keys)
    for key in keys:
        assert _node_at(config_schema, [k for k in key.split(".") if k != "*"]), key
    for section, node in schema["properties"].items():
        refs = [node["$ref"]] if "$ref" in node else [leaf["$ref"] for leaf in node["properties"].values()]
        for ref in refs:
            assert ref.startswith("config.schema.yaml#/properties/"), ref
            target = config_schema
            for step in ref.split("#/", 1)[1].split("/"):
                target = target[step]
    for doc in (ROOT / "README.md", ROOT / "config" / "scenes" / "README.md"):
        text = doc.read_text()
        missing = [k for k in keys if f"`{k}`" not in text]
        assert not missing, (doc, missing)


def dry_run_jobs(work, *args) -> list[dict]:
    """The jobs `snakemake -n` plans: rule, wildcards and resources of each."""
    proc = run_snakemake(work, "-n", *args)
    jobs = []
    for block in re.split(r"\n(?=(?:local)?rule \w+:\n)", proc.stdout + proc.stderr)[1:]:
        rule = re.match(r"(?:local)?rule (\w+):", block).group(1)
        wildcards = dict(re.findall(r"(\w+)=([\w-]+)", (re.search(r"wildcards: (.*)", block) or re.search("()", "")).group(1)))
        resources = dict(re.findall(r"(\w+)=(\d+)", (re.search(r"resources: (.*)", block) or re.search("()", "")).group(1)))
        reason = (re.search(r"reason: (.*)", block) or re.search("()", "")).group(1)
        jobs.append({"rule": rule, "wildcards": wildcards, "resources": {k: int(v) for k, v in resources.items()}, "reason": reason})
    return jobs


def job(jobs, rule, scene):
    return [j for j in jobs if j["rule"] == rule and j["wildcards"].get("scene") == scene]


@pytest.mark.slow
def test_per_scene_shards_and_memory_in_the_plan_and_bad_files_stop_it(tmp_path):
    """Nothing built (dry runs only, so a 1920x1080 demo costs nothing): b's file sets frame_shards and
    extract.downscale; b plans 2 shards and smaller memory; the sheet's column beats the file; a bad file
    stops the run before any job, naming the file and the key; a file of no scene is only a warning."""
    work = make_workdir(tmp_path, {"demo.width": 1920, "demo.height": 1080, "sharding.frame_shards": 1}, scenes=TWO_SCENES)
    (work / "config/scenes/b.yaml").write_text("sharding: {frame_shards: 2}\nextract: {downscale: 2.0}\n")
    jobs = dry_run_jobs(work)
    assert len(job(jobs, "estimate_pose", "a")) == 1 and len(job(jobs, "estimate_pose", "b")) == 2
    for rule in ("train_3dgs", "refine_bpr"):  # memory sized from the scene's own extract.downscale
        assert job(jobs, rule, "b")[0]["resources"]["mem_mb"] < job(jobs, rule, "a")[0]["resources"]["mem_mb"], rule
    (work / "config/scenes.tsv").write_text("scene\tsharp\tblurry\tframe_shards\tnotes\n" + "".join(f"{s}\t{x}\t{y}\t{3 if s == 'b' else ''}\t\n" for s, x, y in TWO_SCENES))
    assert len(job(dry_run_jobs(work), "estimate_pose", "b")) == 3  # sheet column > override file > config
    write_sheet(work, TWO_SCENES)
    (work / "config/scenes/typo.yaml").write_text("extract: {downscale: 2.0}\n")
    proc = run_snakemake(work, "-n")
    assert "per-scene settings config/scenes/typo.yaml: no scene of that name in config/scenes.tsv; the file is ignored" in proc.stdout + proc.stderr
    (work / "config/scenes/b.yaml").write_text("train_3dgs: {sh_degree: 3}\n")
    proc = run_snakemake(work, "-n", check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0 and "invalid scene settings (config/scenes/b.yaml)" in out and "key 'train_3dgs.sh_degree' cannot be set per scene" in out
    assert "Job stats" not in out and not (work / "results").exists()


# (b's override, the rules that must rerun for b: that stage and the per-scene stages after it, up to the built targets)
AFTER_EXTRACT = {"extract", "reconstruct", "estimate_pose", "merge_shards", "train_3dgs"}
OVERRIDE_CHANGES = [
    ({"train_3dgs": {"max_steps": 31}}, {"train_3dgs"}),
    ({"estimate_pose": {"min_inliers": 20}}, {"estimate_pose", "merge_shards"}),
    ({"estimate_pose": {"min_registered_share": 0.2}}, {"estimate_pose", "merge_shards"}),  # both take it (as with the config's key)
    ({"sharding": {"frame_shards": 2}}, {"estimate_pose", "merge_shards"}),
    ({"reconstruct": {"camera_model": "PINHOLE"}}, {"reconstruct", "estimate_pose", "merge_shards", "train_3dgs"}),
    ({"extract": {"blurry": {"stride": 2}}}, AFTER_EXTRACT),  # a nested key: merged into b's extract settings
]


@pytest.fixture(scope="module")
def two_scenes(tmp_path_factory):
    """Two scenes built through the stages whose settings a scene may override; to keep it short both are
    made from one demo capture and 3DGS trains 3 steps (its outputs, not their quality, matter here)."""
    tiny_3dgs = {"train_3dgs.max_steps": 3, "train_3dgs.eval_every": 3, "train_3dgs.checkpoint_every": 0, "train_3dgs.log_every": 1,
                 "train_3dgs.densify.refine_start": 10, "train_3dgs.densify.refine_stop": 10}
    work = make_workdir(tmp_path_factory.mktemp("overrides"), tiny_3dgs, scenes=[(s, TWO_SCENES[0][1], TWO_SCENES[0][2]) for s in ("a", "b")])
    targets = [f"results/scenes/{s}/{f}" for s, _, _ in TWO_SCENES for f in ("poses_initial.parquet", "3dgs/gate.json")]
    run_snakemake(work, *targets)
    return work, targets


@pytest.mark.slow
@pytest.mark.parametrize("override, expected", OVERRIDE_CHANGES, ids=lambda v: ".".join(_dotted(v)) if isinstance(v, dict) else None)
def test_editing_one_scenes_override_reruns_only_that_scenes_jobs(two_scenes, override, expected):
    work, targets = two_scenes
    path = work / "config/scenes/b.yaml"
    try:
        path.write_text(yaml.safe_dump(override))
        jobs = dry_run_jobs(work, *targets)
        assert {j["wildcards"].get("scene") for j in jobs} == {"b"}, jobs
        assert {j["rule"] for j in jobs} == expected
        # triggered by b's settings (params), or by b's new shard set; not by a file's time
        # (Snakemake 9.27's --list-changes params lists every output, changed or not: not usable here)
        first = [j["reason"] for j in jobs if not j["reason"].startswith("Input files updated by another job")]
        assert first and all(r.startswith(("Params have changed", "Missing output files", "Set of input files has changed")) for r in first), first
        # the whole build: a's jobs are those it planned before (its stages after 3DGS), none of the ones built
        planned_a = {j["rule"] for j in dry_run_jobs(work) if j["wildcards"].get("scene") == "a"}
        assert planned_a.isdisjoint({"extract", "reconstruct", "estimate_pose", "train_3dgs"}), planned_a
    finally:
        path.unlink(missing_ok=True)


@pytest.mark.slow
def test_removing_each_override_again_leaves_nothing_to_do(two_scenes):
    """After the cases above (this file runs in order, on one worker): each removed its override, so the built
    targets plan nothing; one dry run for all of them (a case that leaked a change leaves it for this one)."""
    work, targets = two_scenes
    assert dry_run_jobs(work, *targets) == []


@pytest.mark.slow
def test_an_override_reaches_the_job(two_scenes):
    """b's extract.held_out_every reaches its extract job (b's held-out frames change, a's stay)."""
    import pandas as pd

    work, _ = two_scenes
    before = {s: pd.read_parquet(work / f"results/scenes/{s}/frames.parquet") for s in ("a", "b")}
    (work / "config/scenes/b.yaml").write_text("extract: {held_out_every: 3}\n")
    try:
        run_snakemake(work, "results/scenes/a/frames.parquet", "results/scenes/b/frames.parquet")
        after = {s: pd.read_parquet(work / f"results/scenes/{s}/frames.parquet") for s in ("a", "b")}
    finally:
        (work / "config/scenes/b.yaml").unlink()
    sharp = {s: t[t.role == "sharp"].reset_index(drop=True) for s, t in after.items()}
    assert sharp["b"].held_out.tolist() == [i % 3 == 0 for i in range(len(sharp["b"]))]
    assert after["a"].equals(before["a"]) and not after["b"].held_out.equals(before["b"].held_out)


def _dotted(node, prefix=()):
    for k, v in node.items():
        if isinstance(v, dict):
            yield from _dotted(v, prefix + (k,))
        else:
            yield ".".join(prefix + (k,))
