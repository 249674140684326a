"""Train/val/test splits that hold: whole scenes for a sheet of several, frame blocks for one scene; a
configuration that can only give an empty test split is refused at start-up; an empty test split after
filtering still finishes the build with a 'no images' row."""

import re

import pandas as pd
import pytest
import yaml

from conftest import ROOT, copy_build, make_workdir, run_snakemake
from gsrealblur.curate.pack import SceneInputs, pack_dataset
from gsrealblur.curate.splits import PackSettings, check_split_settings, frame_splits, scene_splits, share_count
from test_curate import GATE, run_filter

SCENES = ["alley", "bridge", "courtyard", "dock", "east-gate", "fountain"]


def test_share_counts_round_half_up_and_test_gets_at_least_one():
    assert [share_count(n, 0.25, True) for n in (1, 2, 3, 6, 8, 10)] == [1, 1, 1, 2, 2, 3]  # 0.5 -> 1, 2.5 -> 3 (not Python's 0, 2)
    assert [share_count(n, 0.125, False) for n in (2, 3, 4, 8)] == [0, 0, 1, 1]
    assert share_count(5, 0.0, True) == 0 and share_count(3, 1.0, True) == 3


def test_several_scenes_split_by_whole_scenes_with_a_seeded_choice():
    s = PackSettings(test_share=0.25, val_share=0.25, seed=0)
    split = scene_splits(SCENES, s)
    assert set(split) == set(SCENES)
    counts = pd.Series(split).value_counts().to_dict()
    assert counts == {"train": 3, "test": 2, "val": 1}  # test: round(6 x 0.25) = 2; val: round(4 x 0.25) = 1 of the rest
    assert scene_splits(list(reversed(SCENES)), s) == split  # the sheet's order does not matter, only the seed and the names
    choices = {tuple(sorted(k for k, v in scene_splits(SCENES, PackSettings(test_share=0.25, seed=seed)).items() if v == "test")) for seed in range(8)}
    assert len(choices) > 1  # the seed decides which scenes


def test_named_scenes_win_over_shares():
    split = scene_splits(SCENES, PackSettings(test_scenes=["dock"], val_scenes=["alley", "bridge"], test_share=0.5))
    assert split == {"alley": "val", "bridge": "val", "courtyard": "train", "dock": "test", "east-gate": "train", "fountain": "train"}
    split = scene_splits(SCENES, PackSettings(test_scenes=["dock"], val_share=0.2))  # val: round(5 x 0.2) = 1 of the others
    assert split["dock"] == "test" and list(split.values()).count("val") == 1
    assert scene_splits(["only"], PackSettings()) is None  # one scene: split by frames


def test_one_scene_splits_into_a_train_then_val_then_test_block_of_frames():
    idx = pd.Series([7, 0, 3, 1, 6, 2, 5, 4], index=list("abcdefgh"))  # any order: the blocks follow the frame index
    split = frame_splits(idx, PackSettings(test_share=0.25, val_share=0.125))
    by_index = dict(zip(idx, split))
    assert [by_index[i] for i in range(8)] == ["train"] * 5 + ["val"] + ["test"] * 2
    assert list(split.index) == list(idx.index)
    assert frame_splits(pd.Series(range(8)), PackSettings(test_share=0.25, val_share=0.0)).tolist() == ["train"] * 6 + ["test"] * 2


def pack_section(name):
    return yaml.safe_load((ROOT / "config" / name).read_text())["pack"]


@pytest.mark.parametrize("name", ["config.yaml", "paper.yaml"])
@pytest.mark.parametrize("scenes", [["demo"], ["a", "b"], SCENES])
def test_shipped_configs_give_a_test_split_for_one_two_or_six_scenes(name, scenes):
    assert check_split_settings({"pack": pack_section(name)}, scenes) == []


@pytest.mark.parametrize(
    "edit, scenes, message",
    [
        # paper.yaml as it was: no test scene named, no share
        ({"test_scenes": [], "test_share": 0.0}, ["demo"], r"pack.test_share is 0.0 and the sheet has one scene: the test split would be empty"),
        ({"test_scenes": [], "test_share": 0.0}, SCENES, r"pack.test_scenes is empty and pack.test_share is 0.0: the test split would be empty"),
        ({"test_scenes": ["nowhere"]}, SCENES, r"pack.test_scenes names scenes not in the scene sheet: nowhere"),
        ({"val_scenes": ["nowhere"]}, SCENES, r"pack.val_scenes names scenes not in the scene sheet: nowhere"),
        ({"test_scenes": ["a"], "val_scenes": ["b"]}, ["a", "b"], r"take all 2 scenes, leaving none to train on"),
        ({"test_share": 0.5, "val_share": 1.0}, ["a", "b", "c"], r"\(2: pack.test_share\) and the validation split \(1: pack.val_share\) take all 3"),
        ({"test_scenes": ["a"], "val_scenes": ["a"]}, SCENES + ["a"], r"pack.test_scenes and pack.val_scenes both name a"),
        ({"test_scenes": ["demo"]}, ["demo"], r"pack.test_scenes name\(s\) the sheet's only scene 'demo'"),
        ({"test_share": 0.75, "val_share": 0.25}, ["demo"], r"pack.test_share \(0.75\) \+ pack.val_share \(0.25\) >= 1"),
    ],
)
def test_settings_that_cannot_give_a_test_and_a_train_split_are_refused_naming_the_keys(edit, scenes, message):
    section = {**pack_section("config.yaml"), **edit}
    problems = check_split_settings({"pack": section}, scenes)
    assert problems and any(re.search(message, p) for p in problems), problems


def test_the_workflow_refuses_an_empty_test_split_before_any_job(tmp_path):
    work = make_workdir(tmp_path, {"pack.test_share": 0.0})
    proc = run_snakemake(work, "-n", check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert "pack.test_share is 0.0 and the sheet has one scene: the test split would be empty" in out
    assert "config/scenes.tsv" in out and "Job stats" not in out


def two_scenes(tmp_path):
    scenes = []
    for name in ("s1", "s2"):
        pairs, patches, (refined, renders, scores) = run_filter(tmp_path / name)
        for table in (pairs, patches, refined, renders, scores):
            if "scene" in table.columns:
                table["scene"] = name
        scenes.append(SceneInputs(name, pairs.reset_index(), patches, scores, refined, renders, GATE))
    return scenes


def test_a_two_scene_dataset_has_disjoint_train_and_test_scenes(tmp_path):
    out = tmp_path / "dataset"
    manifest = pack_dataset(two_scenes(tmp_path), PackSettings(test_share=0.25, val_share=0.125), out)
    per_scene = manifest.groupby("scene").split.unique()
    assert all(len(v) == 1 for v in per_scene)  # every scene in exactly one split
    assert sorted(v[0] for v in per_scene) == ["test", "train"]  # 2 scenes: one test (at least one), no val (round(1 x 0.125) = 0)
    test_scene = per_scene[per_scene.map(lambda v: v[0] == "test")].index[0]
    files = {p.relative_to(out).parts[:3] for p in out.glob("*/*/*/*.png")}
    assert ("test", "blurry", test_scene) in files and not any(f[0] == "train" and f[2] == test_scene for f in files)
    card = (out / "README.md").read_text()
    assert "Split by whole scenes" in card and f"| test | {test_scene} |" in card


@pytest.mark.slow
def test_a_one_scene_build_whose_test_pairs_are_all_rejected_finishes_with_a_no_images_row(fast_build, tmp_path):
    """The demo's 8 blurry frames: 5 train, 1 val, 2 test (pack defaults); the review file rejects both test
    frames (in a copy of the session's fast build). The build finishes; evaluate marks demo-test 'no images' with
    the reason; NAFNet validated on val."""
    work = copy_build(fast_build, tmp_path)
    (work / "config" / "reviews").mkdir(exist_ok=True)
    (work / "config" / "reviews" / "demo.tsv").write_text("name\tdecision\tnote\ttime\n000006.png\treject\t\t\n000007.png\treject\t\t\n")
    run_snakemake(work, "results/evaluate/summary.parquet")  # the dataset, the model and its evaluation (not the side reports)
    manifest = pd.read_parquet(work / "results/dataset/manifest.parquet").query("kind == 'pair'").set_index("frame")
    assert manifest.split.tolist() == ["train"] * 5 + ["val"] + ["test"] * 2
    assert not manifest.loc[["000006.png", "000007.png"], "kept"].any()
    summary = pd.read_parquet(work / "results/evaluate/summary.parquet")
    demo = summary[summary.benchmark == "demo-test"]
    assert set(demo.method) == {"input", "nafnet"} and (demo.images == 0).all()
    assert demo.note.str.startswith("no images: all 2 pairs of the 'test' split").all() and demo.note.str.contains("rejected_in_review 2").all()
    assert "no images" in (work / "results/evaluate/summary.md").read_text()
    assert manifest.loc["000005.png", "kept"]  # the val frame (FAST_WORKFLOW's gates are off)
    train_log = (work / "results/logs/train_deblur/train_deblur.log").read_text()
    assert "1 validation images" in train_log and "no validation" not in train_log  # val_images 1, from the val split
