"""Reconstruction of the sharp frames and registration of the blurry frames (pycolmap)."""

import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pycolmap
import pytest

from conftest import LUND, SMALL_DEMO, repo_data
from gsrealblur.analysis.pose_accuracy import pose_accuracy
from gsrealblur.capture.demo import DemoSettings, make_demo_capture
from gsrealblur.capture.frames import ExtractSettings, extract_scene
from gsrealblur.config import stage_section
from gsrealblur.io import CAMERAS_SCHEMA, POSES_INITIAL_SCHEMA, SHARP_POSES_SCHEMA, read_table
from gsrealblur.sfm import reconstruct as recon
from gsrealblur.sfm.reconstruct import SfMError, SfMSettings, covisibility_components, keep_largest_component, reconstruct_scene
from gsrealblur.sfm.register import RegisterSettings, estimate_scene_poses
from gsrealblur.shards import RegistrationError

pytestmark = pytest.mark.slow


def run_reconstruct(root: Path, name: str, frames: pd.DataFrame, **settings) -> dict:
    return reconstruct_scene(name, frames, root / "sfm", root / "cameras.parquet", root / "sharp_poses.parquet", SfMSettings(**settings))


def test_demo_reconstruction_recovers_ground_truth_poses(demo_scene):
    root = demo_scene["root"]
    sharp = read_table(root / "sharp_poses.parquet", SHARP_POSES_SCHEMA)
    assert sharp.registered.all() and len(sharp) == SMALL_DEMO["sharp_frames"]
    assert demo_scene["summary"]["mapper"] == "global"
    metrics, errors = pose_accuracy(demo_scene["gt"], demo_scene["frames"], sharp, demo_scene["poses"])
    assert metrics["sharp"]["rotation_deg_median"] < 0.15
    assert metrics["sharp"]["translation_spacing_median"] < 0.3
    assert metrics["blurry_initial"]["share"] >= 0.95
    assert metrics["blurry_initial"]["rotation_deg_median"] < 1.0
    # the pose columns really are world-to-camera: a 3D point of the model reprojects onto its keypoint
    rec = pycolmap.Reconstruction(str(root / "sfm" / "sparse"))
    assert rec.compute_mean_reprojection_error() < 1.0


def test_the_same_frames_give_the_same_model_to_the_bit_on_any_thread_count(demo_scene, tmp_path):
    """Image ids follow the frame names and the mappers run on one thread (sfm.reconstruct's notes): three
    reconstructions, two on 2 threads and one on 1, give the same cameras and poses to the bit, and the same
    3D points."""
    frames = demo_scene["frames"]
    tables = []
    for run, threads in enumerate((2, 2, 1)):
        out = tmp_path / str(run)
        reconstruct_scene("demo", frames, out / "sfm", out / "cameras.parquet", out / "sharp_poses.parquet", SfMSettings(), num_threads=threads)
        rec = pycolmap.Reconstruction(str(out / "sfm" / "sparse"))
        ids = {im.name: im.image_id for im in rec.images.values()}
        assert sorted(ids, key=ids.get) == sorted(ids), "image ids out of frame-name order"
        points = np.array(sorted(tuple(p.xyz) for p in rec.points3D.values()))
        tables.append((read_table(out / "cameras.parquet", CAMERAS_SCHEMA), read_table(out / "sharp_poses.parquet", SHARP_POSES_SCHEMA), points))
    for cams, poses, points in tables[1:]:
        pd.testing.assert_frame_equal(cams, tables[0][0], check_exact=True)
        pd.testing.assert_frame_equal(poses, tables[0][1], check_exact=True)
        assert np.array_equal(points, tables[0][2])


def test_the_stages_that_are_not_reproducible_on_threads_get_one(demo_scene, tmp_path, monkeypatch):
    """SIFT extraction, feature matching and the mappers run on one thread whatever the job was granted
    (sfm.reconstruct's notes: on two, matching now and then lost matches of a pair, in one build of many under
    load, too rarely for a repeat test to see); undistortion takes the job's threads."""
    seen = {}

    def spy(name, threads_of):
        real = getattr(pycolmap, name)

        def call(*args, **kwargs):
            seen[name] = threads_of(args, kwargs)
            return real(*args, **kwargs)
        monkeypatch.setattr(pycolmap, name, call)

    spy("extract_features", lambda a, k: k["extraction_options"].num_threads)
    spy("match_exhaustive", lambda a, k: k["matching_options"].num_threads)
    spy("global_mapping", lambda a, k: (a[3].num_threads, a[3].mapper.num_threads))
    spy("undistort_images", lambda a, k: k["num_threads"])
    run = tmp_path / "r"
    reconstruct_scene("demo", demo_scene["frames"], run / "sfm", run / "cameras.parquet", run / "sharp_poses.parquet", SfMSettings(), num_threads=2)
    assert seen == {"extract_features": 1, "match_exhaustive": 1, "global_mapping": (1, 1), "undistort_images": 2}


def test_undistorted_pinhole_camera_and_frames(demo_scene):
    root = demo_scene["root"]
    cams = read_table(root / "cameras.parquet", CAMERAS_SCHEMA)
    assert len(cams) == 1 and cams.model.iloc[0] == "PINHOLE" and cams.source_model.iloc[0] == "SIMPLE_RADIAL"
    fx_true = SMALL_DEMO["width"] / 2 / np.tan(np.radians(SMALL_DEMO["hfov_deg"]) / 2)
    # The self-calibrated focal length is the same in every run (deterministic SfM: 173.52 px here) but 4.4% above
    # the true 166.28 px, and 3% is the wrong bound for this capture: it does not determine the focal length that
    # well. Measured on it (GLOMAP, 2 threads): started from a prior of 140 / 166.3 (the truth) / 200 / 230 px
    # (the default, 1.2 x 192) it lands at 171.9 / 172.1 / 171.9 / 173.5 px, and with the focal held fixed the
    # mean reprojection error is 0.4248 px at 166.3, 0.4289 at 172 and 0.4450 at 180: 1% of error for 3.4% of
    # focal, a flat valley a 60-degree, 192 x 144 video with a short baseline cannot resolve; SIMPLE_PINHOLE and
    # PINHOLE give 173.3 and 172.5 px, so lens distortion is not the cause. 5% shows the calibration happened
    # (the prior is 38% off) and catches a regression of the size the folded models of GLOMAP give.
    assert cams.fx.iloc[0] == pytest.approx(fx_true, rel=0.05)
    und = pycolmap.Reconstruction(str(root / "sfm" / "undistorted" / "sparse"))
    assert all(c.model_name == "PINHOLE" for c in und.cameras.values())
    w, h = int(cams.width.iloc[0]), int(cams.height.iloc[0])
    sharp_img = cv2.imread(str(root / "sfm" / "undistorted" / "images" / "000001.png"))
    assert sharp_img.shape[:2] == (h, w)
    poses = demo_scene["poses"]
    for p in poses[poses.status == "registered"].undistorted_path:
        assert Path(p).exists() and cv2.imread(p).shape[:2] == (h, w)


def test_registration_leaves_the_sharp_model_bit_identical(demo_scene):
    before, after = demo_scene["digests"]
    assert before == after


def test_poses_initial_lists_every_blurry_frame(demo_scene):
    poses = read_table(demo_scene["root"] / "poses_initial.parquet", POSES_INITIAL_SCHEMA)
    assert poses["index"].tolist() == list(range(SMALL_DEMO["blurry_frames"]))
    ok = poses[poses.status == "registered"]
    assert (ok.num_inliers >= 25).all() and (ok.reprojection_error < 6).all() and (ok.reason == "").all()
    assert np.allclose(np.linalg.norm(ok[["qw", "qx", "qy", "qz"]].to_numpy(), axis=1), 1.0)


def test_blurry_frames_of_another_scene_fail_with_reasons(demo_scene, tmp_path):
    """Frames of a different (real) scene: each recorded as failed with a reason; the scene error names the scene."""
    frames = demo_scene["frames"]
    other = tmp_path / "other"
    other.mkdir()
    w, h = SMALL_DEMO["width"], SMALL_DEMO["height"]
    for i, f in enumerate(sorted(repo_data(LUND).glob("*.jpg"))[:5]):  # a street in Lund
        cv2.imwrite(str(other / f"{i:06d}.png"), cv2.resize(cv2.imread(str(f)), (w, h), interpolation=cv2.INTER_AREA))
    blurry = frames[frames.role == "blurry"].head(5).copy()
    blurry["path"] = [str(other / f"{i:06d}.png") for i in range(5)]
    mixed = pd.concat([frames[frames.role == "sharp"], blurry])
    root = demo_scene["root"]
    with pytest.raises(RegistrationError, match=r"scene 'demo': only 0/5 blurry frames registered"):
        estimate_scene_poses("demo", mixed, root / "sfm", tmp_path / "p.parquet", tmp_path / "u", RegisterSettings())
    table = estimate_scene_poses("demo", mixed, root / "sfm", tmp_path / "p.parquet", tmp_path / "u", RegisterSettings(min_registered_share=0.0))
    assert (table.status == "failed").all() and table.reason.str.len().gt(0).all()


def test_too_few_and_textureless_frames_give_scene_errors(tmp_path):
    flat = tmp_path / "flat"
    flat.mkdir()
    rng = np.random.default_rng(0)
    for i in range(6):
        cv2.imwrite(str(flat / f"{i:02d}.png"), np.full((120, 160, 3), 128, np.uint8) + rng.integers(0, 2, (120, 160, 3), dtype=np.uint8))
    frames = extract_scene("flat", flat, flat, tmp_path / "f", tmp_path / "f.parquet", ExtractSettings(), progress=False)
    with pytest.raises(SfMError, match=r"scene 'flat': .*(no model|registers 0/6)"):
        run_reconstruct(tmp_path / "a", "flat", frames)
    with pytest.raises(SfMError, match=r"scene 'few': only 2 sharp frames"):
        run_reconstruct(tmp_path / "b", "few", frames[frames["index"].isin([0, 1]) | (frames.role == "blurry")])
    assert not (tmp_path / "a" / "sfm").exists()  # nothing half-written


@pytest.fixture(scope="module")
def lund(tmp_path_factory):
    """The Lund street walk in tests/data (19 real photos, 800x600) through extract -> reconstruct, once.

    Sequential matching: the path a video takes (more than reconstruct.exhaustive_max_frames frames)."""
    root = tmp_path_factory.mktemp("lund")
    path = repo_data(LUND)
    frames = extract_scene("lund", path, path, root / "frames", root / "frames.parquet", ExtractSettings(), progress=False)
    summary = run_reconstruct(root, "lund", frames, matching="sequential")
    return {"root": root, "frames": frames, "summary": summary}


# Frames 11-24 of the Lund walk look along the street, from frame 25 on the walker has turned (SOURCE.md).
LUND_STRAIGHT = 14


def test_the_real_photographs_give_the_same_model_in_every_run(lund, tmp_path):
    """The Lund walk (19 real photos, sequential matching) three times at 2 threads: the fixture's run and two
    more give the same cameras and poses to the bit."""
    ref_cams = read_table(lund["root"] / "cameras.parquet", CAMERAS_SCHEMA)
    ref_poses = read_table(lund["root"] / "sharp_poses.parquet", SHARP_POSES_SCHEMA)
    for run in range(2):
        out = tmp_path / str(run)
        run_reconstruct(out, "lund", lund["frames"], matching="sequential")
        pd.testing.assert_frame_equal(read_table(out / "cameras.parquet", CAMERAS_SCHEMA), ref_cams, check_exact=True)
        pd.testing.assert_frame_equal(read_table(out / "sharp_poses.parquet", SHARP_POSES_SCHEMA), ref_poses, check_exact=True)


def test_real_photographs(lund):
    """Real photos: (nearly) every frame registered, sub-pixel reprojection, and the walked shape: a straight
    stretch looking along the direction of walking, then a turn."""
    from gsrealblur.geometry import camera_center, quat_to_rotmat

    summary = lund["summary"]
    assert summary["frames"] == 19 and summary["registered"] >= 18  # measured 19/19 (GLOMAP, 1-4 threads)
    assert summary["mapper"] == "global" and summary["matching"] == "sequential"
    assert summary["mean_reprojection_error_px"] < 1.0  # measured 0.51-0.56 px
    poses = read_table(lund["root"] / "sharp_poses.parquet", SHARP_POSES_SCHEMA).set_index("index").dropna()
    rotations = [quat_to_rotmat(q) for q in poses[["qw", "qx", "qy", "qz"]].to_numpy()]
    headings = pd.Series([r[2] for r in rotations], index=poses.index)  # viewing directions in the world
    centres = pd.DataFrame([camera_center(r, t) for r, t in zip(rotations, poses[["tx", "ty", "tz"]].to_numpy())], index=poses.index)
    straight = [i for i in headings.index if i < LUND_STRAIGHT]
    assert len(straight) >= LUND_STRAIGHT - 1
    straight_dir = np.mean([headings[i] for i in straight], axis=0)
    straight_dir /= np.linalg.norm(straight_dir)
    angle = lambda d: np.degrees(np.arccos(np.clip(np.dot(straight_dir, d), -1, 1)))
    cone = max(angle(headings[i]) for i in straight)
    turned = np.median([angle(headings[i]) for i in headings.index if i >= LUND_STRAIGHT])
    # measured: cone 4.9-5.0 deg, turned 18.4-18.6 deg, off-line spread 0.004, walk vs view 3.3-3.4 deg. A broken model
    # fails here: at 640x480 GLOMAP sometimes folds frames 22+ by ~100 deg (cone ~80 deg) at 0.55 px reprojection.
    assert cone < 10, f"frames 11-24 should look the same way, spread {cone:.1f} deg"
    assert turned > max(12.0, 1.5 * cone), f"frames 25+ turned only {turned:.1f} deg (straight spread {cone:.1f})"
    stretch = centres.loc[straight].to_numpy()
    _, spread, axes = np.linalg.svd(stretch - stretch.mean(0), full_matrices=False)
    assert spread[1] < 0.05 * spread[0], f"the camera centres of frames 11-24 are not on a line: {spread}"
    walk = min(angle(axes[0]), angle(-axes[0]))  # the principal axis has no sign
    assert walk < 15, f"the cameras of the straight stretch should look along the walk, not {walk:.1f} deg off it"


def test_incremental_fallback_when_global_fails(demo_scene, tmp_path, monkeypatch):
    """Global mapping finds no model: the incremental mapper runs and its model is kept. On the synthetic demo:
    COLMAP's incremental mapper is not reliable on the Lund forward walk (tests/data/lund/SOURCE.md)."""
    frames = demo_scene["frames"]
    real = recon.run_mapper
    monkeypatch.setattr(recon, "run_mapper", lambda kind, *a, **k: None if kind == "global" else real(kind, *a, **k))
    summary = run_reconstruct(tmp_path, "demo", frames)
    assert summary["mapper"] == "incremental" and summary["fallback"]["global_share"] == 0.0
    assert summary["fallback"]["incremental_share"] == 1.0 and summary["registered"] == SMALL_DEMO["sharp_frames"]


def test_covisibility_components(lund):
    rec = pycolmap.Reconstruction(str(lund["root"] / "sfm" / "sparse"))
    n = rec.num_reg_images()
    assert n >= 18
    assert len(covisibility_components(rec, 15)) == 1
    assert len(covisibility_components(rec, 10**9)) == n  # nobody shares that many points
    dropped = keep_largest_component(rec, 10**9)
    assert len(dropped) == n - 1 and rec.num_reg_images() == 1


def test_default_demo_meets_the_accuracy_targets(tmp_path):
    """The shipped demo config: every sharp frame registered, median rotation error < 0.1 deg, >= 95% blurry."""
    import yaml

    from conftest import ROOT

    config = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    gt = make_demo_capture(tmp_path / "capture", DemoSettings.from_config(config["demo"]), progress=False)
    frames = extract_scene("demo", tmp_path / "capture/sharp.mp4", tmp_path / "capture/blurry.mp4", tmp_path / "frames", tmp_path / "frames.parquet", ExtractSettings.from_config(config["extract"]), progress=False)
    reconstruct_scene("demo", frames, tmp_path / "sfm", tmp_path / "cameras.parquet", tmp_path / "sharp_poses.parquet", SfMSettings.from_config(stage_section(config, "reconstruct")),
                      num_threads=config["reconstruct"]["num_threads"])
    poses = estimate_scene_poses("demo", frames, tmp_path / "sfm", tmp_path / "poses_initial.parquet", tmp_path / "bu", RegisterSettings.from_config(stage_section(config, "estimate_pose")),
                                 num_threads=config["estimate_pose"]["num_threads"])
    metrics, _ = pose_accuracy(gt, frames, read_table(tmp_path / "sharp_poses.parquet", SHARP_POSES_SCHEMA), poses)
    assert metrics["sharp"]["registered"] == metrics["sharp"]["total"] == config["demo"]["sharp_frames"]
    assert metrics["sharp"]["rotation_deg_median"] < 0.1
    assert metrics["blurry_initial"]["share"] >= 0.95


def test_a_corrupt_frame_file_fails_that_frame_or_names_itself(demo_scene, tmp_path):
    """A corrupt blurry frame is one failed frame with its reason; a corrupt sharp frame stops SfM with its name."""
    from gsrealblur.capture.frames import FrameFileError

    frames = demo_scene["frames"].copy()
    blurry_dir = tmp_path / "blurry"
    shutil.copytree(Path(frames[frames.role == "blurry"].path.iloc[0]).parent, blurry_dir)
    frames.loc[frames.role == "blurry", "path"] = [str(blurry_dir / Path(p).name) for p in frames.loc[frames.role == "blurry", "path"]]
    bad = blurry_dir / Path(frames[frames.role == "blurry"].path.iloc[2]).name
    bad.write_bytes(bad.read_bytes()[:100])
    root = demo_scene["root"]
    table = estimate_scene_poses("demo", frames, root / "sfm", tmp_path / "p.parquet", tmp_path / "u", RegisterSettings())
    assert table["index"].tolist() == list(range(SMALL_DEMO["blurry_frames"]))
    assert table.loc[2, "status"] == "failed" and "frame file unreadable" in table.loc[2, "reason"]
    assert (table.drop(index=2).status == "registered").mean() >= 0.8
    sharp_dir = tmp_path / "sharp"
    shutil.copytree(Path(frames[frames.role == "sharp"].path.iloc[0]).parent, sharp_dir)
    frames.loc[frames.role == "sharp", "path"] = [str(sharp_dir / Path(p).name) for p in frames.loc[frames.role == "sharp", "path"]]
    (sharp_dir / Path(frames[frames.role == "sharp"].path.iloc[4]).name).write_bytes(b"")
    with pytest.raises(FrameFileError, match=r"scene 'demo': 1 extracted sharp frame\(s\) are not readable images .*sharp/000004.png; extract them again"):
        run_reconstruct(tmp_path / "r", "demo", frames)
