"""The exposure-trajectory model (refine_bpr.model: trajectory) on a textured plane of Gaussians."""

import numpy as np
import pandas as pd
import pytest
import torch

from gsrealblur.bpr.objective import FrameObjective
from gsrealblur.bpr.optimise import refine_frame
from gsrealblur.bpr.refine import refine_scene
from gsrealblur.bpr.scene import FrozenScene
from gsrealblur.bpr.trajectory import TrajectoryObjective, refine_path, straight_path
from gsrealblur.geometry import quat_to_rotmat, so3_exp
from gsrealblur.photometric import linear_to_srgb_torch, srgb_to_linear_torch
from gsrealblur.io import linear_to_srgb, srgb_to_linear
from test_bpr_refine import F_PX, H, W, blurry_frame, misalignment_px, registered_frames, settings


def traj_settings(**kw):
    return settings(**{"model": "trajectory", "trajectory_samples": 6, "trajectory_iterations": 80, "trajectory_downsample": 1, "trajectory_lr_factor": 2.0, **kw})


def test_torch_srgb_conversions_match_the_array_ones_and_have_finite_gradients():
    x = torch.linspace(0, 1, 1001, dtype=torch.float64, requires_grad=True)
    assert torch.allclose(srgb_to_linear_torch(x), torch.from_numpy(srgb_to_linear(x.detach().numpy())), atol=1e-12)
    assert torch.allclose(linear_to_srgb_torch(x), torch.from_numpy(linear_to_srgb(x.detach().numpy())), atol=1e-12)
    linear_to_srgb_torch(x).sum().backward()
    assert torch.isfinite(x.grad).all()


def test_a_rotation_about_y_moves_the_image_along_x_as_the_straight_path_says():
    """straight_path's convention: image motion (du, dv) of length L along orientation theta."""
    ctrl = straight_path(10.0, 30.0, F_PX, F_PX, order=1)
    point = np.array([0.0, 0.0, 3.0])
    uv = [F_PX * (so3_exp(c[:3].double().numpy()) @ point)[:2] / (so3_exp(c[:3].double().numpy()) @ point)[2] for c in ctrl]
    d = uv[1] - uv[0]
    assert np.linalg.norm(d) == pytest.approx(10.0, rel=5e-3)  # tan(angle) ~ angle at 7 degrees
    assert np.degrees(np.arctan2(d[1], d[0])) == pytest.approx(30.0, abs=0.1)


def test_the_straight_path_turns_the_camera_about_its_own_centre():
    """In BPR's update a rotation alone turns the camera about the world origin; the start path's dT cancels
    that, so a camera 2 units from the origin keeps its centre along the path (to second order)."""
    t0 = torch.tensor([0.0, 0.0, 2.0])  # camera centre (0, 0, -2)
    for ctrl in (straight_path(12.0, 60.0, F_PX, F_PX, order=1, t0=t0), straight_path(12.0, 60.0, F_PX, F_PX, order=2, t0=t0)):
        for c in ctrl:
            rot = so3_exp(c[:3].double().numpy())
            centre = -rot.T @ (t0.double().numpy() + c[3:].double().numpy())
            # |omega| = 0.075 rad at the ends: the centre stays to second order (|T0| omega^2 / 2 = 6e-3); without dT it
            # would swing by |T0| omega = 0.15
            assert np.linalg.norm(centre - np.array([0.0, 0.0, -2.0])) < 0.01
            swing = -rot.T @ t0.double().numpy()
            if np.linalg.norm(c[:3].double().numpy()) > 0.07:
                assert np.linalg.norm(swing - np.array([0.0, 0.0, -2.0])) > 0.1
    assert float(straight_path(12.0, 60.0, F_PX, F_PX, order=1)[:, 3:].abs().max()) == 0.0  # no pose given: a rotation only


def test_pixel_steps_are_the_parameter_changes_that_move_the_image_one_pixel(plane_scene):
    """At the identity pose in front of the plane (depth ~3, f = 80): about 1/f rad of rotation about x or y and
    about depth/f of sideways translation move the scene by 1 px; a roll moves it by its radius."""
    from gsrealblur.bpr.objective import pixel_steps

    ply, cam = plane_scene
    steps = pixel_steps(FrozenScene(ply, cam, "torch"), torch.eye(3), torch.zeros(3)).double().numpy()
    assert steps[:2] == pytest.approx([1 / F_PX] * 2, rel=0.15)
    assert steps[3:5] == pytest.approx([3.0 / F_PX] * 2, rel=0.15)
    assert steps[2] > 1.5 / F_PX and steps[5] > 2 * steps[3]  # roll and forward motion move the image least


def test_the_path_loss_gradient_matches_finite_differences(plane_scene):
    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    blurry = blurry_frame(scene, np.eye(3), np.zeros(3), extent=np.radians(3.0), samples=8)
    s = traj_settings(colour_model="none", trajectory_samples=4)
    obj = TrajectoryObjective(scene, blurry, torch.from_numpy(so3_exp(np.radians([0.2, -0.3, 0.0]))).float(), torch.zeros(3), s)
    ctrl = obj.start()[0].clone().requires_grad_()
    obj(ctrl)["loss"].backward()
    eps = 2e-4
    for k, j in ((0, 1), (1, 0), (1, 3)):
        e = torch.zeros_like(ctrl)
        e[k, j] = eps
        with torch.no_grad():
            fd = (float(obj(ctrl + e)["loss"]) - float(obj(ctrl - e)["loss"])) / (2 * eps)
        assert float(ctrl.grad[k, j]) == pytest.approx(fd, rel=0.1, abs=0.05 * float(ctrl.grad.abs().max()))


def test_the_start_path_follows_the_blur_kernel(plane_scene):
    """A horizontal blur of 4 degrees (about 5.6 px): the start is a horizontal path of about that length."""
    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    blurry = blurry_frame(scene, np.eye(3), np.zeros(3), extent=np.radians(4.0))
    obj = TrajectoryObjective(scene, blurry, torch.eye(3), torch.zeros(3), traj_settings(kernel_size=21))
    start, kernel = obj.start()
    true_px = obj.length_px(straight_path(F_PX * np.radians(4.0), 0.0, F_PX, F_PX, order=1))  # the exposure's path, measured alike
    assert obj.length_px(start) == pytest.approx(true_px, rel=0.35)
    assert abs(float(start[0, 0])) < 0.2 * abs(float(start[0, 1]))  # rotation about y: horizontal motion
    assert np.isfinite(kernel["centroid"]) and kernel["kernel"].shape[0] % 2 == 1  # the kernel it was read from, recorded as the initial centroid


def test_the_trajectory_model_finds_the_mean_pose_of_a_straight_exposure(plane_scene):
    """A 6 degree horizontal exposure about the identity pose, refined from a pose off by ~1.5 px: the fitted
    path's mean pose lands within a quarter of a pixel of the exposure's mean, closer than BPR's, and its length
    is the exposure's."""
    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    extent = np.radians(6.0)
    blurry = blurry_frame(scene, np.eye(3), np.zeros(3), extent=extent, samples=24)
    rot0, t0 = so3_exp(np.radians([0.6, -0.8, 0.1])), np.array([0.01, -0.01, 0.0])
    means = scene.params["means"].double().numpy()
    err0 = misalignment_px(means, rot0, t0, np.eye(3), np.zeros(3))
    s = traj_settings()
    obj = TrajectoryObjective(scene, blurry, torch.from_numpy(rot0).float(), torch.from_numpy(t0).float(), s)
    out = refine_path(obj, s, scene_scale=1.0)
    err = misalignment_px(means, *out["mean_pose"], np.eye(3), np.zeros(3))
    assert out["loss_final"] < out["loss_initial"] and not out["flags"]
    assert err < 0.25 and err < 0.2 * err0, (err0, err)
    assert out["length_px"] == pytest.approx(F_PX * extent, rel=0.2)
    b = settings()
    bpr = FrameObjective(scene, blurry, torch.from_numpy(rot0).float(), torch.from_numpy(t0).float(), b)
    res = refine_frame(bpr, b, scene_scale=1.0)
    rot, t = bpr.pose(res["omega"], res["dt"])
    err_bpr = misalignment_px(means, rot.detach().double().numpy(), t.detach().double().numpy(), np.eye(3), np.zeros(3))
    assert err < err_bpr, (err, err_bpr)


def test_refine_scene_with_the_trajectory_model_renders_targets_at_the_path_mean(plane_scene, tmp_path):
    ply, cam = plane_scene
    rows = registered_frames(FrozenScene(ply, cam, "torch"), tmp_path, [(4.0, [0.3, -0.5, 0.0]), (2.0, [-0.4, 0.2, 0.1])], samples=12)
    cams = pd.DataFrame([{"width": W, "height": H, "fx": F_PX, "fy": F_PX, "cx": W / 2, "cy": H / 2}])
    table = refine_scene("plane", pd.DataFrame(rows), cams, ply, {"passed": True}, 1.0, traj_settings(trajectory_iterations=30), tmp_path / "refined.parquet")
    assert (table.status == "refined").all() and (table.loss_final < table.loss_initial).all()
    means = FrozenScene(ply, cam, "torch").params["means"].double().numpy()
    for _, r in table.iterrows():  # the frames were blurred about the identity pose and registered off it (tx = 0.01)
        before = misalignment_px(means, quat_to_rotmat([r.qw_init, r.qx_init, r.qy_init, r.qz_init]), np.array([r.tx_init, r.ty_init, r.tz_init]), np.eye(3), np.zeros(3))
        after = misalignment_px(means, quat_to_rotmat([r.qw, r.qx, r.qy, r.qz]), np.array([r.tx, r.ty, r.tz]), np.eye(3), np.zeros(3))
        assert after < 0.5 * before, (before, after)
    # the kernel is measured at both poses, as with BPR (score's centroid offset and filter's kernel gate read it)
    assert np.isfinite(table[["centroid_offset_initial_px", "centroid_offset_final_px", "kernel_magnitude_px"]].to_numpy()).all()
    with pytest.raises(ValueError, match="refine_bpr.model is 'path'"):
        settings(model="path")


class PoisonedPath:
    """A trajectory objective whose renders turn to NaN after a few calls (the test hook's wrapper)."""

    def __init__(self, objective, after: int = 3):
        self.objective, self.after, self.calls = objective, after, 0

    def __getattr__(self, name):
        return getattr(self.objective, name)

    def __call__(self, ctrl):
        out = self.objective(ctrl)
        self.calls += 1
        if self.calls > self.after:
            out["loss"] = out["loss"] * float("nan")
        return out


def test_a_poisoned_path_is_flagged_keeps_its_best_pose_and_the_next_frame_refines(plane_scene, tmp_path):
    ply, cam = plane_scene
    rows = registered_frames(FrozenScene(ply, cam, "torch"), tmp_path, [(3.0, [0.3, -0.4, 0.0])] * 2, samples=8)
    cams = pd.DataFrame([{"width": W, "height": H, "fx": F_PX, "fy": F_PX, "cx": W / 2, "cy": H / 2}])
    hook = lambda index, objective: PoisonedPath(objective) if index == 0 else objective  # noqa: E731
    table = refine_scene("plane", pd.DataFrame(rows), cams, ply, {"passed": True}, 1.0, traj_settings(trajectory_iterations=10), tmp_path / "r.parquet", render_hook=hook)
    by = table.set_index("index")
    assert by.loc[0, "status"] == "flagged" and "nan" in by.loc[0, "flags"] and np.isfinite(by.loc[0, ["qw", "tx"]].astype(float)).all()
    assert by.loc[1, "status"] == "refined" and by.loc[1, "loss_final"] < by.loc[1, "loss_initial"]
