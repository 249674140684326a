"""The exposure-trajectory model (refine_bpr.model: trajectory) on a textured plane of Gaussians."""

import numpy as np
import pandas as pd
import pytest
import torch

from gsrealblur.bpr.levenberg import levenberg_marquardt
from gsrealblur.bpr.objective import FrameObjective
from gsrealblur.bpr.optimise import refine_frame
from gsrealblur.bpr.refine import refine_scene
from gsrealblur.bpr.scene import FrozenScene
from gsrealblur.bpr.settings import BPRSettings
from gsrealblur.bpr.trajectory import TrajectoryObjective, refine_path, straight_path
from gsrealblur.geometry import quat_to_rotmat, so3_exp
from gsrealblur.geometry.lie import viewmat
from gsrealblur.photometric import linear_to_srgb_torch, srgb_to_linear_torch
from gsrealblur.io import linear_to_srgb, srgb_to_linear
from test_bpr_refine import F_PX, H, W, blurry_frame, misalignment_px, registered_frames, settings


def traj_settings(**kw):
    """The trajectory model fitted by Adam (``trajectory_solver: adam``), on a straight path with a global shutter,
    unless ``kw`` says otherwise (the default path is quadratic and its read-out estimated: the tests of those say so)."""
    return settings(**{"model": "trajectory", "trajectory_samples": 6, "trajectory_iterations": 80, "trajectory_downsample": 1, "trajectory_lr_factor": 2.0,
                       "trajectory_solver": "adam", "trajectory_order": 1, "rolling_shutter_range_ms": None, **kw})


def lm_settings(**kw):
    """The trajectory model fitted by Levenberg-Marquardt (the config's default), on the demo's grid (4 samples, x4);
    a straight path and a global shutter, as :func:`traj_settings`."""
    return traj_settings(**{"trajectory_solver": "lm", "trajectory_samples": 4, "trajectory_downsample": 4, **kw})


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

    def poisoned(self, out):
        self.calls += 1
        if self.calls > self.after:
            out["loss"] = out["loss"] * float("nan")
        return out

    def __call__(self, ctrl):
        return self.poisoned(self.objective(ctrl))

    def evaluate(self, ctrl):  # the Levenberg-Marquardt solver's entry
        return self.poisoned(self.objective.evaluate(ctrl))


@pytest.mark.parametrize("solver", ["adam", "lm"])
def test_a_poisoned_path_is_flagged_keeps_its_best_pose_and_the_next_frame_refines(plane_scene, tmp_path, solver):
    ply, cam = plane_scene
    rows = registered_frames(FrozenScene(ply, cam, "torch"), tmp_path, [(3.0, [0.3, -0.4, 0.0])] * 2, samples=8)
    cams = pd.DataFrame([{"width": W, "height": H, "fx": F_PX, "fy": F_PX, "cx": W / 2, "cy": H / 2}])
    hook = lambda index, objective: PoisonedPath(objective, after=3 if solver == "adam" else 1) if index == 0 else objective  # noqa: E731
    s = traj_settings(trajectory_iterations=10) if solver == "adam" else lm_settings()
    table = refine_scene("plane", pd.DataFrame(rows), cams, ply, {"passed": True}, 1.0, s, tmp_path / "r.parquet", render_hook=hook)
    by = table.set_index("index")
    assert by.loc[0, "status"] == "flagged" and "nan" in by.loc[0, "flags"] and np.isfinite(by.loc[0, ["qw", "tx"]].astype(float)).all()
    assert by.loc[1, "status"] == "refined" and by.loc[1, "loss_final"] < by.loc[1, "loss_initial"]


def test_the_levenberg_marquardt_jacobian_matches_finite_differences_of_the_residual(plane_scene):
    """``TrajectoryObjective.jacobian`` (image-space linearisation of each sample render through its depth, no
    backward pass) against central differences of ``evaluate``'s residual image, per control-point parameter: the
    same direction (cosine > 0.9) and about the same size (the 2-px central differences of a sharp render
    flatten its steepest edges, so the analytic column is up to ~25% shorter)."""
    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    blurry = blurry_frame(scene, np.eye(3), np.zeros(3), extent=np.radians(6.0), samples=24)
    s = lm_settings(colour_model="none")
    obj = TrajectoryObjective(scene, blurry, torch.from_numpy(so3_exp(np.radians([0.6, -0.8, 0.1]))).float(), torch.tensor([0.01, -0.01, 0.0]), s)
    ctrl = obj.start()[0]
    jac, motions = obj.jacobian(obj.evaluate(ctrl))
    assert jac.shape == (*obj.blurry_low.shape, 12) and motions.shape[0] == 4 and motions.shape[-2:] == (2, 12)
    for p in range(12):
        e = torch.zeros(12)
        e[p] = 1e-3 if p % 6 < 3 else 3e-3
        step = e.reshape(ctrl.shape)
        fd = (obj.evaluate(ctrl + step)["residual"] - obj.evaluate(ctrl - step)["residual"]) / (2 * e[p])
        col = jac[..., p]
        cosine = float((fd * col).sum() / (fd.norm() * col.norm()))
        assert cosine > 0.9 and 0.7 < float(col.norm() / fd.norm()) < 1.1, (p, cosine, float(col.norm() / fd.norm()))
    # the pixel motion of a rotation about y by 1e-3 rad at the image centre: fx x 1e-3 px along x, for the start sample's column
    centre = motions[0, motions.shape[1] // 2, motions.shape[2] // 2]
    assert float(centre[0, 1]) == pytest.approx(F_PX * float(obj.basis[0, 0]), rel=0.05) and abs(float(centre[1, 1])) < 0.05 * F_PX


def test_levenberg_marquardt_fits_the_exposure_in_a_few_evaluations_and_beats_adam(plane_scene):
    """The straight 6 degree exposure from a pose ~1.5 px off: LM's path mean lands within 0.1 px of the
    exposure's mean within 10 evaluations (4 forward renders each), closer than Adam's 30 iterations (4 renders
    forward and backward each); its kept steps only lower the loss."""
    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    blurry = blurry_frame(scene, np.eye(3), np.zeros(3), extent=np.radians(6.0), samples=24)
    rot0, t0 = torch.from_numpy(so3_exp(np.radians([0.6, -0.8, 0.1]))).float(), torch.tensor([0.01, -0.01, 0.0])
    means = scene.params["means"].double().numpy()
    errors = {}
    for name, s in {"lm": lm_settings(), "adam": lm_settings(trajectory_solver="adam", trajectory_iterations=30)}.items():
        out = refine_path(TrajectoryObjective(scene, blurry, rot0, t0, s), s, scene_scale=1.0)
        errors[name] = misalignment_px(means, *out["mean_pose"], np.eye(3), np.zeros(3))
        assert out["loss_final"] < 0.5 * out["loss_initial"] and not out["flags"], (name, out["loss_initial"], out["loss_final"])
        if name == "lm":
            assert out["loss_final"] < 0.1 * out["loss_initial"]
            assert out["iterations"] <= 10 and out["loss_final"] == pytest.approx(min(out["trace"]))
            assert out["length_px"] == pytest.approx(F_PX * np.radians(6.0), rel=0.2)  # as the Adam fit's test
    assert errors["lm"] < 0.1 and errors["lm"] < 0.5 * errors["adam"], errors


def test_levenberg_marquardt_never_leaves_a_path_that_is_already_the_best(plane_scene):
    """Started on the exposure itself (a blurry frame rendered from the model's own 4-sample path), every step
    is either rejected or lowers the loss: the fitted path stays within 0.05 px of the start."""
    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    s = lm_settings(colour_model="none")
    probe = TrajectoryObjective(scene, torch.zeros(H, W, 3), torch.eye(3), torch.zeros(3), s)
    ctrl = straight_path(F_PX * np.radians(5.0), 20.0, F_PX, F_PX, order=1)
    renders = probe.scene.render_many(torch.stack([viewmat(r, t) for r, t in zip(*probe.poses(ctrl))]))[0]
    blurry = torch.from_numpy(linear_to_srgb(srgb_to_linear(renders.numpy()).mean(0)).astype(np.float32))
    obj = TrajectoryObjective(scene, blurry, torch.eye(3), torch.zeros(3), s)
    out = levenberg_marquardt(obj, ctrl, 6, s, 0.01)
    assert float(out["final"]["loss"]) <= float(out["first"]["loss"]) + 1e-6 and not out["flags"]
    means = scene.params["means"].double().numpy()
    moved = max(misalignment_px(means, *(x.double().numpy() for x in (r1, t1)), *(x.double().numpy() for x in (r0, t0)))
                for (r0, t0), (r1, t1) in zip(zip(*obj.poses(ctrl)), zip(*obj.poses(out["x"]))))
    assert moved < 0.05, moved


def rolling_shutter_blurry(scene, ctrl, s, samples=12, bands=24):
    """A blurry frame read out over ``s.rolling_shutter_ms`` by the trajectory model's own band renders, at a finer
    sampling (``samples`` along the path, ``bands`` row bands) than the fits below use."""
    from dataclasses import replace

    fine = replace(s, trajectory_samples=samples, rolling_shutter_bands=bands, rolling_shutter_model="bands")
    renders = TrajectoryObjective(scene, torch.zeros(H, W, 3), torch.eye(3), torch.zeros(3), fine).render_samples(ctrl)[0]
    return torch.from_numpy(linear_to_srgb(srgb_to_linear(renders.numpy()).mean(0)).astype(np.float32))


def test_band_renders_read_the_rows_out_along_the_path(plane_scene):
    """With a rolling shutter the top band is rendered at the path's earlier pose and the bottom band later: a pan
    along x (rotation about y) shears the image, each band shifted by fx x rate x its delay; at read-out 0 the
    bands are one render."""
    from dataclasses import replace

    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    ctrl = torch.zeros(2, 6)
    ctrl[:, 1] = torch.tensor([-0.05, 0.05])  # 0.1 rad of pan over the exposure: 8 px of motion
    s = lm_settings(rolling_shutter_ms=16.0, exposure_ms=16.0, rolling_shutter_bands=4, rolling_shutter_model="bands", trajectory_samples=1)
    obj = TrajectoryObjective(scene, torch.zeros(H, W, 3), torch.eye(3), torch.zeros(3), s)
    rows, _, depths, ts = obj.render_samples(ctrl, depth=True)
    assert rows.shape == (1, H, W, 3) and depths.shape == (1, H, W) and ts.shape == (1, H, 3)
    rots, _ = obj.band_poses(ctrl)
    angles = [float(torch.rad2deg(torch.atan2(r[0, 2], r[0, 0]))) for r in rots[0]]  # rotation about y of each band
    delays = [((r0 + min(r0 + obj.band_height, H)) / 2 / H - 0.5) for r0 in obj.band_starts]
    assert angles == pytest.approx([np.degrees(0.1 * d) for d in delays], abs=1e-3)  # centre sample tau 0.5 + delay, 0.1 rad per exposure
    glob = TrajectoryObjective(scene, torch.zeros(H, W, 3), torch.eye(3), torch.zeros(3), replace(s, rolling_shutter_ms=0.0))
    assert len(glob.band_starts) == 1
    centre = glob.render_samples(ctrl)[0][0]
    band = slice(obj.band_starts[1], obj.band_starts[2])  # the band just above the centre: its own pose's full render's rows
    r, t = rots[0, 1], obj.t0
    alone = scene.visible_from(viewmat(obj.rot0, obj.t0)).render(viewmat(r, t))[0]
    assert torch.allclose(rows[0, band], alone[band], atol=2e-3)
    assert not torch.allclose(rows[0, band], centre[band], atol=2e-2)


def test_warped_rows_match_rows_rendered_at_their_own_read_out_pose(plane_scene):
    """``rolling_shutter_model: warp`` renders each sample once and moves every row to its read-out pose through the
    render's depth. Against the exact read-out (each row rendered at its own pose: one band per row) of a diagonal
    4 degree exposure read out over 1.5 exposures (rows up to 4 px from their sample's render): within 0.01 of
    intensity on average where both cover, and over 5x closer than the rows left where the sample's render has
    them (the rest: the plane's overlapping Gaussians change their depth order between poses, which no warp
    reproduces); each row's translation is the exact one."""
    from dataclasses import replace

    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    ctrl = straight_path(F_PX * np.radians(4.0), 35.0, F_PX, F_PX, order=1, t0=torch.tensor([0.02, -0.01, 0.0]))
    s = lm_settings(rolling_shutter_ms=24.0, exposure_ms=16.0, trajectory_samples=2)
    warp = TrajectoryObjective(scene, torch.zeros(H, W, 3), torch.eye(3), torch.zeros(3), s)
    exact = TrajectoryObjective(scene, torch.zeros(H, W, 3), torch.eye(3), torch.zeros(3), replace(s, rolling_shutter_model="bands", rolling_shutter_bands=H))
    assert warp.warps and not exact.warps and exact.band_height == 1
    moved, alpha, _, rows_t = warp.render_samples(ctrl, depth=True)
    truth, truth_alpha, _, truth_t = exact.render_samples(ctrl, depth=True)
    unwarped = warp.scene.render_many(torch.stack([viewmat(r, t) for r, t in zip(*warp.poses(ctrl))]))[0]
    covered = ((alpha > 0.99) & (truth_alpha > 0.99))[..., None].expand_as(moved)
    error, before = float((moved - truth).abs()[covered].mean()), float((unwarped - truth).abs()[covered].mean())
    assert float(covered.float().mean()) > 0.6 and error < 0.01 and before > 5 * error, (error, before)
    assert torch.allclose(rows_t, truth_t, atol=1e-6)


def test_the_rolling_shutter_option_fits_a_rolled_out_exposure_better_than_a_global_shutter(plane_scene):
    """A diagonal 6 degree exposure read out over 24 ms (1.5 exposures): fitted with the read-out modelled (rows warped),
    the path's mean pose (the centre row's) is within 0.15 px of the truth and much closer than the fit that
    assumes a global shutter."""
    from dataclasses import replace

    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    truth = straight_path(F_PX * np.radians(6.0), 35.0, F_PX, F_PX, order=1)
    rs = lm_settings(rolling_shutter_ms=24.0, exposure_ms=16.0, trajectory_evaluations=12)
    blurry = rolling_shutter_blurry(scene, truth, rs)
    means = scene.params["means"].double().numpy()
    probe = TrajectoryObjective(scene, blurry, torch.eye(3), torch.zeros(3), rs)
    true_mean = probe.mean_pose(truth)
    rot0, t0 = torch.from_numpy(so3_exp(np.radians([0.5, -0.6, 0.1]))).float(), torch.tensor([0.01, -0.01, 0.0])
    errors = {}
    for name, s in {"rolling": rs, "global": replace(rs, rolling_shutter_ms=0.0)}.items():
        out = refine_path(TrajectoryObjective(scene, blurry, rot0, t0, s), s, scene_scale=1.0)
        errors[name] = misalignment_px(means, *out["mean_pose"], *true_mean)
    assert errors["rolling"] < 0.15 and errors["rolling"] < 0.5 * errors["global"], errors
    with pytest.raises(ValueError, match="rolling_shutter_ms is 24.0 but model is 'bpr'"):
        settings(rolling_shutter_ms=24.0)


def test_the_read_out_column_of_the_jacobian_matches_finite_differences(plane_scene):
    """With ``rolling_shutter_range_ms`` the parameters are the flattened controls and the read-out share; the
    analytic read-out column (every row moving along the path by its band's share) points as central
    differences of the residual in the read-out do (cosine > 0.9) and is about their size."""
    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    truth = straight_path(F_PX * np.radians(6.0), 35.0, F_PX, F_PX, order=1)
    s = lm_settings(rolling_shutter_ms=8.0, exposure_ms=16.0, rolling_shutter_range_ms=[0.0, 40.0], colour_model="none")
    obj = TrajectoryObjective(scene, rolling_shutter_blurry(scene, truth, s), torch.eye(3), torch.zeros(3), s)
    x = torch.cat([truth.reshape(-1) * 0.9, torch.tensor([0.5])])
    jac, motions = obj.jacobian(obj.evaluate(x))
    assert jac.shape[-1] == 13 and motions.shape[-1] == 13
    step = torch.zeros(13)
    step[-1] = 0.05
    fd = (obj.evaluate(x + step)["residual"] - obj.evaluate(x - step)["residual"]) / 0.1
    col = jac[..., -1]
    cosine = float((fd * col).sum() / (fd.norm() * col.norm()))
    assert cosine > 0.9 and 0.6 < float(col.norm() / fd.norm()) < 1.2, (cosine, float(col.norm() / fd.norm()))
    assert obj.project(torch.cat([truth.reshape(-1), torch.tensor([9.0])]))[-1] == pytest.approx(40.0 / 16.0)  # kept inside the range
    assert obj.project(torch.cat([truth.reshape(-1), torch.tensor([-9.0])]))[-1] == pytest.approx(-40.0 / 16.0)  # the reversed path: its sign kept


def test_an_estimated_read_out_finds_the_rolled_out_exposure_and_stays_near_zero_on_a_global_one(plane_scene):
    """The 24 ms read-out of the test above, now estimated as the default does (within [0, 40] ms from 0, a quadratic
    path, the rows warped): the fit recovers it (within 4 ms) and the centre row's mean pose within 0.15 px; on a
    global-shutter exposure the same settings leave the read-out near 0 and the pose within 0.05 px (measured 0.044,
    the global quadratic fit's 0.026)."""
    from dataclasses import replace

    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    truth = straight_path(F_PX * np.radians(6.0), 35.0, F_PX, F_PX, order=1)
    known = lm_settings(rolling_shutter_ms=24.0, exposure_ms=16.0, trajectory_evaluations=12)
    default = BPRSettings()  # the default estimates the read-out, on a quadratic path
    assert default.rolling_shutter_range_ms == (0.0, 40.0) and default.rolling_shutter_model == "warp" and default.trajectory_order == 2
    estimated = replace(known, rolling_shutter_ms=0.0, rolling_shutter_range_ms=default.rolling_shutter_range_ms, trajectory_order=default.trajectory_order)
    means = scene.params["means"].double().numpy()
    rot0, t0 = torch.from_numpy(so3_exp(np.radians([0.5, -0.6, 0.1]))).float(), torch.tensor([0.01, -0.01, 0.0])
    rolled = rolling_shutter_blurry(scene, truth, known)
    true_mean = TrajectoryObjective(scene, rolled, torch.eye(3), torch.zeros(3), known).mean_pose(truth)
    errors, readouts = {}, {}
    for name, s, blurry in (("known", known, rolled), ("estimated", estimated, rolled),
                            ("global", replace(known, rolling_shutter_ms=0.0, trajectory_order=default.trajectory_order),
                             blurry_frame(scene, np.eye(3), np.zeros(3), extent=np.radians(6.0), samples=24)),
                            ("global estimated", estimated, blurry_frame(scene, np.eye(3), np.zeros(3), extent=np.radians(6.0), samples=24))):
        out = refine_path(TrajectoryObjective(scene, blurry, rot0, t0, s), s, scene_scale=1.0)
        reference = true_mean if name in ("known", "estimated") else (np.eye(3), np.zeros(3))
        errors[name], readouts[name] = misalignment_px(means, *out["mean_pose"], *reference), out["readout_ms"]
        assert not out["flags"], (name, out["flags"])
    assert readouts["estimated"] == pytest.approx(24.0, abs=4.0) and readouts["global estimated"] < 3.0, readouts
    assert errors["estimated"] < 0.15 and errors["global estimated"] < max(0.05, 1.5 * errors["global"]), errors
    # Adam and the paper's model fit with the read-out fixed (at rolling_shutter_ms): the default range does not stop them
    adam = TrajectoryObjective(scene, rolled, rot0, t0, replace(estimated, trajectory_solver="adam"))
    assert not adam.estimates_readout and not adam.warps and replace(estimated, model="bpr").rolling_shutter_range_ms == (0.0, 40.0)
    with pytest.raises(ValueError, match=r"give \[min, max\] ms"):
        replace(estimated, rolling_shutter_range_ms=(30.0, 10.0))


def test_the_refined_table_records_each_frames_read_out(plane_scene, tmp_path):
    """poses_refined.readout_ms: the read-out the trajectory model fitted for each frame (the 24 ms rolled exposure
    found within 4 ms, a global-shutter frame under 3 ms, as the estimation test above), the read-out given when it is
    fixed, and NaN for the paper's model."""
    from dataclasses import replace

    from gsrealblur.geometry import rotmat_to_quat
    from gsrealblur.io import write_image

    ply, cam = plane_scene
    scene = FrozenScene(ply, cam, "torch")
    known = lm_settings(rolling_shutter_ms=24.0, exposure_ms=16.0, trajectory_evaluations=12)
    estimated = replace(known, rolling_shutter_ms=0.0, rolling_shutter_range_ms=(0.0, 40.0), trajectory_order=2)
    frames = {"rolled": rolling_shutter_blurry(scene, straight_path(F_PX * np.radians(6.0), 35.0, F_PX, F_PX, order=1), known),
              "global": blurry_frame(scene, np.eye(3), np.zeros(3), extent=np.radians(6.0), samples=24)}
    q0 = rotmat_to_quat(so3_exp(np.radians([0.5, -0.6, 0.1])))
    rows = []
    for i, (name, image) in enumerate(frames.items()):
        write_image(tmp_path / f"{name}.png", image.numpy())
        rows.append({"index": i, "name": f"{name}.png", "status": "registered", "qw": q0[0], "qx": q0[1], "qy": q0[2], "qz": q0[3],
                     "tx": 0.01, "ty": -0.01, "tz": 0.0, "undistorted_path": str(tmp_path / f"{name}.png")})
    cams = pd.DataFrame([{"width": W, "height": H, "fx": F_PX, "fy": F_PX, "cx": W / 2, "cy": H / 2}])
    refine = lambda s, out: refine_scene("plane", pd.DataFrame(rows), cams, ply, {"passed": True}, 1.0, s, tmp_path / out).set_index("name")  # noqa: E731
    fitted = refine(estimated, "estimated.parquet")
    assert (fitted.status == "refined").all() and fitted.loc["rolled.png", "readout_ms"] == pytest.approx(24.0, abs=4.0), fitted.readout_ms
    assert 0.0 <= fitted.loc["global.png", "readout_ms"] < 3.0, fitted.readout_ms
    assert (refine(replace(known, trajectory_evaluations=2), "given.parquet").readout_ms == 24.0).all()
    assert refine(settings(iterations=2), "bpr.parquet").readout_ms.isna().all()
