"""Lineage in the manifest (source capture, frame, notes, camera, SfM/3DGS summaries), the packed scene
tables, the dataset card, and the manifest read as a user would: DuckDB SQL and Hugging Face ``datasets``."""

import re

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from gsrealblur.curate.pack import PackSettings, SceneInputs, pack_dataset, scene_lineage
from gsrealblur.io import MANIFEST_SCHEMA
from test_curate import GATE, run_filter

SFM = {"scene": "s1", "frames": 24, "registered": 23, "share": 23 / 24, "mapper": "global", "points3D": 4321, "mean_reprojection_error_px": 0.61,
       "mean_track_length": 4.5, "camera": {"model": "OPENCV"}}
GATE_3DGS = {**GATE, "mean_holdout_ssim": 0.91, "steps": 30000, "num_gaussians": 123456}


def cameras():
    return pd.DataFrame([{"camera_id": 1, "model": "PINHOLE", "width": 320, "height": 240, "fx": 250.0, "fy": 251.0, "cx": 160.5, "cy": 119.5,
                          "source_model": "OPENCV", "source_width": 330, "source_height": 248, "source_params": [260.0, 261.0, 165.0, 124.0, 0.01, -0.002, 0.0, 0.0]}])


def frames(scene, n=6, video=True, source_name=True):
    """frames.parquet of a scene: n sharp and n blurry frames, every second frame of the capture kept."""
    rows = []
    for role in ("sharp", "blurry"):
        for i in range(n):
            src = 2 * i + (1 if role == "blurry" else 0)
            row = {"scene": scene, "role": role, "index": i, "source_index": src, "time": src / 30.0 if video else None,
                   "path": f"results/scenes/{scene}/frames/{role}/{i:06d}.png", "width": 330, "height": 248, "sharpness": 100.0, "held_out": False,
                   "source": f"captures/{scene}/{role}.mp4" if video else f"captures/{scene}/{role}"}
            if source_name:
                row["source_name"] = f"{role}.mp4" if video else f"IMG_{1000 + src}.JPG"
            rows.append(row)
    return pd.DataFrame(rows)


def scene_inputs(tmp_path, name, **frame_kw):
    pairs, patches, (refined, renders, scores) = run_filter(tmp_path / name)
    for table in (patches, refined, renders, scores):
        if "scene" in table.columns:
            table["scene"] = name
    f = frames(name, **frame_kw)
    frames_path = tmp_path / name / "frames.parquet"
    f.to_parquet(frames_path)
    cameras_path = tmp_path / name / "cameras.parquet"
    cameras().to_parquet(cameras_path)
    return SceneInputs(name, pairs.reset_index(), patches, scores, refined, renders, GATE_3DGS, frames=f, cameras=cameras(), sfm={**SFM, "scene": name},
                       sheet={"sharp": f"captures/{name}/sharp.mp4", "blurry": f"captures/{name}/blurry.mp4", "notes": f"{name}: a courtyard at dusk"},
                       files={"frames.parquet": str(frames_path), "cameras.parquet": str(cameras_path)})


def test_every_pair_and_patch_carries_its_lineage_and_the_scene_tables_are_packed(tmp_path):
    out = tmp_path / "dataset"
    manifest = pack_dataset([scene_inputs(tmp_path, "s1")], PackSettings(test_share=0.34), out)
    assert pq.read_table(out / "manifest.parquet").schema.equals(MANIFEST_SCHEMA)
    pair = manifest[(manifest.kind == "pair")].set_index("frame").loc["000004.png"]
    assert (pair.source_path, pair.source_name, pair.source_index, pair.source_time) == ("captures/s1/blurry.mp4", "blurry.mp4", 9, pytest.approx(9 / 30))
    assert (pair.frame_width, pair.frame_height, pair.sharp_source_path, pair.scene_notes) == (330, 248, "captures/s1/sharp.mp4", "s1: a courtyard at dusk")
    assert (pair.camera_model, pair.camera_width, pair.camera_height, pair.fx, pair.fy, pair.cx, pair.cy) == ("PINHOLE", 320, 240, 250.0, 251.0, 160.5, 119.5)
    assert pair.source_camera_model == "OPENCV" and list(pair.source_camera_params) == [260.0, 261.0, 165.0, 124.0, 0.01, -0.002, 0.0, 0.0]
    assert (pair.scene_sfm_mapper, pair.scene_sfm_frames, pair.scene_sfm_registered, pair.scene_sfm_points3d) == ("global", 24, 23, 4321)
    assert pair.scene_sfm_reprojection_error_px == pytest.approx(0.61) and pair.scene_sfm_track_length == pytest.approx(4.5)
    assert (pair.scene_holdout_ssim, pair.scene_gate_psnr, pair.scene_3dgs_steps, pair.scene_3dgs_gaussians) == (0.91, 28.0, 30000, 123456)
    pairs = manifest[manifest.kind == "pair"]
    assert pairs.source_index.tolist() == [2 * i + 1 for i in range(6)]  # rejected pairs keep their lineage too
    patches = manifest[manifest.kind == "patch"]
    assert len(patches) and (patches.source_index == pairs.set_index("frame").loc[patches.frame, "source_index"].to_numpy()).all()
    assert (patches.fx == 250.0).all()
    packed = pd.read_parquet(out / "scenes/s1/frames.parquet")
    pd.testing.assert_frame_equal(packed, pd.read_parquet(tmp_path / "s1/frames.parquet"))
    assert (out / "scenes/s1/cameras.parquet").is_file() and '"mapper": "global"' in (out / "scenes/s1/scene.json").read_text()
    card = (out / "README.md").read_text()
    assert "undistorted PINHOLE camera" in card and "source_index" in card and "scenes/<scene>/frames.parquet" in card
    assert "| s1 | 31.00 | pass | 6 | 2 | s1: a courtyard at dusk |" in card


def test_image_folder_frames_keep_their_file_names_and_older_tables_fall_back():
    def lineage(**kw):
        return scene_lineage(SceneInputs("s1", *[pd.DataFrame()] * 5, GATE, frames=frames("s1", **kw)))[1].set_index("index")

    folder = lineage(video=False)
    assert folder.source_name.tolist() == [f"IMG_{1000 + 2 * i + 1}.JPG" for i in range(6)] and folder.source_time.isna().all()
    assert folder.source_path.eq("captures/s1/blurry").all() and folder.source_index.tolist() == [1, 3, 5, 7, 9, 11]
    # a frames.parquet written before the source_name column: a video's name is its file's; an image folder's is unknown
    assert lineage(source_name=False).source_name.eq("blurry.mp4").all()
    old_folder = lineage(video=False, source_name=False)
    assert old_folder.source_name.isna().all() and old_folder.source_index.notna().all()
    # no frames table at all: the per-pair lineage columns stay null, the scene's are still there
    per_scene, table = scene_lineage(SceneInputs("s1", *[pd.DataFrame()] * 5, GATE_3DGS, cameras=cameras()))
    assert table.empty and per_scene["fx"] == 250.0 and per_scene["scene_3dgs_steps"] == 30000


@pytest.fixture(scope="module")
def two_scene_dataset(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("lineage")
    out = tmp_path / "dataset"
    manifest = pack_dataset([scene_inputs(tmp_path, "s1"), scene_inputs(tmp_path, "s2")], PackSettings(test_scenes=["s2"]), out)
    return out, manifest


def test_the_manifest_reads_in_duckdb(two_scene_dataset):
    duckdb = pytest.importorskip("duckdb")
    out, manifest = two_scene_dataset
    path = str(out / "manifest.parquet")
    counts = dict(duckdb.sql(f"SELECT split, count(*) FROM read_parquet('{path}') WHERE kind = 'pair' AND kept GROUP BY split ORDER BY split").fetchall())
    assert counts == {"test": 2, "train": 2}
    expected = manifest[(manifest.kind == "pair") & manifest.kept].groupby("split").size().to_dict()
    assert counts == expected
    scenes = duckdb.sql(f"SELECT DISTINCT scene, split FROM read_parquet('{path}') ORDER BY scene").fetchall()
    assert scenes == [("s1", "train"), ("s2", "test")]
    (fx, params), = duckdb.sql(f"SELECT fx, source_camera_params FROM read_parquet('{path}') LIMIT 1").fetchall()
    assert fx == 250.0 and params[4] == pytest.approx(0.01)


def test_the_manifest_loads_with_hugging_face_datasets_by_the_cards_recipe(two_scene_dataset, tmp_path, monkeypatch):
    out, manifest = two_scene_dataset
    cache = tmp_path / "hf_cache"
    for var, value in (("HF_DATASETS_OFFLINE", "1"), ("HF_HUB_OFFLINE", "1"), ("HF_HOME", str(cache)), ("HF_DATASETS_CACHE", str(cache / "datasets"))):
        monkeypatch.setenv(var, value)
    datasets = pytest.importorskip("datasets")
    monkeypatch.setattr(datasets.config, "HF_DATASETS_CACHE", cache / "datasets")  # in case another test imported datasets first
    rows = datasets.load_dataset("parquet", data_files=str(out / "manifest.parquet"), split="train", cache_dir=str(cache))
    assert rows.num_rows == len(manifest) and set(MANIFEST_SCHEMA.names) <= set(rows.column_names)
    # the card's recipe, run as written (its root pointed at this dataset)
    recipe = re.search(r"```python\n(.*?)```", (out / "README.md").read_text(), flags=re.S).group(1)
    recipe = re.sub(r'^root = ".*?"', f"root = {str(out)!r}", recipe, flags=re.M)
    scope = {}
    exec(compile(recipe, "README.md recipe", "exec"), scope)
    pairs = scope["pairs"]
    kept_test = manifest[(manifest.kind == "pair") & manifest.kept & (manifest.split == "test")]
    assert pairs.num_rows == len(kept_test) == 2
    first = pairs[0]
    assert first["blurry"].size == (320, 240) and np.asarray(first["sharp"]).shape == (240, 320, 3)
    assert first["scene"] == "s2" and first["source_index"] == kept_test.source_index.iloc[0]
