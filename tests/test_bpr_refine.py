"""BPR on a synthetic Gaussian scene with known poses: it reduces the pose error, guards against NaNs."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from conftest import PLANE_F, PLANE_H, PLANE_W
from gsrealblur.bpr.objective import FrameObjective
from gsrealblur.bpr.optimise import refine_frame
from gsrealblur.bpr.refine import refine_scene
from gsrealblur.bpr.scene import FrozenScene
from gsrealblur.bpr.settings import BPRSettings
from gsrealblur.geometry.lie import viewmat
from gsrealblur.geometry import rotmat_to_quat, so3_exp
from gsrealblur.io import linear_to_srgb, read_image, srgb_to_linear, write_image

W, H, F_PX = PLANE_W, PLANE_H, PLANE_F  # the plane_scene fixture (conftest)


def blurry_frame(scene, rot_mid, t_mid, extent, samples=16):
    acc = torch.zeros(H, W, 3)
    for s in np.linspace(-0.5, 0.5, samples):
        r = so3_exp(np.array([0.0, s * extent, 0.0])) @ rot_mid
        img, _ = scene.render(viewmat(torch.tensor(r, dtype=torch.float32), torch.tensor(t_mid, dtype=torch.float32)))
        acc += torch.from_numpy(srgb_to_linear(img.numpy()).astype(np.float32))
    return torch.from_numpy(linear_to_srgb((acc / samples).numpy()).astype(np.float32))


def misalignment_px(ply_means, rot, t, rot_gt, t_gt):
    """Mean image displacement (px) of the scene's Gaussians between a pose and the true pose."""
    def proj(r, tt):
        c = ply_means @ r.T + tt
        return F_PX * c[:, :2] / c[:, 2:3]
    return float(np.linalg.norm(proj(rot, t) - proj(rot_gt, t_gt), axis=1).mean())


def settings(**kw):
    base = dict(model="bpr", iterations=40, lr_rotation=1e-3, lr_translation=1e-3, kernel_size=21, kernel_render_scale=1.0, min_coverage=0.5)
    return BPRSettings(**{**base, **kw})


@pytest.mark.parametrize("variant", [{}, {"centroid": False}, {"appearance": False}, {"step_px": 0.5}])
def test_refinement_lowers_its_loss_and_both_terms_fix_the_pose(plane_scene, variant):
    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    rot_gt, t_gt = np.eye(3), np.zeros(3)
    blurry = blurry_frame(scene, rot_gt, t_gt, extent=np.radians(4.0))  # ~5.6 px of horizontal blur
    rot0 = so3_exp(np.radians([0.4, -0.6, 0.1]))
    t0 = np.array([0.015, -0.01, 0.0])
    s = settings(**variant)
    obj = FrameObjective(scene, blurry, torch.tensor(rot0, dtype=torch.float32), torch.tensor(t0, dtype=torch.float32), s)
    out = refine_frame(obj, s, scene_scale=1.0)
    rot, t = obj.pose(out["omega"], out["dt"])
    means = scene.params["means"].double().numpy()
    err0 = misalignment_px(means, rot0, t0, rot_gt, t_gt)
    err1 = misalignment_px(means, rot.detach().double().numpy(), t.detach().double().numpy(), rot_gt, t_gt)
    assert out["loss_final"] < out["loss_initial"]
    assert not out["flags"]
    assert err1 < 0.5 * err0, (err0, err1)  # each term alone and both together at least halve the misalignment


def test_direct_low_resolution_splatting_is_biased(plane_scene):
    """Why the appearance term renders at full resolution and downsamples: splatting at 1/4 directly does
    not reproduce the area-downsampled image even at the true pose, and its optimum moves away."""
    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    sharp = blurry_frame(scene, np.eye(3), np.zeros(3), extent=0.0, samples=1)
    losses = {}
    for scale in (1.0, 0.25):
        s = settings(centroid=False, appearance_render_scale=scale)
        with torch.no_grad():
            losses[scale] = float(FrameObjective(scene, sharp, torch.eye(3), torch.zeros(3), s)(torch.zeros(3), torch.zeros(3))["loss"])
    assert losses[1.0] < 1e-3 < losses[0.25]


def registered_frames(scene, folder, frames, samples):
    """Blurry frames of the plane scene as poses_initial rows: one (blur degrees, pose offset degrees) per
    frame, each blurred about the true pose and registered at that offset (tx = 0.01)."""
    rows = []
    for i, (blur_deg, offset_deg) in enumerate(frames):
        path = folder / f"{i:06d}.png"
        write_image(path, blurry_frame(scene, np.eye(3), np.zeros(3), np.radians(blur_deg), samples=samples).numpy())
        q = rotmat_to_quat(so3_exp(np.radians(offset_deg)))
        rows.append({"index": i, "name": path.name, "status": "registered", "qw": q[0], "qx": q[1], "qy": q[2], "qz": q[3], "tx": 0.01, "ty": 0.0, "tz": 0.0, "undistorted_path": str(path)})
    return rows


def test_poisoned_render_is_flagged_and_the_rest_refined(plane_scene, tmp_path):
    """A NaN render (test hook) in one frame: that frame keeps its best pose and is flagged; the others refine."""
    ply, cam = plane_scene
    rows = registered_frames(FrozenScene(ply, cam, "torch"), tmp_path, [(3.0, [0.3, -0.4, 0.0])] * 2, samples=8)
    rows.append({"index": 2, "name": "000002.png", "status": "failed", **{k: np.nan for k in ("qw", "qx", "qy", "qz", "tx", "ty", "tz")}, "undistorted_path": ""})
    cams = pd.DataFrame([{"width": W, "height": H, "fx": F_PX, "fy": F_PX, "cx": W / 2, "cy": H / 2}])

    def poison(index, objective):
        if index != 1:
            return objective
        calls = {"n": 0}

        def poisoned(omega, dt):
            out = objective(omega, dt)
            calls["n"] += 1
            if calls["n"] > 3:
                out["loss"] = out["loss"] * float("nan")
            return out

        poisoned.pose = objective.pose
        return poisoned

    table = refine_scene("plane", pd.DataFrame(rows), cams, ply, {"passed": True}, 1.0, settings(iterations=20), tmp_path / "refined.parquet", render_hook=poison)
    by = table.set_index("index")
    assert by.loc[0, "status"] == "refined" and by.loc[0, "loss_final"] < by.loc[0, "loss_initial"]
    assert by.loc[1, "status"] == "flagged" and "nan" in by.loc[1, "flags"] and np.isfinite(by.loc[1, ["qw", "tx"]].astype(float)).all()
    assert by.loc[2, "status"] == "skipped" and by.loc[2, "flags"] == "not_registered"
    gated = refine_scene("plane", pd.DataFrame(rows), cams, ply, {"passed": False}, 1.0, settings(iterations=5), tmp_path / "gated.parquet")
    assert (gated.status == "skipped").all() and set(gated["flags"]) == {"scene_gate_failed", "not_registered"}


def test_a_killed_refinement_resumes_and_gives_the_uninterrupted_table(plane_scene, tmp_path):
    ply, cam = plane_scene
    rows = registered_frames(FrozenScene(ply, cam, "torch"), tmp_path, [(2.0 + i, [0.2, -0.3, 0.1 * i]) for i in range(3)], samples=6)
    poses = pd.DataFrame(rows)
    cams = pd.DataFrame([{"width": W, "height": H, "fx": F_PX, "fy": F_PX, "cx": W / 2, "cy": H / 2}])
    s = settings(iterations=6)
    full = refine_scene("plane", poses, cams, ply, {"passed": True}, 1.0, s, tmp_path / "full.parquet")

    class Killed(Exception):
        pass

    def kill_at_frame_2(index, objective):
        if index == 2:
            raise Killed
        return objective

    progress = tmp_path / "progress.parquet"
    with pytest.raises(Killed):
        refine_scene("plane", poses, cams, ply, {"passed": True}, 1.0, s, tmp_path / "out.parquet", render_hook=kill_at_frame_2, progress_path=progress)
    assert progress.exists() and not (tmp_path / "out.parquet").exists()

    refined_again = []

    def count(index, objective):
        refined_again.append(index)
        return objective

    resumed = refine_scene("plane", poses, cams, ply, {"passed": True}, 1.0, s, tmp_path / "out.parquet", render_hook=count, progress_path=progress)
    assert refined_again == [2] and not progress.exists()  # frames 0 and 1 came from the progress file
    cols = ["qw", "qx", "qy", "qz", "tx", "ty", "tz", "loss_final"]
    np.testing.assert_allclose(resumed[cols].to_numpy(float), full[cols].to_numpy(float), rtol=1e-5, atol=1e-7)
    # other settings: the progress file is not reused
    with pytest.raises(Killed):
        refine_scene("plane", poses, cams, ply, {"passed": True}, 1.0, s, tmp_path / "o2.parquet", render_hook=kill_at_frame_2, progress_path=progress)
    again = []
    refine_scene("plane", poses, cams, ply, {"passed": True}, 1.0, settings(iterations=7), tmp_path / "o2.parquet",
                 render_hook=lambda i, o: (again.append(i), o)[1], progress_path=progress)
    assert again == [0, 1, 2]

    def killed_then_rerun(cameras, name):
        """Kill at frame 2, rerun with ``cameras``: the frames refined on the rerun."""
        with pytest.raises(Killed):
            refine_scene("plane", poses, cams, ply, {"passed": True}, 1.0, s, tmp_path / f"{name}.parquet", render_hook=kill_at_frame_2, progress_path=progress)
        refined = []
        refine_scene("plane", poses, cameras, ply, {"passed": True}, 1.0, s, tmp_path / f"{name}.parquet",
                     render_hook=lambda i, o: (refined.append(i), o)[1], progress_path=progress)
        return refined

    assert killed_then_rerun(cams, "same") == [2]  # nothing changed: resumed
    assert killed_then_rerun(cams.assign(fx=F_PX + 1.0), "camera") == [0, 1, 2]  # the cameras table changed between the kill and the rerun
    frame = Path(poses.undistorted_path.iloc[0])
    original = frame.read_bytes()
    with pytest.raises(Killed):
        refine_scene("plane", poses, cams, ply, {"passed": True}, 1.0, s, tmp_path / "pixels.parquet", render_hook=kill_at_frame_2, progress_path=progress)
    image = read_image(frame)
    write_image(frame, np.clip(image + 1 / 255, 0, 1))  # a blurry frame re-extracted: one level brighter
    refined = []
    refine_scene("plane", poses, cams, ply, {"passed": True}, 1.0, s, tmp_path / "pixels.parquet",
                 render_hook=lambda i, o: (refined.append(i), o)[1], progress_path=progress)
    assert refined == [0, 1, 2]
    frame.write_bytes(original)


def _refined_pose(scene, blurry, rot0, t0, s):
    obj = FrameObjective(scene, blurry, torch.tensor(rot0, dtype=torch.float32), torch.tensor(t0, dtype=torch.float32), s)
    out = refine_frame(obj, s, scene_scale=1.0)
    assert not out["flags"]
    rot, t = obj.pose(out["omega"], out["dt"])
    return rot.detach().double().numpy(), t.detach().double().numpy(), out


def test_an_exposure_and_white_balance_shift_barely_moves_the_refined_pose_with_the_colour_model(plane_scene):
    """The handheld pass 1.3x brighter (linear light) with a white-balance change: with the colour model the
    refined pose stays within 10% of BPR's own correction of the unshifted frame; without it, it moves more."""
    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    blurry = blurry_frame(scene, np.eye(3), np.zeros(3), extent=np.radians(4.0))
    gain = torch.tensor([1.3 * 1.1, 1.3, 1.3 * 0.88])
    shifted = torch.from_numpy(linear_to_srgb(np.clip(srgb_to_linear(blurry.numpy()) * gain.numpy(), 0, 1)).astype(np.float32))
    rot0, t0 = so3_exp(np.radians([0.4, -0.6, 0.1])), np.array([0.015, -0.01, 0.0])
    means = scene.params["means"].double().numpy()
    effect, correction, colour = {}, {}, {}
    for model in ("gain_offset", "none"):
        s = settings(colour_model=model)
        rot_a, t_a, out_a = _refined_pose(scene, blurry, rot0, t0, s)
        rot_b, t_b, out_b = _refined_pose(scene, shifted, rot0, t0, s)
        correction[model] = misalignment_px(means, rot0, t0, rot_a, t_a)
        effect[model] = misalignment_px(means, rot_b, t_b, rot_a, t_a)
        colour[model] = out_b["colour"].numpy()
    # measured: 0.003 px against a 0.87 px correction with the model (0.4%), 0.31 px without (36%)
    grey = colour["gain_offset"][:, :3] @ np.full(3, 0.5) + colour["gain_offset"][:, 3]  # where the fit sends sRGB mid-grey
    assert grey[0] > grey[1] > grey[2] > 0.505, grey  # the shift: sRGB(0.214 x 1.43, x 1.3, x 1.14) = 0.59, 0.57, 0.54 (fitted: 0.60, 0.56, 0.52)
    np.testing.assert_array_equal(colour["none"], np.eye(3, 4))
    assert effect["gain_offset"] < 0.1 * correction["gain_offset"], (effect, correction)
    assert effect["none"] > 0.1 * correction["none"] and effect["none"] > 10 * effect["gain_offset"], (effect, correction)


def test_a_bpr_iteration_makes_the_host_wait_for_nothing(plane_scene, monkeypatch):
    """BPR's objective and loop with the colour fit a GPU runs (pixels weighted, not selected): iterations
    beyond the first window add one read per STOP_CHECK_EVERY (the stop flag) and nothing else; counted on
    the CPU with the rasterizer left out (on a GPU it is gsplat)."""
    from gsrealblur import photometric
    from gsrealblur.bpr.optimise import STOP_CHECK_EVERY
    from gsrealblur.tensors import HostSyncCounter

    real_fit = photometric.fit_colour
    monkeypatch.setattr(photometric, "fit_colour", lambda *a, **k: real_fit(*a, **{**k, "select_pixels": False}))
    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    blurry = blurry_frame(scene, np.eye(3), np.zeros(3), extent=np.radians(4.0))
    rot0, t0 = torch.tensor(so3_exp(np.radians([0.4, -0.6, 0.1])), dtype=torch.float32), torch.tensor([0.015, -0.01, 0.0])
    syncs = {}
    for iterations in (STOP_CHECK_EVERY, 3 * STOP_CHECK_EVERY):
        s = settings(iterations=iterations)
        obj = FrameObjective(scene, blurry, rot0, t0, s)
        counter, real_render = HostSyncCounter(), obj.scene.render

        def render(*args, **kwargs):
            with counter.paused():
                return real_render(*args, **kwargs)

        obj.scene.render = render
        with counter:
            out = refine_frame(obj, s, scene_scale=1.0)
        assert out["iterations"] == iterations and not out["flags"]
        syncs[iterations] = counter.total
    assert syncs[3 * STOP_CHECK_EVERY] - syncs[STOP_CHECK_EVERY] == 2, syncs
