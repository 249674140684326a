"""The dataset fingerprint (file hashes in the manifest, the dataset digest) and `gsrealblur dataset-diff`."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest
from conftest import bundled_photo

from gsrealblur.cli import main as cli
from gsrealblur.curate.fingerprint import config_digest, dataset_diff, dataset_digest, diff_text, hash_files
from gsrealblur.geometry import rotmat_to_quat, so3_exp
from gsrealblur.io import MANIFEST_SCHEMA, file_sha256, read_table, write_image, write_table

FX = 200.0


def make_dataset(folder, frames=("000001.png", "000002.png", "000003.png"), rotate_deg=None, kept=None, brighten=None):
    """A dataset folder of real-photo pairs: blurry (the photo blurred), sharp (the photo), mask, and a manifest
    whose rows name them; ``rotate_deg``, ``kept``, ``brighten``: per-frame changes."""
    import cv2

    photo = (bundled_photo("astronaut", (96, 72)) * 255).round().astype(np.uint8)
    rows = []
    for i, name in enumerate(frames):
        sharp = np.roll(photo, 5 * i, axis=1)
        if brighten and name in brighten:
            sharp = np.clip(sharp.astype(int) + brighten[name], 0, 255).astype(np.uint8)
        paths = {k: f"train/{k}/s/{name}" for k in ("blurry", "sharp", "mask")}
        write_image(folder / paths["blurry"], cv2.blur(sharp, (5, 5)))
        write_image(folder / paths["sharp"], sharp)
        write_image(folder / paths["mask"], np.full(sharp.shape[:2], 255, np.uint8))
        angle = np.radians((rotate_deg or {}).get(name, 0.0))
        q = rotmat_to_quat(so3_exp(np.array([0.0, angle, 0.0])))
        row = {c: None for c in MANIFEST_SCHEMA.names}
        is_kept = True if kept is None else kept.get(name, True)
        row.update(scene="s", frame=name, index=i, kind="pair", split="train", kept=is_kept, reasons="" if is_kept else "low_quality", review="",
                   blurry_path=paths["blurry"], sharp_path=paths["sharp"], mask_path=paths["mask"], image_width=96, image_height=72,
                   qw=q[0], qx=q[1], qy=q[2], qz=q[3], tx=0.1 * i, ty=0.0, tz=0.0, fx=FX, fy=FX, quality=50.0 + i)
        rows.append(row)
    manifest = hash_files(pd.DataFrame(rows, columns=MANIFEST_SCHEMA.names), folder)
    write_table(manifest, folder / "manifest.parquet", MANIFEST_SCHEMA)
    return read_table(folder / "manifest.parquet", MANIFEST_SCHEMA)


def test_the_digest_covers_every_row_and_file_but_not_the_row_order(tmp_path):
    manifest = make_dataset(tmp_path / "a")
    digest = dataset_digest(manifest)
    assert digest.startswith("sha256:") and len(digest) == 7 + 64
    assert dataset_digest(manifest.iloc[::-1].reset_index(drop=True)) == digest  # the order rows are listed in does not matter
    assert manifest.sharp_sha256.iloc[0] == file_sha256(tmp_path / "a" / manifest.sharp_path.iloc[0])
    changed = manifest.copy()
    changed.loc[1, "sharp_sha256"] = "0" * 64  # one file's bytes
    assert dataset_digest(changed) != digest
    changed = manifest.copy()
    changed.loc[2, "quality"] = np.nextafter(changed.loc[2, "quality"], 100.0)  # one float by one ulp
    assert dataset_digest(changed) != digest
    assert config_digest({"a": 1, "b": {"c": [1.5, None]}}) == config_digest({"b": {"c": [1.5, None]}, "a": 1})  # key order
    assert config_digest({"a": 1.0}) != config_digest({"a": 1.0000000001})


def test_dataset_diff_says_identical_for_two_builds_of_the_same_bytes(tmp_path, capsys):
    make_dataset(tmp_path / "a")
    make_dataset(tmp_path / "b")
    diff = dataset_diff(tmp_path / "a", tmp_path / "b")
    assert diff["identical"] and diff["digest_a"] == diff["digest_b"]
    assert diff_text(diff).rstrip().endswith("identical")
    assert cli(["dataset-diff", str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    assert capsys.readouterr().out.rstrip().endswith("identical")


def test_dataset_diff_names_exactly_the_changed_pairs(tmp_path, capsys):
    make_dataset(tmp_path / "a")
    make_dataset(tmp_path / "b", frames=("000001.png", "000002.png", "000004.png"), rotate_deg={"000002.png": 0.5},
                 kept={"000001.png": False}, brighten={"000002.png": 4})
    diff = dataset_diff(tmp_path / "a", tmp_path / "b")
    assert not diff["identical"]
    assert diff["added"] == ["s/000004.png"] and diff["removed"] == ["s/000003.png"]
    changed = {(c["row"], c["file"]): c for c in diff["pixels_changed"]}
    assert set(changed) == {("s/000002.png", "blurry"), ("s/000002.png", "sharp")}  # the mask is the same
    sharp = changed[("s/000002.png", "sharp")]
    assert sharp["max_abs_diff"] == 4 and sharp["psnr"] == pytest.approx(10 * np.log10(255**2 / 16), abs=0.5)  # +4 levels, a few clipped
    moved = diff["poses_moved"]
    assert [m["row"] for m in moved] == ["s/000002.png"]
    assert moved[0]["rotation_deg"] == pytest.approx(0.5, abs=1e-9) and moved[0]["rotation_px"] == pytest.approx(FX * np.radians(0.5), rel=1e-9)
    assert diff["verdicts_flipped"] == [{"row": "s/000001.png", "a": "kept", "b": "rejected (low_quality)"}]
    assert diff["columns_changed"] == {}  # nothing else differs
    json_path = tmp_path / "diff.json"
    assert cli(["dataset-diff", str(tmp_path / "a"), str(tmp_path / "b"), "--json", str(json_path)]) == 1
    out = capsys.readouterr().out
    assert "rows added: 1" in out and "s/000002.png sharp: max abs diff 4 levels" in out and "verdicts flipped: 1" in out
    assert json.loads(json_path.read_text())["added"] == ["s/000004.png"]


def test_dataset_diff_takes_build_folders_and_says_where_a_dataset_is_missing(tmp_path, capsys):
    make_dataset(tmp_path / "a" / "results" / "dataset")
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    assert dataset_diff(tmp_path / "a", tmp_path / "b")["identical"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"empty: no manifest.parquet here nor in .*empty/results/dataset"):
        dataset_diff(tmp_path / "a", tmp_path / "empty")
    assert cli(["dataset-diff", str(tmp_path / "a"), str(tmp_path / "empty")]) == 2
    assert "no manifest.parquet" in capsys.readouterr().err


def test_the_digest_is_the_same_before_and_after_the_round_trip_through_parquet(tmp_path):
    """An all-null column (no patches: patch None in memory, NaN once read back) and a None/NaN string:
    the same digest, so the one the summary records is the one recomputed from manifest.parquet."""
    manifest = make_dataset(tmp_path / "a")
    in_memory = manifest.astype(object).where(manifest.notna(), None)  # None everywhere pandas would put NaN
    assert in_memory.patch.isna().all()
    assert dataset_digest(in_memory) == dataset_digest(manifest) == dataset_digest(read_table(tmp_path / "a" / "manifest.parquet", MANIFEST_SCHEMA))


def test_dataset_diff_reads_a_dataset_packed_before_the_fingerprint_and_reports_missing_files(tmp_path):
    make_dataset(tmp_path / "a")
    make_dataset(tmp_path / "b", brighten={"000003.png": 9})
    old = pd.read_parquet(tmp_path / "a" / "manifest.parquet").drop(columns=["blurry_sha256", "sharp_sha256", "mask_sha256"])
    old.to_parquet(tmp_path / "a" / "manifest.parquet")  # an older build: no hash columns
    (tmp_path / "b" / "train/sharp/s/000003.png").unlink()  # and a file gone from the other
    diff = dataset_diff(tmp_path / "a", tmp_path / "b")
    sharp = [c for c in diff["pixels_changed"] if c["file"] == "sharp"]
    assert [c["row"] for c in sharp] == ["s/000003.png"] and sharp[0]["missing"] == [str(tmp_path / "b" / "train/sharp/s/000003.png")]
    assert "file missing" in diff_text(diff)
