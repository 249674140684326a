"""Benchmark: what each BPR term sees (issue 16's term diagnosis), on a built demo scene with ground truth.

For registered blurry frames of the demo (default 8, evenly spread), BPR's two terms (``bpr.objective``:
the appearance L1 at x1/4 and the kernel-centroid offset, each as configured in ``refine_bpr``) are
evaluated, without optimising:

* along the straight line, in BPR's own update (``R = exp(s w) R0``, ``T = T0 + s dT``), from the
  registered pose (s = 0) through the ground-truth mean exposure pose or mid-exposure pose (s = 1) to s = 2;
* along each of six pose directions through the mean exposure pose (rotation about the camera's x, y, z
  axes; camera-centre shifts along them), in steps that move the scene's Gaussians by 1 px on average,
  from -3 to +3 px.

Per term and direction: where its minimum lies (px from the truth, from a parabola through +-1.5 px), its
curvature (loss per px^2, and times its weight in ``L = (1 - alpha) app + alpha cen``: its share of the
combined loss's curvature), and whether it sees the direction at all. The ground truth is mapped into the
SfM frame by the similarity that aligns the sharp cameras (``analysis.pose_accuracy``). Writes
results/bench/bpr_terms.{json,md,png}.

    python bench/bench_bpr_terms.py                   # the demo build in results/ (snakemake --cores 2 first)
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from output import OUT_DIR, build_arguments, registered_frames, stage_settings, start_on_build, write_results  # noqa: E402

from gsrealblur.analysis.pose_accuracy import blurry_references_in_model  # noqa: E402
from gsrealblur.bpr.objective import FrameObjective  # noqa: E402
from gsrealblur.bpr.scene import Camera, FrozenScene  # noqa: E402
from gsrealblur.bpr.settings import BPRSettings  # noqa: E402
from gsrealblur.geometry import camera_center, image_displacement_px, quat_to_rotmat, so3_exp, so3_log  # noqa: E402
from gsrealblur.io import (CAMERAS_SCHEMA, FRAMES_SCHEMA, GROUND_TRUTH_SCHEMA, SHARP_POSES_SCHEMA, read_image_uint8,  # noqa: E402
                           read_table, uint8_to_float)

AXES = ("rx", "ry", "rz", "cx", "cy", "cz")
TERMS = ("appearance", "centroid")
LINE = np.linspace(-0.5, 2.0, 11)
SCAN = np.linspace(-3.0, 3.0, 13)


def displacement_px(points: np.ndarray, camera: Camera, a: tuple, b: tuple) -> float:
    """Mean image displacement (px) of ``points`` in front of pose ``a`` and inside its image, between poses a and b."""
    return image_displacement_px(points, a, b, camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height)


def axis_pose(mean: tuple, axis: int, x: float) -> tuple:
    """The mean pose moved by ``x`` along direction ``axis`` (rotation about / centre shift along the camera's axes)."""
    rot, t = mean
    centre = camera_center(rot, t)
    e = np.zeros(3)
    e[axis % 3] = x
    if axis < 3:
        r = so3_exp(e) @ rot
        return r, -r @ centre
    return rot, -rot @ (centre + rot.T @ e)


def terms_at(objective: FrameObjective, rot0: np.ndarray, t0: np.ndarray, pose: tuple) -> dict[str, float]:
    omega = torch.from_numpy(so3_log(pose[0] @ rot0.T)).float()
    with torch.no_grad():
        out = objective(omega, torch.from_numpy(pose[1] - t0).float())
    return {term: float(out[term]) for term in TERMS}


def parabola_min(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Minimum position and curvature (second-order coefficient) of a parabola fitted to (x, y); NaN if not convex."""
    a, b, _ = np.polyfit(x, y, 2)
    return (float(-b / (2 * a)) if a > 0 else float("nan")), float(a)


def main() -> None:
    ap = build_arguments(__doc__, frames=8)
    args = ap.parse_args()
    scene_dir, cfg = start_on_build(args)
    s = BPRSettings.from_config(stage_settings(cfg, "refine_bpr"))
    frames = read_table(scene_dir / "frames.parquet", FRAMES_SCHEMA)
    sharp = read_table(scene_dir / "sharp_poses.parquet", SHARP_POSES_SCHEMA)
    gt = read_table(Path("results") / "demo" / args.scene / "ground_truth.parquet", GROUND_TRUTH_SCHEMA)
    cam = read_table(scene_dir / "cameras.parquet", CAMERAS_SCHEMA).iloc[0]
    camera = Camera(int(cam.width), int(cam.height), float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy))
    scene = FrozenScene(scene_dir / "3dgs" / "scene.ply", camera, "torch", "cpu")
    points = scene.params["means"].double().numpy()
    reg = registered_frames(scene_dir, args.frames)
    refs = blurry_references_in_model(gt, frames, sharp, reg)
    t_start = time.perf_counter()
    per_frame = []
    for _, fr in reg.iterrows():
        i = int(fr["index"])
        rot0, t0 = quat_to_rotmat([fr.qw, fr.qx, fr.qy, fr.qz]), np.array([fr.tx, fr.ty, fr.tz])
        blurry = uint8_to_float(torch.from_numpy(read_image_uint8(fr.undistorted_path)))
        objective = FrameObjective(scene, blurry, torch.from_numpy(rot0).float(), torch.from_numpy(t0).float(), s)
        mean = refs[i]["mean"]
        rec = {"index": i, "start_px": {}, "lines": {}, "axes": {}}
        for ref in ("mean", "mid"):
            r_ref, t_ref = refs[i][ref]
            w = so3_log(r_ref @ rot0.T)
            rec["start_px"][ref] = displacement_px(points, camera, (rot0, t0), (r_ref, t_ref))
            rec["lines"][ref] = [{"s": float(a), **terms_at(objective, rot0, t0, (so3_exp(a * w) @ rot0, t0 + a * (t_ref - t0)))} for a in LINE]
        for axis, name in enumerate(AXES):
            step = 1e-3 / displacement_px(points, camera, mean, axis_pose(mean, axis, 1e-3))  # 1 px of mean displacement
            rec["axes"][name] = [{"px": float(x), **terms_at(objective, rot0, t0, axis_pose(mean, axis, x * step))} for x in SCAN]
        per_frame.append(rec)
        logging.info("frame %d: scanned (%d/%d, %.0f s)", i, len(per_frame), len(reg), time.perf_counter() - t_start)

    weights = {"appearance": 1 - s.alpha, "centroid": s.alpha}
    near = np.abs(SCAN) <= 1.5
    table = {}
    for term in TERMS:
        for name in AXES:
            fits = [parabola_min(SCAN[near], np.array([p[term] for p in rec["axes"][name]])[near]) for rec in per_frame]
            mins, curv = np.array([f[0] for f in fits]), np.array([f[1] for f in fits])
            table[(term, name)] = {"argmin_px_median": float(np.nanmedian(mins)), "argmin_px_abs_median": float(np.nanmedian(np.abs(mins))),
                                   "convex_frames": int(np.isfinite(mins).sum()), "curvature_median": float(np.median(curv)),
                                   "weighted_curvature_median": float(np.median(curv) * weights[term])}
    line_min = {}
    for ref in ("mean", "mid"):
        for term in TERMS:
            line_min[(ref, term)] = [float(LINE[int(np.argmin([p[term] for p in rec["lines"][ref]]))]) for rec in per_frame]
    header = ["term", "direction", "minimum at (px from the mean pose, median)", "abs. median (px)", "convex in (frames)", "curvature (loss / px^2)",
              f"x weight (alpha {s.alpha:g})", "share of the combined curvature"]
    rows = []
    for term in TERMS:
        for name in AXES:
            e = table[(term, name)]
            total = sum(table[(t, name)]["weighted_curvature_median"] for t in TERMS)
            rows.append(f"| {term} | {name} | {e['argmin_px_median']:+.2f} | {e['argmin_px_abs_median']:.2f} | {e['convex_frames']}/{len(per_frame)} | "
                        f"{e['curvature_median']:.3f} | {e['weighted_curvature_median']:.3f} | {e['weighted_curvature_median'] / total:.0%} |")
    notes = [f"Scene {args.scene}, {len(per_frame)} registered blurry frames, refine_bpr as configured in {Path(args.config).name}; {time.perf_counter() - t_start:.0f} s on the CPU, "
             f"{args.threads} threads. rx, ry, rz: rotation about the camera's x (right), y (down), z (forward) axes; cx, cy, cz: camera-centre shifts along them; "
             "1 px = the step that moves the scene's Gaussians 1 px on average.",
             "Along the line from the registered pose (s = 0) to the truth (s = 1): the s of each term's minimum, per frame (grid step 0.25): "
             + "; ".join(f"{ref}/{term}: median {np.median(v):.2f} [{', '.join(f'{x:.2f}' for x in v)}]" for (ref, term), v in line_min.items()) + ".",
             "Start misalignment (px) against the mean / mid pose: " + ", ".join(f"{r['start_px']['mean']:.2f}/{r['start_px']['mid']:.2f}" for r in per_frame) + "."]
    plot(per_frame, table, OUT_DIR / "bpr_terms.png", s.alpha)
    result = {"scene": args.scene, "settings": {"alpha": s.alpha, "downsample": s.downsample, "kernel_render_scale": s.kernel_render_scale},
              "table": [{"term": t, "direction": a, **v} for (t, a), v in table.items()], "line_minimum_s": {f"{r}/{t}": v for (r, t), v in line_min.items()},
              "frames": per_frame}
    write_results("bpr_terms", result, header, rows, notes)


def plot(per_frame: list[dict], table: dict, path: Path, alpha: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 4, figsize=(17, 7.5))
    for row, term in enumerate(TERMS):
        for col, ref in enumerate(("mean", "mid")):
            ax = axes[row, col]
            for rec in per_frame:
                v = np.array([p[term] for p in rec["lines"][ref]])
                ax.plot(LINE, v - v.min(), alpha=0.7, label=f"frame {rec['index']}")
            ax.axvline(0, color="grey", ls=":")
            ax.axvline(1, color="k", ls="--")
            ax.set_title(f"{term} along registered (0) -> {ref} truth (1)")
            ax.set_xlabel("s")
            ax.set_ylabel(f"{term} - its minimum")
        for col, group in enumerate((AXES[:3], AXES[3:])):
            ax = axes[row, 2 + col]
            for name in group:
                v = np.median([np.array([p[term] for p in rec["axes"][name]]) for rec in per_frame], axis=0)
                ax.plot(SCAN, v - v.min(), marker="o", ms=3, label=f"{name} (min {table[(term, name)]['argmin_px_median']:+.2f} px)")
            ax.axvline(0, color="k", ls="--")
            ax.set_title(f"{term} around the mean pose (median of frames)")
            ax.set_xlabel("offset (px of mean displacement)")
            ax.legend(fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"BPR's terms on the demo (alpha {alpha:g}): appearance sees all six directions, the kernel centroid only the image shift (not rz, cz)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    main()
