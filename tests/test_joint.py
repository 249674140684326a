"""estimate_pose.mode joint: one GLOMAP model of the sharp and blurry frames, Sim(3)-aligned to the sharp model."""

import copy
import json

import cv2
import numpy as np
import pandas as pd
import pycolmap
import pytest
import yaml

from conftest import LUND, ROOT, SMALL_DEMO, digest_dir, repo_data
from gsrealblur.analysis.pose_accuracy import pose_accuracy
from gsrealblur.config import ConfigError, validate_config
from gsrealblur.geometry import camera_centers, mean_spacing, quat_to_rotmat, rotation_error_deg
from gsrealblur.io import POSES_INITIAL_SCHEMA, SHARP_POSES_SCHEMA, read_table
from gsrealblur.sfm.joint import align_to_sharp
from gsrealblur.sfm.register import RegisterSettings, estimate_scene_poses

JOINT = RegisterSettings(mode="joint")


def _poses(table: pd.DataFrame):
    rots = quat_to_rotmat(table[["qw", "qx", "qy", "qz"]].to_numpy())
    return rots, camera_centers(rots, table[["tx", "ty", "tz"]].to_numpy())


@pytest.fixture(scope="module")
def joint(demo_scene, tmp_path_factory):
    """The small demo's blurry frames placed in joint mode (the sharp model of the shared demo_scene fixture)."""
    root, out = demo_scene["root"], tmp_path_factory.mktemp("joint")
    before = digest_dir(root / "sfm" / "sparse"), digest_dir(root / "sfm" / "undistorted" / "sparse")
    table = estimate_scene_poses("demo", demo_scene["frames"], root / "sfm", out / "poses_initial.parquet", out / "blurry_undistorted", JOINT,
                                 summary_path=out / "localisation.json")
    after = digest_dir(root / "sfm" / "sparse"), digest_dir(root / "sfm" / "undistorted" / "sparse")
    return {"out": out, "table": table, "summary": json.loads((out / "localisation.json").read_text()), "digests": (before, after)}


@pytest.mark.slow
def test_joint_mode_places_frames_as_register_mode_and_ground_truth(demo_scene, joint):
    """Every blurry frame placed; its pose agrees with register mode's (same frame) and with the ground truth."""
    table = read_table(joint["out"] / "poses_initial.parquet", POSES_INITIAL_SCHEMA)
    assert table["index"].tolist() == list(range(SMALL_DEMO["blurry_frames"]))
    assert (table.status == "registered").all() and (table.reason == "").all()
    assert (table.num_inliers >= 25).all() and (table.reprojection_error < 2.0).all()
    # against register mode (the same frames, the same sharp model frame): measured 0.04-0.1 deg, 0.02-0.06 spacings
    sharp = read_table(demo_scene["root"] / "sharp_poses.parquet", SHARP_POSES_SCHEMA)
    spacing = mean_spacing(_poses(sharp.sort_values("index"))[1])
    reg = demo_scene["poses"].set_index("index").loc[table["index"]]
    (r_j, c_j), (r_r, c_r) = _poses(table), _poses(reg)
    rot = [rotation_error_deg(a, b) for a, b in zip(r_j, r_r)]
    dist = np.linalg.norm(c_j - c_r, axis=1) / spacing
    assert max(rot) < 0.5 and max(dist) < 0.25, (rot, dist)
    # against ground truth: measured rotation median 0.19 deg, translation median 0.13 spacings (register: 0.18, 0.09)
    metrics, _ = pose_accuracy(demo_scene["gt"], demo_scene["frames"], sharp, table)
    assert metrics["blurry_initial"]["share"] == 1.0
    assert metrics["blurry_initial"]["rotation_deg_median"] < 0.5
    assert metrics["blurry_initial"]["translation_spacing_median"] < 0.3
    # the later stages work unchanged: undistorted to the sharp model's PINHOLE grid, the sharp model untouched
    und = pycolmap.Reconstruction(str(demo_scene["root"] / "sfm" / "undistorted" / "sparse"))
    (cam,) = und.cameras.values()
    for path in table.undistorted_path:
        assert cv2.imread(path).shape[:2] == (cam.height, cam.width)
    assert joint["digests"][0] == joint["digests"][1]


@pytest.mark.slow
def test_joint_mode_reports_the_alignment_residual(joint):
    """The Sim(3) to the sharp model is fitted on all 24 shared sharp frames; its residual is small and reported;
    the shared camera stayed fixed."""
    s = joint["summary"]
    assert s["mode"] == "joint" and s["registered"] == s["blurry_frames"] == SMALL_DEMO["blurry_frames"] and s["share"] == 1.0
    a = s["joint"]["alignment"]
    assert a["shared_sharp_frames"] == a["inliers"] == SMALL_DEMO["sharp_frames"]
    # measured: median 0.02-0.03, max 0.04-0.06 spacings; rotation median 0.05 deg
    assert a["residual_median_spacings"] < 0.1 and a["residual_max_spacings"] < 0.2
    assert a["residual_median"] == pytest.approx(a["residual_median_spacings"] * a["mean_sharp_spacing"])
    assert a["rotation_residual_median_deg"] < 0.15
    assert s["joint"]["camera_max_param_change"] == 0.0
    assert s["joint"]["mapper"] == "global" and s["joint"]["fallback"] is None


def test_sim3_alignment_recovers_a_known_similarity_and_names_the_outlier(demo_scene):
    """align_to_sharp on a copy of the sharp model moved by a known Sim(3), one camera displaced by 3 spacings:
    the similarity is recovered from the other cameras; the displaced one is the residual max and no inlier."""
    sharp = pycolmap.Reconstruction(str(demo_scene["root"] / "sfm" / "sparse"))
    moved = pycolmap.Reconstruction(sharp)
    truth = pycolmap.Sim3d(2.5, pycolmap.Rotation3d(np.array([0.3, -0.2, 0.1])), np.array([1.0, -2.0, 0.5]))
    moved.transform(truth)
    ids = sorted(sharp.reg_image_ids())
    a0 = align_to_sharp(moved, sharp, JOINT)[1]
    spacing = a0["mean_sharp_spacing"]
    image = moved.images[ids[5]]
    cfw = image.cam_from_world()
    shift = cfw.rotation * np.array([3.0 * spacing * truth.scale, 0.0, 0.0])  # 3 spacings sideways, in moved's units
    moved.frames[image.frame_id].rig_from_world = pycolmap.Rigid3d(cfw.rotation, cfw.translation - shift)
    sim, a = align_to_sharp(moved, sharp, JOINT)
    assert sim is not None and a["inliers"] == len(ids) - 1 and a["shared_sharp_frames"] == len(ids)
    assert sim.scale == pytest.approx(1 / truth.scale, rel=1e-6)
    assert a["residual_median_spacings"] < 1e-6 and a["residual_max_spacings"] == pytest.approx(3.0, rel=1e-3)
    assert a["rotation_residual_max_deg"] < 1e-5
    # fewer than 3 shared frames: no alignment
    few = pycolmap.Reconstruction(sharp)
    for i in ids[2:]:
        few.deregister_frame(few.images[i].frame_id)
    assert align_to_sharp(few, sharp, JOINT)[0] is None


@pytest.mark.slow
def test_frames_joint_mode_cannot_place_keep_a_row_with_the_reason(demo_scene, tmp_path):
    """Frames of another scene and a flat frame are not placed and keep their row and reason, beside placed frames;
    a joint model that cannot be aligned fails every frame with that reason."""
    frames = demo_scene["frames"]
    other = tmp_path / "other"
    other.mkdir()
    w, h = SMALL_DEMO["width"], SMALL_DEMO["height"]
    blurry = frames[frames.role == "blurry"].copy()
    for i, f in zip((1, 4), sorted(repo_data(LUND).glob("*.jpg"))[:2]):  # a street in Lund
        cv2.imwrite(str(other / f"{i:06d}.png"), cv2.resize(cv2.imread(str(f)), (w, h), interpolation=cv2.INTER_AREA))
        blurry.loc[blurry["index"] == i, "path"] = str(other / f"{i:06d}.png")
    cv2.imwrite(str(other / "000006.png"), np.full((h, w, 3), 128, np.uint8))
    blurry.loc[blurry["index"] == 6, "path"] = str(other / "000006.png")
    mixed = pd.concat([frames[frames.role == "sharp"], blurry])
    root = demo_scene["root"]
    table = estimate_scene_poses("demo", mixed, root / "sfm", tmp_path / "p.parquet", tmp_path / "u", JOINT, summary_path=tmp_path / "s.json")
    assert table["index"].tolist() == list(range(SMALL_DEMO["blurry_frames"]))
    failed = table.set_index("index").status != "registered"
    assert failed[[1, 4, 6]].all() and not failed.drop([1, 4, 6]).any()
    reasons = table.set_index("index").reason
    assert reasons[6].startswith("too few features")
    assert all(reasons[i].startswith(("not in the joint model", "in a weakly connected", "too few observations")) for i in (1, 4)), reasons
    assert (table.loc[failed.to_numpy(), "undistorted_path"] == "").all() and np.isnan(table.loc[failed.to_numpy(), "qw"]).all()
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["registered"] == SMALL_DEMO["blurry_frames"] - 3 and sum(summary["reasons"].values()) == 3
    # an impossible alignment threshold: the joint model is not aligned, every frame keeps its row with that reason
    tight = RegisterSettings(mode="joint", joint_max_alignment_error=1e-9, min_registered_share=0.0)
    table = estimate_scene_poses("demo", frames, root / "sfm", tmp_path / "p2.parquet", tmp_path / "u2", tight)
    assert (table.status == "failed").all() and table.reason.str.startswith("the joint model could not be aligned").all()


def test_unknown_mode_is_refused_at_start_up_naming_the_key():
    config = copy.deepcopy(yaml.safe_load((ROOT / "config" / "config.yaml").read_text()))
    schema = ROOT / "workflow" / "schemas" / "config.schema.yaml"
    config["estimate_pose"]["mode"] = "joint"
    validate_config(copy.deepcopy(config), schema, ["config/my.yaml"])
    config["estimate_pose"]["mode"] = "jiont"
    with pytest.raises(ConfigError, match=r"key 'estimate_pose.mode': 'jiont' is not one of \['register', 'joint'\]"):
        validate_config(config, schema, ["config/my.yaml"])
    with pytest.raises(ValueError, match=r"estimate_pose.mode must be register or joint, not 'jiont'"):
        estimate_scene_poses("demo", pd.DataFrame(), ".", "p.parquet", "u", RegisterSettings(mode="jiont"))


def test_joint_mode_with_frame_shards_is_refused_at_start_up(tmp_path):
    """One joint model per scene: shards would each build their own, so the combination never starts."""
    from conftest import make_workdir, run_snakemake

    from gsrealblur.config import cross_checks

    config = copy.deepcopy(yaml.safe_load((ROOT / "config" / "config.yaml").read_text()))
    config["estimate_pose"]["mode"] = "joint"
    assert cross_checks(config) == []
    config["sharding"]["frame_shards"] = 3
    assert any("key 'estimate_pose.mode' is joint but 'sharding.frame_shards' is 3" in p for p in cross_checks(config))
    # per scene: the sheet's frame_shards column
    work = make_workdir(tmp_path, {"estimate_pose.mode": "joint"})
    sheet = work / "config" / "scenes.tsv"
    lines = sheet.read_text().splitlines()
    sheet.write_text("\n".join([lines[0] + "\tframe_shards", *(line + "\t2" for line in lines[1:])]) + "\n")
    proc = run_snakemake(work, "-n", check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0 and "key 'estimate_pose.mode' is joint but these scenes have frame shards: demo (2)" in out, out[-2000:]
