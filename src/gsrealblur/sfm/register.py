"""Register blurry frames into the fixed sharp model (estimate_pose, ``mode: register``; ``mode: joint`` is
in :mod:`gsrealblur.sfm.joint`).

The sharp model is only read: its poses, camera and 3D points never change. For each blurry frame:
SIFT keypoints (same shared camera), 2D-3D matches against the descriptors of the 3D points' observations
in the sharp frames that see the most of this frame (retrieval by nearest-descriptor votes over all sharp
observations), a ratio test against the nearest *other* 3D point, then LO-RANSAC absolute pose with
non-linear refinement (intrinsics fixed). Registered frames are undistorted to the model's PINHOLE
camera for the later stages.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pycolmap

from ..capture.frames import unreadable_frames
from ..io import NAN_POSE, POSES_INITIAL_SCHEMA, atomic_dir, atomic_path, write_table
from ..shards import check_registered_share
from ..tensors import set_torch_threads
from .joint import localise_joint
from .matching import ObservationBank, RegisterSettings, _normalised, match_to_model
from .model import pose_of
from .reconstruct import SfMSettings, extract_sift

log = logging.getLogger(__name__)


def register_frames(image_dir: Path, names: list[str], rec: pycolmap.Reconstruction, bank: ObservationBank, camera: pycolmap.Camera,
                    settings: RegisterSettings, work_dir: Path, num_threads: int = 2) -> list[dict]:
    """Register images ``names`` (in ``image_dir``, taken with ``camera``) against the fixed model.

    Returns one dict per image: status, reason, match statistics and, when registered, the pose columns
    and ``cam_from_world`` (a pycolmap Rigid3d). The model is only read."""
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = settings.max_error_px
    est.ransac.random_seed = settings.seed
    est.ransac.min_inlier_ratio = 0.05
    refine = pycolmap.AbsolutePoseRefinementOptions()
    refine.refine_focal_length = False
    refine.refine_extra_params = False
    query_db = work_dir / ".query_features.db"
    query_db.unlink(missing_ok=True)
    feat = SfMSettings(camera_model=camera.model_name, max_num_features=settings.max_num_features)
    extract_sift(query_db, image_dir, names, feat, camera_params=camera.params_to_string(), num_threads=num_threads)  # read back by name
    db = pycolmap.Database.open(str(query_db))
    rows = []
    try:
        for name in names:
            row = {"name": name, "num_keypoints": 0, "num_matches": 0, "num_inliers": 0, "inlier_ratio": 0.0,
                   "reprojection_error": float("nan"), "retrieved": "", "cam_from_world": None}
            reason = ""
            image = db.read_image_with_name(name)
            kps = np.asarray(db.read_keypoints(image.image_id))
            row["num_keypoints"] = len(kps)
            pose = None
            if len(kps) < settings.min_inliers:
                reason = f"too few features ({len(kps)}): frame too blurry or textureless"
            else:
                desc = _normalised(np.asarray(db.read_descriptors(image.image_id).data))
                q_idx, pids, retrieved = match_to_model(desc, bank, settings)
                row["retrieved"] = " ".join(bank.names[i] for i in retrieved)
                row["num_matches"] = len(q_idx)
                if len(q_idx) < settings.min_inliers:
                    reason = f"too few 2D-3D matches ({len(q_idx)} < {settings.min_inliers}): frame does not look like the sharp capture"
                else:
                    pts2d = kps[q_idx, :2].astype(np.float64)
                    pts3d = np.stack([bank.xyz[p] for p in pids]).astype(np.float64)
                    result = pycolmap.estimate_and_refine_absolute_pose(pts2d, pts3d, camera, est, refine)
                    if result is None:
                        reason = "absolute pose RANSAC found no pose"
                    else:
                        mask = np.asarray(result["inlier_mask"], dtype=bool)
                        n_in = int(mask.sum())
                        ratio = n_in / len(q_idx)
                        mat = np.asarray(result["cam_from_world"].matrix())
                        cam_pts = pts3d[mask] @ mat[:, :3].T + mat[:, 3]
                        proj = np.asarray(camera.img_from_cam(cam_pts))
                        err = float(np.linalg.norm(proj - pts2d[mask], axis=1).mean())
                        row.update(num_inliers=n_in, inlier_ratio=ratio, reprojection_error=err)
                        if n_in < settings.min_inliers:
                            reason = f"too few pose inliers ({n_in} < {settings.min_inliers})"
                        elif ratio < settings.min_inlier_ratio:
                            reason = f"inlier ratio {ratio:.2f} < {settings.min_inlier_ratio}: ambiguous matches"
                        else:
                            pose = result["cam_from_world"]
            if pose is None:
                row.update(status="failed", reason=reason, **NAN_POSE)
            else:
                row.update(status="registered", reason="", cam_from_world=pose, **pose_of(pose))
            rows.append(row)
            log.info("frame %s: %s %s (%d matches, %d inliers)", name, row["status"], reason, row["num_matches"], row["num_inliers"])
    finally:
        db.close()
        query_db.unlink(missing_ok=True)
    return rows


def estimate_scene_poses(
    scene: str, frames: pd.DataFrame, sfm_dir: str | Path, poses_path: str | Path, undistorted_dir: str | Path, settings: RegisterSettings,
    check_share: bool = True, num_threads: int = 2, summary_path: str | Path | None = None,
) -> pd.DataFrame:
    """Place every blurry frame of ``frames`` in the model in ``sfm_dir``; write poses_initial.parquet.

    ``settings.mode``: ``register`` (2D-3D registration into the fixed model) or ``joint`` (one GLOMAP model
    of the sharp and blurry frames, Sim(3)-aligned to the sharp model by the shared sharp frames, see
    :mod:`gsrealblur.sfm.joint`; needs the sharp rows of ``frames``). Either way the sharp model is only
    read and every blurry frame gets a row. ``summary_path``: also write a JSON summary (mode, counts,
    seconds; joint: the mapper and the Sim(3) residual of the shared sharp frames).
    ``check_share=False`` leaves the scene-level ``min_registered_share`` check to the caller (a frame
    shard holds only part of the scene; the shards' merge checks the whole). ``num_threads``: COLMAP's and
    torch's threads (the job's granted threads)."""
    if settings.mode not in ("register", "joint"):
        raise ValueError(f"estimate_pose.mode must be register or joint, not {settings.mode!r}")
    set_torch_threads(num_threads)
    log.info("scene %s: COLMAP threads: %d", scene, num_threads)
    sfm_dir, undistorted_dir = Path(sfm_dir), Path(undistorted_dir)
    rec = pycolmap.Reconstruction(str(sfm_dir / "sparse"))
    (cam_id, camera), = rec.cameras.items()
    blurry = frames[frames.role == "blurry"].sort_values("index")
    unreadable = set(unreadable_frames(blurry.path))
    readable = blurry[~blurry.path.astype(str).isin(unreadable)]
    names = [Path(p).name for p in readable.path]
    t0 = time.perf_counter()
    bank = ObservationBank.build(rec, sfm_dir / "database.db") if len(readable) else None
    undistort_opts = pycolmap.UndistortCameraOptions()
    rows = []
    for _, frame in blurry[blurry.path.astype(str).isin(unreadable)].iterrows():
        log.warning("frame %s: not a readable image; recorded as failed", frame.path)
        rows.append({"scene": scene, "index": int(frame["index"]), "name": Path(frame.path).name, "status": "failed",
                     "reason": "frame file unreadable (corrupt or truncated image): extract the scene again",
                     "num_keypoints": 0, "num_matches": 0, "num_inliers": 0, "inlier_ratio": 0.0, "reprojection_error": float("nan"),
                     **NAN_POSE, "retrieved": "", "undistorted_path": ""})
    summary = {"scene": scene, "mode": settings.mode}
    with atomic_dir(undistorted_dir) as out_dir:
        if not len(readable):
            results = []
        elif settings.mode == "joint":
            results, summary["joint"] = localise_joint(scene, frames[frames.role == "sharp"], readable, rec, sfm_dir / "database.db", bank, settings, out_dir, num_threads)
        else:
            results = register_frames(Path(readable.path.iloc[0]).parent, names, rec, bank, camera, settings, out_dir, num_threads)
        for (_, frame), res in zip(readable.iterrows(), results):
            pose = res.pop("cam_from_world")
            row = {"scene": scene, "index": int(frame["index"]), **res, "undistorted_path": ""}
            if pose is not None:
                bitmap = pycolmap.Bitmap.read(str(frame.path), True)
                und, _ = pycolmap.undistort_image(undistort_opts, bitmap, camera)
                und.write(str(out_dir / res["name"]))
                row["undistorted_path"] = str(undistorted_dir / res["name"])
            rows.append(row)
        table = pd.DataFrame(rows, columns=[f.name for f in POSES_INITIAL_SCHEMA]).sort_values("index", kind="stable").reset_index(drop=True)
        if check_share:
            check_registered_share(scene, table, settings.min_registered_share)
    table = write_table(table, poses_path, POSES_INITIAL_SCHEMA)
    n_ok = int((table.status == "registered").sum())
    seconds = time.perf_counter() - t0
    log.info("scene %s: %d/%d blurry frames registered (%s mode) in %.1f s", scene, n_ok, len(table), settings.mode, seconds)
    if summary_path is not None:
        summary.update(blurry_frames=int(len(table)), registered=n_ok, share=n_ok / max(1, len(table)), seconds=seconds,
                       reasons={str(k): int(v) for k, v in table.loc[table.status != "registered", "reason"].value_counts().items()})
        with atomic_path(summary_path) as tmp:
            tmp.write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return table
