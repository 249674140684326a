"""The pose benchmark's synthetic blur: sized in pixels (or camera spacings), its blur length, the frame counts."""

import json

import numpy as np
import pandas as pd
import pytest
import yaml

from conftest import ROOT
from gsrealblur.analysis.pose_benchmark import VARIANTS, BenchmarkSettings, frame_counts, grid_points, offset_pose, random_path, size_path, summary_markdown, summary_table
from gsrealblur.io import POSE_BENCH_ERRORS_SCHEMA, POSE_BENCH_FRAMES_SCHEMA
from gsrealblur.bpr.scene import Camera
from gsrealblur.geometry import blur_length_px, so3_exp

CAMERA = Camera(320, 240, 277.0, 277.0, 160.0, 120.0)


def scene_points(rng, n=400):
    """Points on a wall 2-6 units in front of a camera at the origin looking down +z."""
    z = rng.uniform(2.0, 6.0, n)
    x, y = rng.uniform(-0.55, 0.55, n) * z, rng.uniform(-0.42, 0.42, n) * z
    return np.stack([x, y, z], -1)


def test_grid_points_keep_one_visible_point_per_cell():
    rng = np.random.default_rng(0)
    behind = np.array([[0.0, 0.0, -3.0], [50.0, 0.0, 3.0]])  # behind the camera, outside the image
    points = np.concatenate([scene_points(rng), behind])
    grid = grid_points(points, np.eye(3), np.zeros(3), CAMERA)
    assert 40 <= len(grid) <= 48 and not any((grid == b).all(1).any() for b in behind)
    cells = {(int(u * 8 // 320), int(v * 6 // 240)) for u, v in grid[:, :2] / grid[:, 2:] * 277.0 + [160.0, 120.0]}
    assert len(cells) == len(grid)


def test_blur_length_matches_the_analytic_path_of_a_yaw_and_a_sideways_step():
    """blur_length_px (the demo capture's and the pose benchmark's measure): a pure yaw of a small angle moves
    the points near the optical axis by about fx x angle pixels; a sideways step d moves a point at depth z by
    exactly fx x d / z, whatever the principal point."""
    rng = np.random.default_rng(1)
    points = scene_points(rng, 48)
    yaw = [(so3_exp(np.array([0.0, a, 0.0])), np.zeros(3)) for a in np.linspace(0, 0.01, 11)]
    near_axis = points[np.abs(points[:, 0] / points[:, 2]) < 0.1]
    assert blur_length_px(near_axis, yaw, CAMERA.fx, CAMERA.fy) == pytest.approx(277.0 * 0.01, rel=0.02)
    step = [(np.eye(3), np.array([-d, 0.0, 0.0])) for d in np.linspace(0, 0.05, 6)]  # the camera moves +x by 0.05
    assert blur_length_px(points, step, CAMERA.fx, CAMERA.fy) == pytest.approx(np.mean(CAMERA.fx * 0.05 / points[:, 2]), rel=1e-12)
    assert blur_length_px(points, step[:1], CAMERA.fx, CAMERA.fy) == 0.0  # one pose: no path


@pytest.mark.parametrize("spacing", [0.05, 1.0, 20.0])
def test_paths_sized_in_pixels_land_on_their_target_whatever_the_camera_spacing(spacing):
    """GS-Blur's path (0.5 x spacing) blurs by hundreds of px when cameras are far apart; sized in pixels
    it lands on the target, for close and far cameras alike, and keeps its shape."""
    rng = np.random.default_rng(2)
    points = grid_points(scene_points(rng), np.eye(3), np.zeros(3), CAMERA)
    s = BenchmarkSettings(samples=31)
    for target in (4.0, 12.0, 20.0):
        path = random_path(rng, spacing, s)
        sized, scale = size_path(path, np.eye(3), np.zeros(3), points, CAMERA, target)
        poses = [offset_pose(np.eye(3), np.zeros(3), o) for o in sized]
        assert blur_length_px(points, poses, CAMERA.fx, CAMERA.fy) == pytest.approx(target, rel=0.01)
        assert np.allclose(sized, scale * path)
    far = blur_length_px(points, [offset_pose(np.eye(3), np.zeros(3), o) for o in random_path(np.random.default_rng(3), 20.0, s)], CAMERA.fx, CAMERA.fy)
    assert far > 100  # what size_by spacing gives with cameras 20 units apart


def test_spacing_keeps_gs_blurs_paths():
    """size_by spacing draws exactly the paths of before (same seed, same rng sequence)."""
    s = BenchmarkSettings(size_by="spacing", samples=11)
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    order = int(b.integers(1, 5))
    trans = np.stack([b.uniform(-1, 1, order + 1), b.uniform(-1, 1, order + 1), b.uniform(-0.1, 0.1, order + 1)], -1)
    trans = trans - trans.mean(0)
    trans *= 0.5 * 2.0 / np.linalg.norm(trans, axis=1).max()
    path = random_path(a, 2.0, s)
    assert np.linalg.norm(path[:, 3:], axis=1).max() <= 0.5 * 2.0 + 1e-9
    assert np.allclose(path[0, 3:], trans[0]) and np.allclose(path[-1, 3:], trans[-1])


def test_settings_check_their_values_and_match_the_schema_defaults():
    with pytest.raises(ValueError, match="size_by is 'px'"):
        BenchmarkSettings(size_by="px")
    with pytest.raises(ValueError, match=r"blur_px is \[20.0, 4.0\]"):
        BenchmarkSettings.from_config({"blur_px": [20, 4]})
    with pytest.raises(ValueError, match="translation_factor or rotation_range must be > 0"):
        BenchmarkSettings(translation_factor=0.0, rotation_range=0.0)
    assert BenchmarkSettings.from_config({"blur_px": [2, 8]}).blur_px == (2.0, 8.0)
    props = yaml.safe_load((ROOT / "workflow/schemas/config.schema.yaml").read_text())["properties"]["pose_benchmark"]["properties"]
    defaults = BenchmarkSettings()
    for key in ("size_by", "blur_px", "translation_factor", "device"):
        value = props[key]["default"]
        assert (tuple(value) if isinstance(value, list) else value) == getattr(defaults, key), key
    shipped = yaml.safe_load((ROOT / "config/config.yaml").read_text())["pose_benchmark"]
    assert shipped["size_by"] == "pixels" and tuple(shipped["blur_px"]) == (4.0, 20.0)


def test_frame_counts_and_markdown_report_registered_frames():
    frames = pd.DataFrame([
        {"scene": "s", "view": f"v{i}.png", "source_view": "000000.png", "blur": "renders", "size_by": "pixels", "target_px": t, "blur_px": t + 0.1,
         "motion_scale": 0.2, "registered": ok, "reason": "" if ok else "too few 2D-3D matches (3 < 25) | x"}
        for i, (t, ok) in enumerate([(4.0, True), (9.0, True), (19.0, False)])
    ], columns=POSE_BENCH_FRAMES_SCHEMA.names)
    rows = []
    for view in ("v0.png", "v1.png"):
        for start in ("registered", "offset"):
            for variant in VARIANTS:
                for ref in ("midpoint", "mean"):
                    err = np.nan if (view, variant) == ("v1.png", "centroid") else 0.1 if variant == "none" else 0.05
                    rows.append({"scene": "s", "view": view, "blur": "renders", "start": start, "variant": variant, "reference": ref, "rotation_error_deg": err, "translation_error": 0.01,
                                 "translation_error_spacing": 0.02 if start == "registered" else 0.04, "misalignment_px": 1.0 if variant == "none" else 0.2,
                                 "seconds": 0.0 if variant == "none" else 4.5, "blur_px": 4.0, "device": "cpu", "backend": "torch"})
    bench = pd.DataFrame(rows, columns=POSE_BENCH_ERRORS_SCHEMA.names)
    counts = frame_counts(frames, bench, BenchmarkSettings())
    assert (counts["total"], counts["registered"]) == (3, 2)
    assert counts["per_variant"] == {"none": 2, "appearance": 2, "centroid": 1, "both": 2, "trajectory": 2}  # from the registered start
    assert counts["blur_px_failed"]["max"] == pytest.approx(19.1) and counts["blur_px_range"] == [4.0, 20.0]
    json.dumps(counts)  # the summary.json
    summary = summary_table(bench)
    by = summary.set_index(["blur", "start", "reference", "variant"])
    assert (summary.frames == 1).all()  # like for like: only v0.png, the frame every variant scored (centroid lost v1.png)
    assert by.loc[("renders", "offset", "mean", "trajectory"), "translation_spacing_mean"] == pytest.approx(0.04)
    assert by.loc[("renders", "offset", "mean", "both"), "misalignment_px_median"] == pytest.approx(0.2)
    assert by.loc[("renders", "offset", "mean", "both"), "seconds_mean"] == pytest.approx(4.5)
    md = summary_markdown("s", summary, "cpu, rasterizer torch", counts, frames)
    assert "**2 of 3 synthetic frames registered** (paths sized to 4-20 px of blur; blur 4.1-19.1 px, median 9.1)" in md
    assert "none 2, appearance 2, centroid 1, both 2, trajectory 2" in md and "| v2.png | 000000.png | renders | 19.0 | 19.1 | no: too few 2D-3D matches (3 < 25) / x |" in md
    assert "## Blur from 3DGS renders (GS-Blur style: the trajectory model's own forward model): from the offset start, against the path's mean pose" in md
    assert ("Frames made as blur from 3DGS renders (GS-Blur style: the trajectory model's own forward model): 2 of 3 registered; scored per variant: "
            "none 2, appearance 2, centroid 1, both 2, trajectory 2.") in md
    # the same frames again as exact-scene blur: a table of their own, like for like within it
    exact_frames = frames.assign(view=frames.view.str.replace(".png", "_exact.png"), blur="exact")
    exact_rows = bench.assign(view=bench.view.str.replace(".png", "_exact.png"), blur="exact", misalignment_px=bench.misalignment_px * 2)
    both = BenchmarkSettings(blur_source="both")
    all_frames, all_rows = pd.concat([frames, exact_frames]), pd.concat([bench, exact_rows])
    counts = frame_counts(all_frames, all_rows, both)
    per_variant = {"none": 2, "appearance": 2, "centroid": 1, "both": 2, "trajectory": 2}
    assert counts["per_blur"] == {"renders": {"total": 3, "registered": 2, "per_variant": per_variant},
                                  "exact": {"total": 3, "registered": 2, "per_variant": per_variant}} and counts["blur_source"] == "both"
    assert counts["per_variant"]["centroid"] == 2  # over both sources
    two = summary_table(all_rows).set_index(["blur", "start", "reference", "variant"])
    assert two.loc[("exact", "offset", "mean", "both"), "misalignment_px_median"] == pytest.approx(0.4) and two.loc[("exact", "offset", "mean", "both"), "frames"] == 1
    md = summary_markdown("s", summary_table(pd.concat([exact_rows, bench])), "", counts, all_frames)  # sections in source order, whatever the rows' order
    assert md.index("## Blur from 3DGS renders") < md.index("## Exact-scene blur") and md.index("registered start, against the path's midpoint") < md.index("offset start")
    assert "## Exact-scene blur (the demo's ray caster along the path carried into the true world): from the registered start, against the path's midpoint pose" in md
    with pytest.raises(ValueError, match="blur_source is 'exact scene'; expected renders, exact or both"):
        BenchmarkSettings(blur_source="exact scene")
    assert "| both | 1 | 0.200 | 0.200 | 0.040 | 0.040 | 0.0500 | 0.0500 | +0% / +50% | 4.5 |" in md  # reduction against none
    assert "Like for like: every row over the same 1 frames, those every variant scored" in md


def test_no_registered_frame_still_gives_a_summary():
    """A run where no synthetic frame registered (a 30-step 3DGS, a hard scene): typed empty tables, zero counts."""
    from gsrealblur.analysis.pose_benchmark import _typed

    frames = _typed([{"scene": "s", "view": "v0.png", "source_view": "a.png", "blur": "renders", "size_by": "pixels", "target_px": 9.0, "blur_px": 9.0,
                      "motion_scale": 0.1, "registered": False, "reason": "too few features (3)"}], POSE_BENCH_FRAMES_SCHEMA)
    bench = _typed([], POSE_BENCH_ERRORS_SCHEMA)
    summary = summary_table(bench)
    counts = frame_counts(frames, bench, BenchmarkSettings())
    assert summary.empty and (counts["total"], counts["registered"], counts["blur_px_registered"]) == (1, 0, None)
    assert "**0 of 1 synthetic frames registered**" in summary_markdown("s", summary, "", counts, frames)


def test_trajectory_iterations_add_variants_and_the_offset_start_is_reported():
    settings = BenchmarkSettings.from_config({"trajectory_iterations": [30, 5], "initial_offset_spacing": 0.3, "initial_offset_deg": 0.4})
    variants = settings.variants()
    assert list(variants) == [*VARIANTS, "trajectory@30", "trajectory@5"]
    assert variants["trajectory@30"] == {"model": "trajectory", "rolling_shutter_ms": 0.0, "rolling_shutter_range_ms": None, "trajectory_solver": "adam", "trajectory_iterations": 30}
    assert BenchmarkSettings().variants() == VARIANTS
    with pytest.raises(ValueError, match=r"trajectory_iterations is \[0\]"):
        BenchmarkSettings.from_config({"trajectory_iterations": [0]})
    frames = pd.DataFrame([{"scene": "s", "view": "v0.png", "source_view": "a.png", "blur": "renders", "size_by": "pixels", "target_px": 5.0, "blur_px": 5.0,
                            "motion_scale": 0.1, "registered": True, "reason": ""}], columns=POSE_BENCH_FRAMES_SCHEMA.names)
    bench = pd.DataFrame([{"scene": "s", "view": "v0.png", "blur": "renders", "start": "registered", "variant": v, "reference": "midpoint", "rotation_error_deg": 0.1,
                           "translation_error": 0.01, "translation_error_spacing": 0.02, "misalignment_px": 0.3, "seconds": 1.0, "blur_px": 5.0,
                           "device": "cpu", "backend": "torch"} for v in variants], columns=POSE_BENCH_ERRORS_SCHEMA.names)
    counts = frame_counts(frames, bench, settings)
    assert counts["per_variant"]["trajectory@5"] == 1 and counts["offset_start"] == {"spacing": 0.3, "deg": 0.4}
    assert frame_counts(frames, bench, BenchmarkSettings())["offset_start"] is None
    md = summary_markdown("s", summary_table(bench), "", counts, frames)
    assert "trajectory@30 1, trajectory@5 1" in md and "rotated by 0.4 deg and its centre moved by 0.3 mean camera spacings" in md


def test_the_ablation_overlay_changes_only_the_pose_benchmark():
    """config/pose_ablation.yaml laid over the shipped config: valid for the schema, and only pose_benchmark keys
    that the settings know (the workflow test reruns just that rule with it)."""
    import jsonschema

    from gsrealblur.config import stage_section

    base = yaml.safe_load((ROOT / "config/config.yaml").read_text())
    overlay = yaml.safe_load((ROOT / "config/pose_ablation.yaml").read_text())
    assert list(overlay) == ["pose_benchmark"]
    merged = {**base, "pose_benchmark": {**base["pose_benchmark"], **overlay["pose_benchmark"]}}
    jsonschema.validate(merged, yaml.safe_load((ROOT / "workflow/schemas/config.schema.yaml").read_text()))
    settings = BenchmarkSettings.from_config(stage_section(merged, "pose_benchmark"))
    assert (settings.views, settings.blurs_per_view, settings.samples) == (8, 3, 64)
    assert "trajectory@30" in settings.variants() and settings.initial_offset_deg == 0.4


def test_exact_scene_blur_is_the_demo_scene_seen_from_the_model_frames_pose_and_the_rule_reports_both(fast_build, tmp_path):
    """blur_source: both on the fast build: ``ExactBlur`` at a held-out sharp view's own pose (a path of one pose)
    ray casts the demo scene where that sharp frame was filmed (the similarity, the encoding and the undistortion
    right: it matches the frame the pipeline undistorted, against a frame seen from 2 degrees off), and the rule
    makes one frame of each source per path and reports both in its tables."""
    from conftest import copy_build, edit_config, run_snakemake
    from gsrealblur.analysis.pose_benchmark import ExactBlur
    from gsrealblur.capture.demo import DemoSettings
    from gsrealblur.config import scene_seed
    from gsrealblur.io import FRAMES_SCHEMA, GROUND_TRUTH_SCHEMA, SHARP_POSES_SCHEMA, read_image, read_table
    from gsrealblur.geometry import quat_to_rotmat

    work = copy_build(fast_build, tmp_path)
    scene = work / "results/scenes/demo"
    cfg = yaml.safe_load((work / "config/config.yaml").read_text())
    sharp = read_table(scene / "sharp_poses.parquet", SHARP_POSES_SCHEMA)
    exact = ExactBlur(read_table(work / "results/demo/demo/ground_truth.parquet", GROUND_TRUTH_SCHEMA), read_table(scene / "frames.parquet", FRAMES_SCHEMA),
                      sharp, scene / "sfm", {**cfg["demo"], "seed": scene_seed(cfg["demo"]["seed"], "demo")})
    view = sharp[sharp.registered & sharp.held_out].iloc[0]
    rot, t = quat_to_rotmat([view.qw, view.qx, view.qy, view.qz]), np.array([view.tx, view.ty, view.tz])
    filmed = read_image(scene / "sfm/undistorted/images" / view["name"])
    rng = np.random.default_rng(0)
    same, off = exact.frame([(rot, t)] * 4, rng), exact.frame([(so3_exp(np.radians([0.0, 2.0, 0.0])) @ rot, t)] * 4, rng)
    assert same.shape == filmed.shape and isinstance(exact.settings, DemoSettings)

    def psnr(a, b):
        return float(10 * np.log10(1.0 / np.mean((a - b) ** 2)))

    assert psnr(same, filmed) > 25.0 and psnr(same, filmed) > psnr(off, filmed) + 5.0, (psnr(same, filmed), psnr(off, filmed))
    edit_config(work, "pose_benchmark.blur_source", "both")
    run_snakemake(work, "results/scenes/demo/pose_benchmark/summary.md")
    frames = pd.read_parquet(scene / "pose_benchmark/frames.parquet")
    assert sorted(frames.blur) == ["exact", "renders"] and frames.view.str.endswith("_exact.png").sum() == 1
    md = (scene / "pose_benchmark/summary.md").read_text()
    assert "Frames made as blur from 3DGS renders" in md and "Frames made as exact-scene blur (the demo's ray caster" in md
    errors = pd.read_parquet(scene / "pose_benchmark/errors.parquet")
    assert set(errors.blur) <= {"renders", "exact"} and set(errors.blur) == set(frames[frames.registered].blur)
