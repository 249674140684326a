"""Start-up validation of the config and the scene sheet: bad input never starts a job."""

import copy

import pytest
import yaml

from conftest import LUND, ROOT, make_workdir, repo_data, run_snakemake
from gsrealblur.config import ConfigError, load_scene_sheet, validate_config

CONFIG_SCHEMA = ROOT / "workflow" / "schemas" / "config.schema.yaml"
SCENES_SCHEMA = ROOT / "workflow" / "schemas" / "scenes.schema.yaml"


def default_config():
    return yaml.safe_load((ROOT / "config" / "config.yaml").read_text())


@pytest.mark.parametrize("name", ["config.yaml", "paper.yaml"])
def test_shipped_configs_are_valid(name):
    validate_config(yaml.safe_load((ROOT / "config" / name).read_text()), CONFIG_SCHEMA, [name])


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c["extract"].update(strde=2), r"unknown key 'extract.strde' \(a typo\?\)"),
        (lambda c: c["extract"]["sharp"].update(strid=2), r"unknown key 'extract.sharp.strid'"),
        (lambda c: c.update(extrct={}), r"unknown key 'extrct'"),
        (lambda c: c["extract"]["sharp"].update(stride="two"), r"key 'extract.sharp.stride': 'two' is not of type 'integer'"),
        (lambda c: c["demo"].update(width=321), r"key 'demo.width': 321 is not a multiple of 2"),
        (lambda c: c["extract"].update(downscale=0.5), r"key 'extract.downscale': 0.5 is less than the minimum of 1"),
        (lambda c: c.pop("demo"), r"'demo' is a required property"),
        (lambda c: c["render"].update(device="cpu", backend="gsplat"), r"key 'render.backend' is gsplat, which runs on CUDA only, but 'render.device' is cpu"),
        (lambda c: (c["refine_bpr"].update(backend="gsplat"), c["pose_benchmark"].update(device="cpu")),
         r"key 'refine_bpr.backend' is gsplat.*'pose_benchmark.device' is cpu"),
        (lambda c: c["train_3dgs"].update(device="tpu"), r"key 'train_3dgs.device': 'tpu' is not one of \['auto', 'cpu', 'cuda'\]"),
        (lambda c: c["pose_benchmark"].update(size_by="px"), r"key 'pose_benchmark.size_by': 'px' is not one of \['pixels', 'spacing'\]"),
        (lambda c: c["pose_benchmark"].update(blur_px=[20.0, 4.0]), r"key 'pose_benchmark.blur_px': \[20.0, 4.0\] is not a range; expected \[min, max\]"),
        (lambda c: c["pose_benchmark"].update(blur_px=[4.0]), r"key 'pose_benchmark.blur_px': \[4.0\] should be non-empty|key 'pose_benchmark.blur_px': \[4.0\] is too short"),
        (lambda c: c.update(scene_overrides=["config/scenes"]), r"key 'scene_overrides': \['config/scenes'\] is not of type 'string'"),
    ],
)
def test_config_errors_name_the_key_and_file(edit, message):
    config = copy.deepcopy(default_config())
    edit(config)
    with pytest.raises(ConfigError, match=message) as info:
        validate_config(config, CONFIG_SCHEMA, ["config/my.yaml"])
    assert "config/my.yaml" in str(info.value)


def sheet(tmp_path, rows):
    path = tmp_path / "scenes.tsv"
    path.write_text("scene\tsharp\tblurry\tnotes\n" + "".join("\t".join(r) + "\n" for r in rows))
    return path


def test_scene_sheet_ok_with_folders_and_demo_paths(tmp_path):
    lund = str(repo_data(LUND))
    table = load_scene_sheet(sheet(tmp_path, [("k", lund, lund, "street"), ("demo", "results/demo/demo/sharp.mp4", "results/demo/demo/blurry.mp4", "")]), SCENES_SCHEMA)
    assert table.scene.tolist() == ["k", "demo"]


@pytest.mark.parametrize(
    "rows, message",
    [
        ([("a", "missing/sharp.mp4", "results/demo/a/blurry.mp4", "")], r"row 2 \(scene 'a'\): sharp capture 'missing/sharp.mp4' does not exist"),
        ([("a", "results/demo/a/sharp.mp4", "results/demo/a/blurry.mp4", ""), ("a", "results/demo/b/sharp.mp4", "results/demo/b/blurry.mp4", "")], r"scene name 'a' appears on rows 2, 3"),
        ([("bad name!", "results/demo/a/sharp.mp4", "results/demo/a/blurry.mp4", "")], r"row 2 \(scene 'bad name!'\): key 'scene': 'bad name!' is not valid; expected scene name \(letters, digits, _ and -\)"),
        ([("a", "results/demo/a/sharp.mp4", "", "")], r"row 2 \(scene 'a'\): key 'blurry': '' should be non-empty"),
    ],
)
def test_scene_sheet_errors_name_the_row(tmp_path, rows, message):
    path = sheet(tmp_path, rows)
    with pytest.raises(ConfigError, match=message) as info:
        load_scene_sheet(path, SCENES_SCHEMA)
    assert str(path) in str(info.value)


def test_scene_sheet_missing_column(tmp_path):
    path = tmp_path / "scenes.tsv"
    path.write_text("scene\tsharp\nx\ty\n")
    with pytest.raises(ConfigError, match=r"columns \['blurry'\] missing"):
        load_scene_sheet(path, SCENES_SCHEMA)


@pytest.mark.slow
def test_snakemake_stops_before_any_job(tmp_path):
    work = make_workdir(tmp_path, {"extract.sharp.strid": 2})
    proc = run_snakemake(work, "-n", check=False)
    assert proc.returncode != 0
    out = proc.stdout + proc.stderr
    assert "unknown key 'extract.sharp.strid'" in out and "config/config.yaml" in out
    assert "Job stats" not in out and not (work / "results").exists()
    work2 = make_workdir(tmp_path / "b", scenes=[("demo", "results/demo/demo/sharp.mp4", "results/demo/demo/blurry.mp4"), ("demo", "x.mp4", "y.mp4")])
    proc = run_snakemake(work2, check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0 and "scene name 'demo' appears on rows 2, 3" in out and "x.mp4' does not exist" in out
    assert not (work2 / "results").exists()


def _leaves(node, path=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, path + (k,))
    else:
        yield path, node


def test_fuzzed_invalid_configs_always_name_the_offending_key():
    """Random typo'd keys and wrong-typed values anywhere in the shipped config: validation always fails
    and the message names the key path (so no job can start on them)."""
    import copy
    import random

    base = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    schema = ROOT / "workflow" / "schemas" / "config.schema.yaml"
    leaves = [(p, v) for p, v in _leaves(base) if p[0] != "scenes"]
    rng = random.Random(0)
    for trial in range(60):
        cfg = copy.deepcopy(base)
        path, value = rng.choice(leaves)
        node = cfg
        for k in path[:-1]:
            node = node[k]
        if trial % 2:  # a typo'd key next to a real one
            typo = path[-1] + "x"
            node[typo] = value
            expect = ".".join(path[:-1] + (typo,))
        else:  # a value of the wrong type (a dict is never a valid leaf)
            node[path[-1]] = {"oops": 1}
            expect = ".".join(path)
        with pytest.raises(ConfigError) as err:
            validate_config(cfg, schema, ["config/config.yaml"])
        assert expect in str(err.value) and "config/config.yaml" in str(err.value), (expect, str(err.value))
