"""Stage functions checked against numbers known by construction: ``render_scene`` against a direct render,
``score_scene``'s indicators on a scene with a known hole and known camera distances, ``evaluate`` on a
known pair, and ``refinement_accuracy`` (BPR lowers the pose error of a small scene, mean over frames)."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pandas as pd
import pytest
import torch

from conftest import bundled_photo
from gsrealblur.analysis.pose_accuracy import refinement_accuracy
from gsrealblur.bpr.refine import refine_scene
from gsrealblur.bpr.scene import Camera, FrozenScene
from gsrealblur.bpr.settings import BPRSettings
from gsrealblur.bpr.render import render_scene
from gsrealblur.curate.score import ScoreSettings, score_scene
from gsrealblur.geometry import rotmat_to_quat, so3_exp
from gsrealblur.geometry.lie import viewmat
from gsrealblur.io import linear_to_srgb, read_image, srgb_to_linear, write_image
from gsrealblur.splat.ply import save_ply
from gsrealblur.splat.rasterize import rasterize
from gsrealblur.splat.sh import rgb_to_sh0

W, H, F_PX = 96, 72, 80.0
RELIEF = 0.8  # depth relief of the test scene (parallax: tells a turn from a sideways step)
CAMERAS = pd.DataFrame([{"width": W, "height": H, "fx": F_PX, "fy": F_PX, "cx": W / 2, "cy": H / 2}])


def plane_ply(path, x_max: float = 2.0):
    """A textured relief of Gaussians at z = 2.7-3.3 (colours from a real photo) spanning x in [-2, x_max],
    y in [-1.6, 1.6]: it fills the view of a camera at the origin; with x_max = 0 only the left half of its
    image (u < 48 px)."""
    photo = bundled_photo()
    xs, ys = np.meshgrid(np.linspace(-2.0, 2.0, 65), np.linspace(-1.6, 1.6, 48))
    cols = photo[(np.linspace(0, 479, 48)).astype(int)][:, (np.linspace(0, 639, 65)).astype(int)].reshape(-1, 3)
    keep = xs.reshape(-1) <= x_max + 1e-9
    z = 3.0 + RELIEF * (np.sin(xs * 2) * np.cos(ys * 1.5)).reshape(-1)
    n = int(keep.sum())
    means = np.stack([xs.reshape(-1), ys.reshape(-1), z], -1)[keep]
    params = {"means": torch.tensor(means, dtype=torch.float32), "quats": torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1),
              "scales": torch.full((n, 3), float(np.log(0.045))), "opacities": torch.full((n,), 3.0),
              "sh0": rgb_to_sh0(torch.tensor(cols[keep], dtype=torch.float32))[:, None], "shN": torch.zeros(n, 0, 3)}
    save_ply(path, params)
    return path


def pose_row(index: int, rot: np.ndarray, t, **extra) -> dict:
    q = rotmat_to_quat(rot)
    return {"index": index, "name": f"{index:06d}.png", "qw": q[0], "qx": q[1], "qy": q[2], "qz": q[3], "tx": t[0], "ty": t[1], "tz": t[2], **extra}


def blurred(scene: FrozenScene, extent_rad: float, samples: int = 12) -> np.ndarray:
    """A blurry frame: the mean (linear light) of renders rotating about y through ``extent_rad`` around the identity."""
    acc = np.zeros((H, W, 3))
    for s in np.linspace(-0.5, 0.5, samples):
        img, _ = scene.render(viewmat(torch.tensor(so3_exp(np.array([0.0, s * extent_rad, 0.0])), dtype=torch.float32), torch.zeros(3)))
        acc += srgb_to_linear(img.numpy())
    return linear_to_srgb(acc / samples).astype(np.float32)


@pytest.fixture(scope="module")
def half_plane(tmp_path_factory):
    """Two refined frames (one skipped) of the half plane, their blurry frames and the render_scene output."""
    root = tmp_path_factory.mktemp("half_plane")
    ply = plane_ply(root / "scene.ply", x_max=0.0)
    scene = FrozenScene(ply, Camera(W, H, F_PX, F_PX, W / 2, H / 2), "torch")
    poses = [(np.eye(3), np.zeros(3)), (so3_exp(np.radians([0.0, 3.0, 0.0])), np.array([0.05, 0.0, 0.0]))]
    initial, refined = [], []
    for i, (rot, t) in enumerate(poses + [(np.eye(3), np.zeros(3))]):
        path = root / "blurry" / f"{i:06d}.png"
        write_image(path, blurred(scene, np.radians(2.0)))
        initial.append(pose_row(i, rot, t, status="registered", undistorted_path=str(path)))
        refined.append(pose_row(i, rot, t, status="skipped" if i == 2 else "refined", flags="", centroid_offset_final_px=0.5 + i))
    initial, refined = pd.DataFrame(initial), pd.DataFrame(refined)
    renders = render_scene("half", refined, initial, CAMERAS, ply, root / "renders", root / "renders.parquet", backend="torch", device="cpu")
    return {"root": root, "ply": ply, "scene": scene, "poses": poses, "refined": refined, "renders": renders}


def test_render_scene_writes_a_direct_render_of_every_unskipped_frame(half_plane):
    renders, scene = half_plane["renders"], half_plane["scene"]
    assert renders["index"].tolist() == [0, 1]  # the skipped frame is not rendered
    p = scene.params
    for (rot, t), row in zip(half_plane["poses"], renders.itertuples()):
        vm = viewmat(torch.tensor(rot, dtype=torch.float32), torch.tensor(t, dtype=torch.float32))
        K = torch.tensor([[F_PX, 0, W / 2], [0, F_PX, H / 2], [0, 0, 1.0]])
        with torch.no_grad():  # every Gaussian, rasterized directly
            colors, alphas, _ = rasterize(p["means"], p["quats"], p["scales"], p["opacities"], p["colors"], vm[None], K[None], W, H,
                                          sh_degree=scene.sh_degree, backend="torch")
        direct, alpha = colors[0].clamp(0, 1).numpy(), alphas[0, ..., 0].numpy()
        assert np.abs(read_image(row.sharp_path) - direct).max() <= 0.5 / 255 + 1e-6  # 8-bit PNG rounding only
        assert np.abs(read_image(row.alpha_path)[..., 0] - alpha).max() <= 0.5 / 255 + 1e-6
        assert row.coverage == pytest.approx(float((alpha > 0.5).mean()), abs=2 / (W * H))
    assert renders.coverage.iloc[0] == pytest.approx(0.5, abs=0.05)  # the plane covers the left half of the first view


def test_score_indicators_on_a_scene_with_a_known_hole_and_known_camera_distances(half_plane, tmp_path):
    # sharp cameras 2 units apart on the x axis from x = 3; the first (x = 3) is held out, so the nearest
    # training camera to the first frame (centre 0, x = 5) is 2.5 spacings away (1.5 if the held-out one counted,
    # 5 if the distance were not divided by the spacing)
    sharp = pd.DataFrame([pose_row(k, np.eye(3), [-x, 0.0, 0.0], scene="half", held_out=k == 0, registered=True) for k, x in enumerate([3.0, 5.0, 7.0, 9.0, 11.0])])
    s = ScoreSettings(scorer="piqe", device="cpu")
    table = score_scene("half", half_plane["renders"], half_plane["refined"], sharp, s, tmp_path / "scores.parquet", num_threads=1).set_index("index")
    first = table.loc[0]
    assert first.camera_distance == pytest.approx(2.5, abs=1e-6)
    # frame 1: centre -R^T t with R a 3-degree turn about y and t = (0.05, 0, 0)
    rot, t = half_plane["poses"][1]
    assert table.loc[1].camera_distance == pytest.approx(np.linalg.norm(-rot.T @ t - np.array([5.0, 0, 0])) / 2.0, abs=1e-6)  # spacing 2
    assert first.hole_share == pytest.approx(0.5, abs=0.05)  # the right half of the view holds no Gaussian
    alpha = read_image(half_plane["renders"].alpha_path.iloc[0])[..., 0]
    assert first.hole_share == pytest.approx(float((alpha < s.hole_alpha).mean()), abs=1e-9)
    assert table.centroid_offset_px.tolist() == [0.5, 1.5]  # BPR's final value, carried over
    # the first frame's blurry image is a 2-degree blur about its own pose: low frequencies agree; the second
    # frame's pose is 3 degrees away from that image's, so they do not
    assert first.lowfreq_psnr > 30 and table.loc[1].lowfreq_psnr < first.lowfreq_psnr - 8, table.lowfreq_psnr.tolist()
    # the same by optical flow, in pixels, over the covered half only: the second render sits 80 tan(3 deg) = 4.2 px plus the
    # sideways step's parallax (80 x 0.05 / depth 2.2-3.8: 1.1-1.8 px, the same way) off its frame; measured 0.05 and 6.4 px
    assert first.flow_lowfreq_px < 0.3 and 5.3 < table.loc[1].flow_lowfreq_px < 7.0, table.flow_lowfreq_px.tolist()
    # a 2-degree turn about y at f = 80 px: a horizontal path of 80 tan(2 deg) = 2.8 px; measured 4.2 px (2 sigma of
    # the estimated kernel, which the smoothness prior widens), minor 0.9 px, orientation 0.2 deg
    assert 2.8 < first.blur_magnitude_px < 5.5 and first.blur_minor_px < first.blur_magnitude_px / 3
    assert min(first.blur_orientation_deg, 180 - first.blur_orientation_deg) < 10
    assert (table.quality_scorer == "piqe").all() and (table.device == "cpu").all()


def _identity_checkpoint(path):
    """A NAFNet checkpoint whose output is its input (ending convolution zero: out = x + 0)."""
    from gsrealblur.deblur.nafnet import NAFNet, NAFNetConfig

    cfg = NAFNetConfig(width=8, enc_blocks=[1, 1], middle_blocks=1, dec_blocks=[1, 1])
    model = NAFNet(cfg)
    torch.nn.init.zeros_(model.ending.weight)
    torch.nn.init.zeros_(model.ending.bias)
    torch.save({"config": json.dumps(asdict(cfg)), "model": model.state_dict()}, path)
    return path


def test_evaluate_scores_a_known_pair(tmp_path):
    from gsrealblur.deblur.evaluate import EvaluateSettings, evaluate

    sharp = bundled_photo("astronaut", (128, 96))
    write_image(tmp_path / "sharp" / "a.png", sharp)
    darker = np.clip(np.round(sharp * 255) - 13, 0, 255).astype(np.uint8)  # every pixel 13/255 darker (clipped at 0)
    write_image(tmp_path / "blurry" / "a.png", darker)
    truth = np.round(sharp * 255).astype(np.float64)
    expected_psnr = 10 * np.log10(255.0**2 / np.mean((truth - darker) ** 2))
    bench = [{"name": "known", "blurry": str(tmp_path / "blurry"), "sharp": str(tmp_path / "sharp"), "protocol": "plain"}]
    table = evaluate(_identity_checkpoint(tmp_path / "m.pt"), EvaluateSettings(benchmarks=bench, device="cpu", save_outputs=False),
                     tmp_path / "metrics.parquet", tmp_path / "summary.parquet", tmp_path / "summary.md").set_index("method")
    assert table.loc["input", "psnr"] == pytest.approx(expected_psnr, abs=1e-3)
    assert table.loc["nafnet", "psnr"] == pytest.approx(expected_psnr, abs=1e-3)  # the identity model changes nothing
    assert 22 < expected_psnr < 27.5 and table.loc["input", "ssim"] < 1.0
    summary = pd.read_parquet(tmp_path / "summary.parquet").set_index("method")
    assert summary.loc["nafnet", "images"] == 1 and summary.loc["nafnet", "psnr"] == pytest.approx(expected_psnr, abs=1e-3)
    assert "known" in (tmp_path / "summary.md").read_text()


def test_bpr_lowers_the_pose_error_of_a_small_scene_mean_over_frames(tmp_path):
    """refine_scene on three frames of the full plane, each blurred about the identity and registered with an
    offset; refinement_accuracy against the ground truth: the mean errors go down, as measured directly."""
    ply = plane_ply(tmp_path / "scene.ply")
    scene = FrozenScene(ply, Camera(W, H, F_PX, F_PX, W / 2, H / 2), "torch")
    offsets = [([0.4, -0.6, 0.1], [0.06, -0.04, 0.0]), ([-0.5, 0.3, 0.0], [-0.04, 0.05, 0.0]), ([0.2, 0.5, -0.2], [0.05, 0.03, 0.0])]
    extent = np.radians(3.0)
    initial, gt, frames = [], [], []
    for i, (deg, t) in enumerate(offsets):
        path = tmp_path / "blurry" / f"{i:06d}.png"
        write_image(path, blurred(scene, extent, samples=8))
        initial.append(pose_row(i, so3_exp(np.radians(deg)), t, scene="p", status="registered", undistorted_path=str(path)))
        traj = [[*rotmat_to_quat(so3_exp(np.array([0.0, s * extent, 0.0]))), 0.0, 0.0, 0.0] for s in np.linspace(-0.5, 0.5, 8)]
        gt.append(pose_row(i, np.eye(3), [0.0, 0.0, 0.0], role="blurry", trajectory=traj))
        frames.append({"role": "blurry", "index": i, "source_index": i})
    # sharp cameras: ground truth and SfM agree (the similarity alignment is the identity); spacing 0.1
    sharp_rows = [pose_row(10 + k, np.eye(3), [-0.1 * k, 0.0, 0.0]) for k in range(4)]
    sharp = pd.DataFrame([{**r, "registered": True, "held_out": False} for r in sharp_rows])
    gt += [{**r, "role": "sharp", "trajectory": None} for r in sharp_rows]
    frames += [{"role": "sharp", "index": r["index"], "source_index": r["index"]} for r in sharp_rows]
    initial = pd.DataFrame(initial)
    s = BPRSettings(model="bpr", iterations=80, lr_rotation=1e-3, lr_translation=4e-3, kernel_size=21, kernel_render_scale=1.0, min_coverage=0.5, device="cpu", backend="torch")
    refined = refine_scene("p", initial, CAMERAS, ply, {"passed": True}, 1.0, s, tmp_path / "refined.parquet")
    assert (refined.status == "refined").all()
    acc = refinement_accuracy(pd.DataFrame(gt), pd.DataFrame(frames), sharp, initial, refined)
    assert acc["frames"] == 3 and acc["flagged"] == 0
    for ref in ("midpoint", "mean"):  # the same pose here: a symmetric path about the identity
        before, after = acc[ref]["initial"], acc[ref]["refined"]
        assert before["rotation_deg_mean"] == pytest.approx(np.mean([np.linalg.norm(d) for d, _ in offsets]), rel=1e-3)
        # measured (80 iterations): rotation 0.63 -> 0.38 deg, translation 0.65 -> 0.21 spacings
        assert after["rotation_deg_mean"] < 0.75 * before["rotation_deg_mean"], (before, after)
        assert after["translation_spacing_mean"] < 0.5 * before["translation_spacing_mean"], (before, after)


def test_bpr_and_render_see_the_same_gaussians_with_a_large_one_near_the_camera(tmp_path):
    """A large Gaussian 0.6 units in front of the camera, its centre 40% of the width left of the image
    (outside the enlarged view of a centre-based culling) but its splat covering the left part of the
    image: BPR's culled scene keeps it, renders what the whole scene renders, and render_scene writes it."""
    from gsrealblur.bpr.objective import FrameObjective

    ply = plane_ply(tmp_path / "plane.ply")
    from gsrealblur.splat.ply import load_ply

    raw = load_ply(ply)
    z_near = 0.6
    x_near = -(0.4 * W + W / 2) * z_near / F_PX  # projects 0.4 W left of the image's left edge
    # the big one, and two small ones out of any view near this one: far to the side, and behind the camera
    big = {"means": torch.tensor([[x_near, 0.0, z_near], [12.0, 0.0, 3.0], [0.0, 0.0, -3.0]]), "quats": torch.tensor([[1.0, 0, 0, 0]]).repeat(3, 1),
           "scales": torch.log(torch.tensor([0.35, 0.05, 0.05]))[:, None].repeat(1, 3), "opacities": torch.tensor([4.0, 3.0, 3.0]),
           "sh0": rgb_to_sh0(torch.tensor([[0.9, 0.1, 0.1]] * 3))[:, None], "shN": torch.zeros(3, 0, 3)}
    params = {k: torch.cat([raw[k], big[k]]) for k in big}
    save_ply(tmp_path / "scene.ply", params)
    scene = FrozenScene(tmp_path / "scene.ply", Camera(W, H, F_PX, F_PX, W / 2, H / 2), "torch")
    vm = viewmat(torch.eye(3), torch.zeros(3))
    with torch.no_grad():
        whole, whole_alpha = scene.render(vm)
        culled = scene.visible_from(vm)
        assert len(culled.params["means"]) == len(scene.params["means"]) - 2  # it does cull (the two far outside any near view)
        assert bool((culled.params["means"][:, 2] == z_near).any())  # ... but keeps the big one
        near = viewmat(torch.tensor(so3_exp(np.radians([0.3, -0.4, 0.0])), dtype=torch.float32), torch.tensor([0.01, 0.0, 0.0]))
        for pose in (vm, near):
            torch.testing.assert_close(culled.render(pose)[0], scene.render(pose)[0], rtol=0, atol=1e-6)
    red = whole[:, :10, 0].mean() - whole[:, :10, 1].mean()
    assert red > 0.3  # the near Gaussian does cover the image's left edge
    # BPR renders exactly what render_scene writes for the same pose
    blurry = tmp_path / "blurry.png"
    write_image(blurry, whole.numpy())
    objective = FrameObjective(scene, torch.from_numpy(read_image(blurry)), torch.eye(3), torch.zeros(3),
                               BPRSettings(model="bpr", iterations=1, kernel_size=21, kernel_render_scale=1.0, device="cpu", backend="torch"))
    with torch.no_grad():
        bpr_view, _ = objective.scene.render(vm)
    rows = pd.DataFrame([pose_row(0, np.eye(3), [0.0, 0.0, 0.0], status="refined", flags="")])
    initial = pd.DataFrame([pose_row(0, np.eye(3), [0.0, 0.0, 0.0], status="registered", undistorted_path=str(blurry))])
    table = render_scene("near", rows, initial, CAMERAS, tmp_path / "scene.ply", tmp_path / "renders", tmp_path / "renders.parquet", backend="torch", device="cpu")
    assert np.abs(read_image(table.sharp_path.iloc[0]) - bpr_view.numpy()).max() <= 0.5 / 255 + 1e-6
    assert np.abs(read_image(table.sharp_path.iloc[0]) - whole.numpy()).max() <= 0.5 / 255 + 1e-6
