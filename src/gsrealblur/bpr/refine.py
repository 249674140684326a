"""Pose refinement of one scene's blurry frames inside its frozen 3DGS model: the exposure-trajectory model
(``model: trajectory``, the default: ``bpr.trajectory``, fitted by ``bpr.levenberg``) or the paper's
Blur-aware Pose Refinement (``model: bpr``, below), one table for both.

For each registered blurry frame with initial world-to-camera pose (R0, T0), optimise omega, dT with
``R = exp(omega) R0`` and ``T = T0 + dT`` (the paper's update) to minimise

    L = (1 - alpha) |S_4 - B_4|_1 + alpha |c - c0|_2

S is the render at the pose mapped by a per-frame colour model onto the blurry frame's exposure and white
balance (``colour_model``, gsrealblur.photometric: refitted in closed form on the low-passed pair at every
iteration, no gradient through the fit; also applied before the kernel estimate), B the (undistorted) blurry frame, _4 an area downsampling by 4, c the
intensity centroid of the blur kernel estimated between S and B (``bpr.kernel``) and c0 the kernel
window's centre, in full-resolution pixels. Either term can be switched off (the ablation). Renders are
made once per iteration at full resolution and area-downsampled for each term (x1/4 for the appearance
term, x``kernel_render_scale`` for the kernel). Splatting directly at 1/4 resolution is cheaper but not
equivalent: front-to-back compositing of many sub-pixel Gaussians per coarse pixel (plus the 0.3 px
low-pass) shifts colours towards the front-most Gaussians, so the loss is not zero at the true pose and
the optimum moves (measured: 2.3 px off on a synthetic plane with a sharp target, against 0.2 px for
full-resolution rendering); ``appearance_render_scale: 0.25`` keeps that option for speed. Adam with an exponential learning-rate decay; the best pose seen is kept;
NaN/Inf or a loss that grows past ``divergence_factor`` x the initial one stops the frame and flags it;
frames whose render covers less than ``min_coverage`` of the image are flagged and not refined.

Device: the frozen Gaussians, the blurry frame (read as uint8, made float on the device), the pose
parameters and every render live on ``device`` (auto = CUDA when available); the rasterizer is gsplat on
CUDA when it imports, else the project's (``backend``). The refined table records both per frame.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from ..geometry import camera_centers, quat_to_rotmat, rotation_error_deg, rotmat_to_quat
from ..geometry.align import scene_scale as scale_of_centres
from ..io import NAN_POSE, POSE_COLUMNS, POSES_REFINED_SCHEMA, read_image_uint8, uint8_to_float, write_table
from ..photometric import gains
from ..tensors import describe_device, pick_backend, pick_device, set_torch_threads
from .kernel import kernel_stats
from .objective import FrameObjective, kernel_at
from .optimise import refine_frame
from .progress import load_progress, progress_digest, save_progress
from .scene import Camera, FrozenScene
from .settings import BPRSettings
from .trajectory import TrajectoryObjective, refine_path

log = logging.getLogger(__name__)


def refine_scene(scene: str, poses_initial: pd.DataFrame, cameras: pd.DataFrame, ply: str | Path, gate: dict, scene_scale: float, settings: BPRSettings,
                 out_path: str | Path, render_hook=None, progress_path: str | Path | None = None, num_threads: int = 1) -> pd.DataFrame:
    """Refine every registered blurry frame; write poses_refined.parquet (every frame, with status/flags).

    ``progress_path``: refined rows are saved there after every frame (with a digest of the inputs and
    settings); a killed run that is started again skips the frames already done and gives the same table.
    ``render_hook(index, objective)`` may wrap a frame's objective (a test hook to poison renders); the wrapper
    must offer the objective's interface (``FrameObjective`` or, with ``model: trajectory``, ``TrajectoryObjective``).
    ``num_threads``: torch's CPU threads (the job's granted threads)."""
    set_torch_threads(num_threads)
    device = pick_device(settings.device, "refine_bpr.device")
    backend = pick_backend(settings.backend, device, "refine_bpr.backend")
    log.info("scene %s: BPR on %s, rasterizer %s, %d torch threads", scene, describe_device(device), backend, torch.get_num_threads())
    progress_path = Path(progress_path) if progress_path is not None else None
    digest = progress_digest(poses_initial, cameras, ply, gate, scene_scale, settings, f"{device.type}-{backend}") if progress_path is not None else ""
    previous = load_progress(progress_path, digest)
    if previous:
        log.info("scene %s: resuming BPR, %d frames already refined (%s)", scene, len(previous), progress_path)
    cam = cameras.iloc[0]
    camera = Camera(int(cam.width), int(cam.height), float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy))
    frozen = FrozenScene(ply, camera, backend, device) if gate.get("passed") else None
    rows = []
    t_scene = time.perf_counter()
    todo = poses_initial.sort_values("index")
    n_reg = int((todo.status == "registered").sum())
    done = 0
    for _, fr in todo.iterrows():
        q0 = np.array([fr.qw, fr.qx, fr.qy, fr.qz])
        t0 = np.array([fr.tx, fr.ty, fr.tz])
        row = {"scene": scene, "index": int(fr["index"]), "name": fr["name"], **{f"{k}_init": v for k, v in zip(POSE_COLUMNS, [*q0, *t0])},
               "delta_rotation_deg": float("nan"), "delta_translation": float("nan"), "loss_initial": float("nan"), "loss_final": float("nan"),
               "centroid_offset_initial_px": float("nan"), "centroid_offset_final_px": float("nan"), "coverage": float("nan"), "iterations": 0,
               "seconds": 0.0, "kernel_magnitude_px": float("nan"), "kernel_orientation_deg": float("nan"), "readout_ms": float("nan"), "loss_trace": [],
               "device": "", "backend": ""}
        if fr.status != "registered":
            rows.append({**row, "status": "skipped", "flags": "not_registered", **NAN_POSE})
            continue
        if frozen is None:
            rows.append({**row, "status": "skipped", "flags": "scene_gate_failed", **dict(zip(POSE_COLUMNS, [*q0, *t0]))})
            continue
        if int(fr["index"]) in previous:
            rows.append(previous[int(fr["index"])])
            done += 1
            continue
        t_frame = time.perf_counter()
        blurry = uint8_to_float(torch.from_numpy(read_image_uint8(fr.undistorted_path)).to(device))
        rot0 = torch.from_numpy(quat_to_rotmat(q0)).float()
        if settings.model == "trajectory":
            objective = TrajectoryObjective(frozen, blurry, rot0, torch.from_numpy(t0).float(), settings)
            estimates_readout = objective.estimates_readout
            if render_hook is not None:
                objective = render_hook(int(fr["index"]), objective)
            res = refine_path(objective, settings, scene_scale)
            rot, t = res["mean_pose"]  # the target is rendered at the path's mean pose
            # the kernel between the render and the frame at the initial (the start path's) and the final pose: the
            # same centroid offset and blur statistics as BPR records (score and filter read them)
            final = kernel_at(frozen, blurry, torch.from_numpy(rot).float(), torch.from_numpy(t).float(), settings)
            res.update(centroid_initial=res["kernel_initial"]["centroid"], centroid_final=final["centroid"], kernel=final["kernel"])
            stats = kernel_stats(final["kernel"])
            row["readout_ms"] = float(res["readout_ms"])
            readout = f", read-out {res['readout_ms']:.1f} ms (fitted in {list(settings.rolling_shutter_range_ms)})" if estimates_readout else ""
            log.info("frame %s: exposure path %.1f px long%s, %s fit stopped: %s", fr["name"], res["length_px"], readout, settings.trajectory_solver, res["stop"])
        else:
            objective = FrameObjective(frozen, blurry, rot0, torch.from_numpy(t0).float(), settings)
            if render_hook is not None:
                objective = render_hook(int(fr["index"]), objective)
            res = refine_frame(objective, settings, scene_scale)
            rot, t = objective.pose(res["omega"], res["dt"])
            rot, t = rot.detach().cpu().double().numpy(), t.detach().cpu().double().numpy()
            stats = kernel_stats(res["kernel"]) if res.get("kernel") is not None else {}
        q = rotmat_to_quat(rot)
        flags = res["flags"]
        row.update(status="flagged" if flags else "refined", flags=" ".join(flags), qw=q[0], qx=q[1], qy=q[2], qz=q[3], tx=t[0], ty=t[1], tz=t[2],
                   delta_rotation_deg=rotation_error_deg(quat_to_rotmat(q), quat_to_rotmat(q0)), delta_translation=float(np.linalg.norm(t - t0)),
                   loss_initial=res["loss_initial"], loss_final=res["loss_final"], centroid_offset_initial_px=res["centroid_initial"],
                   centroid_offset_final_px=res["centroid_final"], coverage=res["coverage"], iterations=res["iterations"],
                   seconds=time.perf_counter() - t_frame, kernel_magnitude_px=stats.get("magnitude_px", float("nan")),
                   kernel_orientation_deg=stats.get("orientation_deg", float("nan")), loss_trace=res["trace"],
                   device=describe_device(device), backend=backend)
        rows.append(row)
        done += 1
        if progress_path is not None:
            save_progress(progress_path, [r for r in rows if r["status"] != "skipped"], digest)
        colour = "" if res.get("colour") is None or settings.colour_model == "none" else " colour gains " + "/".join(f"{g:.3f}" for g in gains(res["colour"])) + ","
        log.info("frame %s: %s loss %.4f -> %.4f, centroid %.2f -> %.2f px, dR %.3f deg,%s %d it, %.1f s (%d/%d)", fr["name"], row["status"] + (f" [{row['flags']}]" if flags else ""),
                 row["loss_initial"], row["loss_final"], row["centroid_offset_initial_px"], row["centroid_offset_final_px"], row["delta_rotation_deg"], colour, row["iterations"], row["seconds"], done, n_reg)
    table = write_table(pd.DataFrame(rows), out_path, POSES_REFINED_SCHEMA)
    if progress_path is not None:
        progress_path.unlink(missing_ok=True)
    secs = table.loc[table.status != "skipped", "seconds"]
    log.info("scene %s: %d refined, %d flagged, %d skipped in %.0f s (%.1f s per frame)", scene, (table.status == "refined").sum(), (table.status == "flagged").sum(),
             (table.status == "skipped").sum(), time.perf_counter() - t_scene, secs.mean() if len(secs) else 0.0)
    return table


def scene_scale_from_poses(sharp_poses: pd.DataFrame) -> float:
    """The 3DGS scene scale (``geometry.align.scene_scale``) of a scene's training views: its registered
    sharp frames that are not held out, as ``splat.trainer`` computes it."""
    ok = sharp_poses[sharp_poses.registered & ~sharp_poses.held_out]
    rots = quat_to_rotmat(ok[["qw", "qx", "qy", "qz"]].to_numpy())
    return scale_of_centres(camera_centers(rots, ok[["tx", "ty", "tz"]].to_numpy()))
