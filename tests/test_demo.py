"""The embedded demo capture: determinism, ground-truth consistency, blur statistics."""

import hashlib

import av
import numpy as np
import pytest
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


def hard_views(width: int = 64, height: int = 48):
    """The tiny demo's scene, its intrinsics and size, and views on the sharp and handheld paths (where the floor
    and walls reach behind the camera) and 0.3 m in front of the nearest box, each with a random pixel offset."""
    import gsrealblur.capture.demo as demo

    settings = DemoSettings.from_config({**TINY_DEMO, "width": width, "height": height})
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
    return scene, K, W, H, views


def test_culling_each_quad_to_its_pixel_box_loses_no_hit(monkeypatch):
    """The ray caster tests each quad only against the pixels its projection covers: its render equals, bit for
    bit, the one that tests every quad against every pixel, on the sharp and handheld paths (where the floor and
    walls reach behind the camera) and on a camera moved close to the nearest box."""
    import gsrealblur.capture.demo as demo

    scene, K, W, H, views = hard_views()
    culled = [render(scene, rot, t, K, W, H, offset) for rot, t, offset in views]
    monkeypatch.setattr(demo, "_quad_pixel_boxes", lambda scene, *args: [(0, H, 0, W)] * len(scene.origins))
    for res, (rot, t, offset) in zip(culled, views):
        dense = render(scene, rot, t, K, W, H, offset)
        assert (dense.quad >= 0).sum() > 0.5 * W * H
        for name in ("rgb", "depth", "quad", "uv"):
            assert torch.equal(getattr(res, name), getattr(dense, name)), name


def test_the_native_ray_caster_gives_the_torch_paths_bits_on_any_thread_count():
    """csrc/raycast.cpp is built by make install and chosen by default; on the hard views it gives the torch path's
    image, depth, quad and position to the bit, with 1 and 2 threads (the demo capture's bytes do not depend on
    whether the kernel could be built)."""
    import os

    from gsrealblur import kernels
    from gsrealblur.capture.demo import RAYCAST_EXTENSION

    if os.environ.get("GSREALBLUR_NATIVE") == "0":
        pytest.skip("native kernels disabled by GSREALBLUR_NATIVE=0")
    assert kernels.available(RAYCAST_EXTENSION)
    scene, K, W, H, views = hard_views(96, 72)
    threads = torch.get_num_threads()
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            for rot, t, offset in views:
                ref, auto = render(scene, rot, t, K, W, H, offset, native=False), render(scene, rot, t, K, W, H, offset)
                assert (ref.quad >= 0).any()
                for name in ("rgb", "depth", "quad", "uv"):
                    assert torch.equal(getattr(ref, name), getattr(auto, name)), (n, name)
    finally:
        torch.set_num_threads(threads)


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


# --------------------------------------------------------------------------------------------------
# Real-camera effects (demo.rolling_shutter_ms, tone_curve, highlight_gain): off by default
# --------------------------------------------------------------------------------------------------


def _small_view():
    import gsrealblur.capture.demo as demo

    settings = DemoSettings.from_config({**TINY_DEMO, "width": 96, "height": 64})
    scene = build_scene(settings.seed, settings.texture_px_per_m)
    mid = demo.handheld_path(1, np.random.default_rng(5))[0]
    return demo, settings, scene, intrinsics(settings), mid


def test_a_band_of_rows_ray_cast_alone_gives_those_rows_of_the_full_image():
    demo, settings, scene, K, (rot, t) = _small_view()
    W, H = settings.width, settings.height
    full = render(scene, rot, t, K, W, H, (0.3, 0.7)).rgb
    for r0, r1 in ((0, 5), (20, 37), (60, 64)):
        K_band = K.copy()
        K_band[1, 2] -= r0
        band = render(scene, rot, t, K_band, W, r1 - r0, (0.3, 0.7)).rgb
        torch.testing.assert_close(band, full[r0:r1], atol=1e-5, rtol=0)


def test_a_rolling_shutter_shears_a_panning_frame_by_each_rows_readout_time():
    """A pan at a constant rate (rotation about the camera's y axis, one instant per frame): with the rows read out
    over ``readout`` exposures, a band centred at row r is the global-shutter image shifted by fx * rate * (r/H - 0.5)
    * readout pixels (small angles; times the mean of 1 + (x/fx)^2 over the columns), with opposite signs above and
    below the centre; no readout gives the global-shutter frame."""
    import cv2

    demo, settings, scene, K, mid = _small_view()
    W, H = settings.width, settings.height
    rate = 0.05  # rad per exposure
    shake = lambda ts: np.stack([np.zeros_like(ts), rate * (ts - 0.5), np.zeros_like(ts), *(np.zeros_like(ts),) * 3], -1)  # noqa: E731
    ts, offsets = np.array([0.5]), [(0.5, 0.5)]
    glob = demo.rolling_shutter_frame(scene, mid, shake, ts, 1.0, K, W, H, 0.0, offsets, bands=8).numpy()
    torch.testing.assert_close(torch.from_numpy(glob), render(scene, *mid, K, W, H).rgb, atol=1e-5, rtol=0)
    readout = 2.0  # the readout spans two exposures: +-1 exposure at the top and bottom rows
    sheared = demo.rolling_shutter_frame(scene, mid, shake, ts, 1.0, K, W, H, readout, offsets, bands=8).numpy()
    candidates = np.arange(-6.0, 6.0001, 0.05)
    moved = [cv2.warpAffine(glob.astype(np.float32), np.float32([[1, 0, dx], [0, 1, 0]]), (W, H), flags=cv2.INTER_CUBIC) for dx in candidates]

    def band_shift(r0: int, r1: int) -> float:  # the horizontal shift of the global frame that best explains the band
        errors = [np.abs(m[r0:r1, 8:-8] - sheared[r0:r1, 8:-8]).mean() for m in moved]
        return float(candidates[int(np.argmin(errors))])

    off_axis = 1.0 + np.mean(((np.arange(W) + 0.5 - K[0, 2]) / K[0, 0]) ** 2)  # a pan moves pixel column x by fx*angle*(1 + (x/fx)^2)
    shifts = []
    for b, (r0, r1) in enumerate(zip(range(0, H, H // 8), range(H // 8, H + 1, H // 8))):
        dx = band_shift(r0, r1)
        expected = K[0, 0] * rate * ((r0 + r1) / 2 / H - 0.5) * readout * off_axis
        shifts.append((dx, expected))
    assert abs(shifts[0][1]) > 3.5 and shifts[0][1] * shifts[-1][1] < 0  # a shear worth measuring: 4 px, opposite at the bottom
    for dx, expected in shifts:
        assert abs(dx - expected) < 0.3, [(round(a, 2), round(b, 2)) for a, b in shifts]


def test_the_camera_encoding_is_srgb_by_default_and_the_other_curves_and_gain_do_what_they_say():
    from gsrealblur.capture.demo import display

    x = np.linspace(0.0, 1.2, 241)
    base = DemoSettings()
    assert np.array_equal(display(x, base), linear_to_srgb(x))  # the default: exactly sRGB (the same demo bytes)
    gamma = display(x, DemoSettings(tone_curve="gamma22"))
    np.testing.assert_allclose(gamma, np.clip(x, 0, 1) ** (1 / 2.2))
    filmic = display(x, DemoSettings(tone_curve="filmic"))
    assert (np.diff(filmic) >= 0).all() and filmic[0] == 0.0
    assert filmic[200] < linear_to_srgb(np.array([1.0]))[0] - 0.05  # highlights rolled off: 1.0 maps to ~0.9, not 1
    clipped = display(x, DemoSettings(highlight_gain=2.0))
    assert np.allclose(clipped[x >= 0.5], 1.0) and (clipped[x < 0.49] < 0.99).all()  # light above 1/gain blows out
    np.testing.assert_allclose(clipped[x < 0.5], linear_to_srgb(2.0 * x[x < 0.5]))
    import pytest

    with pytest.raises(ValueError, match=r"demo.tone_curve: 'log' is not one of srgb, gamma22, filmic"):
        display(x, DemoSettings(tone_curve="log"))


def test_effects_change_the_videos_but_not_the_ground_truth(tiny_demo, tmp_path):
    """A rolling-shutter capture keeps the same poses, trajectories and sharp video and changes only the handheld
    frames; a gain of 4 blows out a quarter of the sharp video's pixels (none without), and the filmic curve then
    rolls those highlights off below white."""
    rs = tmp_path / "rs"
    make_demo_capture(rs, DemoSettings.from_config({**TINY_DEMO, "rolling_shutter_ms": 12.0}), progress=False)
    assert digest(rs / "sharp.mp4") == digest(tiny_demo / "sharp.mp4")
    assert digest(rs / "ground_truth.parquet") == digest(tiny_demo / "ground_truth.parquet")
    assert digest(rs / "blurry.mp4") != digest(tiny_demo / "blurry.mp4")
    def share_at_least(path, level):
        with av.open(str(path)) as container:
            frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
        return float(np.mean([(f.max(-1) >= level).mean() for f in frames]))

    lit, filmic = tmp_path / "lit", tmp_path / "filmic"
    make_demo_capture(lit, DemoSettings.from_config({**TINY_DEMO, "highlight_gain": 4.0}), progress=False)
    make_demo_capture(filmic, DemoSettings.from_config({**TINY_DEMO, "highlight_gain": 4.0, "tone_curve": "filmic"}), progress=False)
    assert share_at_least(tiny_demo / "sharp.mp4", 250) < 0.001
    assert share_at_least(lit / "sharp.mp4", 250) > 0.2  # measured 0.28
    assert share_at_least(filmic / "sharp.mp4", 250) < 0.1 and share_at_least(filmic / "sharp.mp4", 225) > 0.3  # 0.04; 0.42
