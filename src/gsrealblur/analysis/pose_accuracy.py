"""Accuracy of the SfM poses against a capture's ground truth (the demo has it).

The SfM frame is aligned to the ground-truth frame with a similarity fitted on the *sharp* cameras
(rotation from their orientations, scale and translation from their centres, see
:func:`gsrealblur.geometry.align_trajectory`); the blurry frames' initial poses are then compared, in that
same alignment, with their mid-exposure ground-truth poses. Translation errors are given in units of
the mean spacing between consecutive ground-truth sharp cameras, and in scene units.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..geometry import align_trajectory, camera_centers, mean_pose, mean_spacing, quat_to_rotmat, rotation_error_deg, umeyama
from ..io import POSE_ERRORS_SCHEMA


def _poses(table: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    rots = quat_to_rotmat(table[["qw", "qx", "qy", "qz"]].to_numpy())
    centres = camera_centers(rots, table[["tx", "ty", "tz"]].to_numpy())
    return rots, centres


def _gt_for(role: str, table: pd.DataFrame, frames: pd.DataFrame, gt: pd.DataFrame) -> pd.DataFrame:
    """Ground-truth rows matching ``table`` rows (by the frame's source index in the video)."""
    src = frames[frames.role == role].set_index("index").source_index
    g = gt[gt.role == role].set_index("index")
    return g.loc[src.loc[table["index"]].to_numpy()].reset_index()


def _summary(errors: pd.DataFrame) -> dict:
    if errors.empty:
        return {"count": 0}
    return {
        "count": int(len(errors)),
        "rotation_deg_median": float(errors.rotation_error_deg.median()),
        "rotation_deg_mean": float(errors.rotation_error_deg.mean()),
        "rotation_deg_max": float(errors.rotation_error_deg.max()),
        "translation_spacing_median": float(errors.translation_error_spacing.median()),
        "translation_spacing_mean": float(errors.translation_error_spacing.mean()),
        "translation_spacing_max": float(errors.translation_error_spacing.max()),
        "translation_median": float(errors.translation_error.median()),
    }


def pose_accuracy(gt: pd.DataFrame, frames: pd.DataFrame, sharp_poses: pd.DataFrame, blurry_poses: pd.DataFrame | None = None) -> tuple[dict, pd.DataFrame]:
    """Metrics dict and per-frame errors of sharp (and blurry initial) poses against ground truth."""
    sharp_ok = sharp_poses[sharp_poses.registered].reset_index(drop=True)
    if len(sharp_ok) < 3:
        raise ValueError("need >= 3 registered sharp frames to align to ground truth")
    rots, centres = _poses(sharp_ok)
    gt_sharp = _gt_for("sharp", sharp_ok, frames, gt)
    rots_gt, centres_gt = _poses(gt_sharp)
    sim = align_trajectory(centres, centres_gt, rots, rots_gt)
    all_gt_sharp = gt[gt.role == "sharp"].sort_values("index")
    spacing = mean_spacing(_poses(all_gt_sharp)[1])

    def errors(role: str, est: pd.DataFrame, gt_rows: pd.DataFrame) -> pd.DataFrame:
        r_est, c_est = _poses(est)
        r_gt, c_gt = _poses(gt_rows)
        rows = []
        for i, (re, ce, rg, cg) in enumerate(zip(r_est, c_est, r_gt, c_gt)):
            rot_b = re @ sim.rotation.T
            dist = float(np.linalg.norm(sim.apply(ce[None])[0] - cg))
            rows.append({"role": role, "index": int(est["index"].iloc[i]), "rotation_error_deg": rotation_error_deg(rot_b, rg),
                         "translation_error": dist, "translation_error_spacing": dist / spacing})
        return pd.DataFrame(rows)

    per_frame = [errors("sharp", sharp_ok, gt_sharp)]
    metrics = {
        "alignment": {"scale": sim.scale, "method": "rotation from sharp-camera orientations, scale+translation from centres"},
        "mean_sharp_spacing": spacing,
        "sharp": {"registered": int(len(sharp_ok)), "total": int(len(sharp_poses)), **_summary(per_frame[0])},
    }
    # For reference: the centre-only Umeyama fit, whose rotation is ill-conditioned on a near-straight path.
    ume = umeyama(centres, centres_gt)
    metrics["sharp"]["rotation_deg_median_umeyama_centres"] = float(np.median([rotation_error_deg(r @ ume.rotation.T, g) for r, g in zip(rots, rots_gt)]))
    if blurry_poses is not None:
        ok = blurry_poses[blurry_poses.status == "registered"].reset_index(drop=True)
        blurry_err = errors("blurry", ok, _gt_for("blurry", ok, frames, gt)) if len(ok) else pd.DataFrame(columns=POSE_ERRORS_SCHEMA.names)
        per_frame.append(blurry_err)
        metrics["blurry_initial"] = {"registered": int(len(ok)), "total": int(len(blurry_poses)), "share": len(ok) / max(1, len(blurry_poses)), **_summary(blurry_err)}
    return metrics, pd.concat(per_frame, ignore_index=True)


def metrics_markdown(scene: str, metrics: dict) -> str:
    """A short Markdown table of the metrics."""
    lines = [f"# Pose accuracy: {scene}", "", "| frames | registered | rot. median (deg) | rot. max (deg) | transl. median (spacings) | transl. max (spacings) |", "|---|---|---|---|---|---|"]
    for key, label in (("sharp", "sharp (SfM)"), ("blurry_initial", "blurry (initial)")):
        m = metrics.get(key)
        if not m or not m.get("count"):
            continue
        lines.append(f"| {label} | {m['registered']}/{m['total']} | {m['rotation_deg_median']:.3f} | {m['rotation_deg_max']:.3f} | {m['translation_spacing_median']:.3f} | {m['translation_spacing_max']:.3f} |")
    lines += ["", f"Mean spacing of consecutive sharp cameras: {metrics['mean_sharp_spacing']:.4f} scene units. Alignment: {metrics['alignment']['method']}."]
    return "\n".join(lines) + "\n"


def with_mean_exposure_poses(gt: pd.DataFrame) -> pd.DataFrame:
    """Ground truth with every blurry frame's pose replaced by the mean pose of its exposure trajectory
    (chordal mean rotation, mean camera centre): the pose a blur kernel's centroid points to."""
    from ..geometry import rotmat_to_quat

    out = gt.copy()
    for i, row in out[out.role == "blurry"].iterrows():
        traj = np.array([list(p) for p in row.trajectory])
        rots = quat_to_rotmat(traj[:, :4])
        rot, t = mean_pose(rots, traj[:, 4:])
        q = rotmat_to_quat(rot)
        out.loc[i, ["qw", "qx", "qy", "qz", "tx", "ty", "tz"]] = [*q, *t]
    return out


def refinement_accuracy(gt: pd.DataFrame, frames: pd.DataFrame, sharp_poses: pd.DataFrame, initial: pd.DataFrame, refined: pd.DataFrame) -> dict:
    """Errors of the same blurry frames before and after BPR (frames refined without flags only)."""
    ok = refined[refined.status == "refined"]
    keep = set(ok["index"])
    before = initial[initial["index"].isin(keep)]
    after = ok.assign(status="registered")
    out = {"frames": len(keep), "flagged": int((refined.status == "flagged").sum())}
    for ref, table in (("midpoint", gt), ("mean", with_mean_exposure_poses(gt))):
        m_before, _ = pose_accuracy(table, frames, sharp_poses, before)
        m_after, _ = pose_accuracy(table, frames, sharp_poses, after)
        entry = {"initial": m_before["blurry_initial"], "refined": m_after["blurry_initial"]}
        for key in ("rotation_deg_median", "translation_spacing_median", "rotation_deg_mean", "translation_spacing_mean"):
            a, b = entry["initial"].get(key), entry["refined"].get(key)
            entry[f"reduction_{key}"] = (1 - b / a) if a else float("nan")
        out[ref] = entry
    return out


def refinement_markdown(scene: str, m: dict) -> str:
    lines = [f"# BPR accuracy against ground truth: {scene}", "", f"{m['frames']} refined frames ({m['flagged']} flagged frames excluded).", "",
             "| reference | poses | rot. median (deg) | rot. mean (deg) | transl. median (spacings) | transl. mean (spacings) |", "|---|---|---|---|---|---|"]
    for ref, label in (("midpoint", "mid-exposure pose (t = 0.5)"), ("mean", "mean exposure pose")):
        for key in ("initial", "refined"):
            r = m[ref][key]
            lines.append(f"| {label} | {key} | {r['rotation_deg_median']:.3f} | {r['rotation_deg_mean']:.3f} | {r['translation_spacing_median']:.3f} | {r['translation_spacing_mean']:.3f} |")
    return "\n".join(lines) + "\n"


def model_to_truth(gt: pd.DataFrame, frames: pd.DataFrame, sharp_poses: pd.DataFrame):
    """The similarity (``geometry.align.Sim3``) from the SfM model's frame to the ground truth's that aligns the
    registered sharp cameras to their true poses (as :func:`pose_accuracy`)."""
    sharp_ok = sharp_poses[sharp_poses.registered].reset_index(drop=True)
    rots, centres = _poses(sharp_ok)
    rots_gt, centres_gt = _poses(_gt_for("sharp", sharp_ok, frames, gt))
    return align_trajectory(centres, centres_gt, rots, rots_gt)


def blurry_references_in_model(gt: pd.DataFrame, frames: pd.DataFrame, sharp_poses: pd.DataFrame, blurry_poses: pd.DataFrame) -> dict[int, dict]:
    """Ground-truth poses of the ``blurry_poses`` frames (by ``index``) in the SfM model's frame: the
    similarity that aligns the registered sharp cameras to their ground truth (as :func:`pose_accuracy`),
    inverted. Per frame: ``{"mid": (R, t), "mean": (R, t)}``, world-to-camera (the mean: the exposure's mean pose)."""
    sim = model_to_truth(gt, frames, sharp_poses)
    rows = blurry_poses.reset_index(drop=True)
    out: dict[int, dict] = {int(i): {} for i in rows["index"]}
    for name, table in (("mid", gt), ("mean", with_mean_exposure_poses(gt))):
        rot_gt, centre_gt = _poses(_gt_for("blurry", rows, frames, table))
        for i, r, c in zip(rows["index"], rot_gt, centre_gt):
            rot = r @ sim.rotation  # x_gt = s Ra x_model + ta  =>  camera rotation Rg Ra, centre Ra^T (c_gt - ta) / s
            centre = sim.rotation.T @ (c - sim.translation) / sim.scale
            out[int(i)][name] = (rot, -rot @ centre)
    return out
