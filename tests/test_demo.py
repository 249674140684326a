"""The embedded demo capture: determinism, ground-truth consistency, blur statistics."""

import hashlib

import av
import numpy as np
import torch

from conftest import TINY_DEMO
from gsrealblur.capture.demo import DemoSettings, build_scene, ground_truth_pose, intrinsics, make_demo_capture, render
from gsrealblur.geometry import project
from gsrealblur.io import GROUND_TRUTH_SCHEMA, linear_to_srgb, read_table


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_same_seed_same_bytes_other_seed_differs(tiny_demo, tmp_path):
    again = tmp_path / "again"
    make_demo_capture(again, DemoSettings.from_config(TINY_DEMO), progress=False)
    for name in ("sharp.mp4", "blurry.mp4", "ground_truth.parquet"):
        assert digest(tiny_demo / name) == digest(again / name), name
    other = tmp_path / "other"
    make_demo_capture(other, DemoSettings.from_config({**TINY_DEMO, "seed": 4}), progress=False)
    assert digest(tiny_demo / "sharp.mp4") != digest(other / "sharp.mp4")


def test_ground_truth_table(tiny_demo):
    gt = read_table(tiny_demo / "ground_truth.parquet", GROUND_TRUTH_SCHEMA)
    assert (gt.role == "sharp").sum() == TINY_DEMO["sharp_frames"]
    blurry = gt[gt.role == "blurry"]
    assert len(blurry) == TINY_DEMO["blurry_frames"]
    for traj in blurry.trajectory:
        assert len(traj) == TINY_DEMO["blur_samples"]
    # blur lengths land in the configured range (scaled to it by construction, measured afterwards)
    assert blurry.blur_px.min() >= 0.8 * TINY_DEMO["blur_min_px"]
    assert blurry.blur_px.max() <= 1.2 * TINY_DEMO["blur_max_px"]
    # the mid-exposure pose lies between the trajectory's middle samples
    for _, row in blurry.iterrows():
        traj = np.array([list(p) for p in row.trajectory])
        mid = traj[len(traj) // 2 - 1 : len(traj) // 2 + 1].mean(0)
        np.testing.assert_allclose(mid[4:], [row.tx, row.ty, row.tz], atol=5e-3)


def test_projected_points_land_where_the_renderer_shows_them(tiny_demo):
    """Centres of the scene's faces, projected through the stored GT pose, hit that face in the render."""
    settings = DemoSettings.from_config(TINY_DEMO)
    scene = build_scene(settings.seed, settings.texture_px_per_m)
    gt = read_table(tiny_demo / "ground_truth.parquet", GROUND_TRUTH_SCHEMA)
    K = intrinsics(settings)
    centres = (scene.origins + 0.5 * scene.edge_u + 0.5 * scene.edge_v).double().numpy()
    checked = 0
    for _, row in gt.iloc[::3].iterrows():
        rot, t = ground_truth_pose(row)
        Kr = np.array([[row.fx, 0, row.cx], [0, row.fy, row.cy], [0, 0, 1]])
        np.testing.assert_allclose(Kr, K)
        res = render(scene, rot, t, K, settings.width, settings.height)
        uv, z = project(centres, rot, t, row.fx, row.fy, row.cx, row.cy)
        for q, ((u, v), depth) in enumerate(zip(uv, z)):
            j, i = int(np.floor(u)), int(np.floor(v))
            if depth <= 0 or not (0 <= j < settings.width and 0 <= i < settings.height):
                continue
            if abs(res.depth[i, j].item() - depth) > 1e-3 * depth:
                continue  # occluded by something nearer
            assert res.quad[i, j].item() == q
            # the ray through the pixel centre is within half a pixel of the face centre
            du = 0.5 / (settings.width) * 40  # generous bound in face coordinates for faces >= 0.4 m
            np.testing.assert_allclose(res.uv[i, j].numpy(), [0.5, 0.5], atol=max(du, 0.05))
            checked += 1
    assert checked >= 5


def test_culling_each_quad_to_its_pixel_box_loses_no_hit(monkeypatch):
    """The ray caster tests each quad only against the pixels its projection covers: its render equals, bit for
    bit, the one that tests every quad against every pixel, on the sharp and handheld paths (where the floor and
    walls reach behind the camera) and on a camera moved close to the nearest box."""
    import gsrealblur.capture.demo as demo

    settings = DemoSettings.from_config({**TINY_DEMO, "width": 64, "height": 48})
    W, H, K = settings.width, settings.height, intrinsics(settings)
    scene = build_scene(settings.seed, settings.texture_px_per_m)
    rng = np.random.default_rng(0)
    poses = demo.sharp_path(4, rng) + [demo.apply_offset(mid, 0.05 * rng.normal(size=6)) for mid in demo.handheld_path(4, rng)]
    rot0, _ = poses[0]
    box = (scene.origins + 0.5 * scene.edge_u + 0.5 * scene.edge_v).double().numpy()[-1]  # a face of the top box
    poses.append((rot0, -rot0 @ (box - 0.3 * rot0[2])))  # 0.3 m in front of it, looking the same way
    views = [(rot, t, tuple(rng.uniform(0, 1, 2))) for rot, t in poses]
    corners = torch.stack([scene.origins + a * scene.edge_u + b * scene.edge_v for a, b in ((0, 0), (1, 0), (0, 1), (1, 1))], 1).double().numpy()
    behind = [((corners @ rot.T + t)[..., 2] < 1e-4) for rot, t, _ in views]
    assert sum(bool((b.any(1) & ~b.all(1)).any()) for b in behind) >= 4, "too few views with a quad crossing the near plane"
    culled = [render(scene, rot, t, K, W, H, offset) for rot, t, offset in views]
    monkeypatch.setattr(demo, "_quad_pixel_boxes", lambda scene, *args: [(0, H, 0, W)] * len(scene.origins))
    for res, (rot, t, offset) in zip(culled, views):
        dense = render(scene, rot, t, K, W, H, offset)
        assert (dense.quad >= 0).sum() > 0.5 * W * H
        for name in ("rgb", "depth", "quad", "uv"):
            assert torch.equal(getattr(res, name), getattr(dense, name)), name


def test_sharp_video_frames_match_renders_at_gt_pose(tiny_demo):
    settings = DemoSettings.from_config(TINY_DEMO)
    scene = build_scene(settings.seed, settings.texture_px_per_m)
    gt = read_table(tiny_demo / "ground_truth.parquet", GROUND_TRUTH_SCHEMA)
    sharp = gt[gt.role == "sharp"].reset_index(drop=True)
    with av.open(str(tiny_demo / "sharp.mp4")) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(frames) == len(sharp)
    K = intrinsics(settings)
    for k in (0, len(frames) // 2, len(frames) - 1):
        rot, t = ground_truth_pose(sharp.iloc[k])
        ref = linear_to_srgb(render(scene, rot, t, K, settings.width, settings.height).rgb.numpy())
        mse = np.mean((frames[k] / 255.0 - ref) ** 2)
        psnr = -10 * np.log10(mse)
        assert psnr > 27, f"frame {k}: video vs render PSNR {psnr:.1f} dB"
        # and a wrong pose (the next frame's) matches clearly worse
        rot2, t2 = ground_truth_pose(sharp.iloc[min(k + 3, len(sharp) - 1) if k < len(sharp) - 1 else k - 3])
        ref2 = linear_to_srgb(render(scene, rot2, t2, K, settings.width, settings.height).rgb.numpy())
        assert -10 * np.log10(np.mean((frames[k] / 255.0 - ref2) ** 2)) < psnr - 3


def test_blurry_frame_is_blurrier_than_sharp(tiny_demo):
    import cv2

    def sharpness(path):
        with av.open(str(path)) as c:
            return np.mean([cv2.Laplacian(cv2.cvtColor(f.to_ndarray(format="rgb24"), cv2.COLOR_RGB2GRAY), cv2.CV_64F).var() for f in c.decode(video=0)])

    assert sharpness(tiny_demo / "blurry.mp4") < 0.7 * sharpness(tiny_demo / "sharp.mp4")
