"""Reconstruct the sharp frames: SIFT, video-aware matching, GLOMAP (incremental as fallback), keep the
largest connected model, undistort to PINHOLE.

Outputs in ``sfm_dir``: ``database.db``, ``sparse/`` (binary COLMAP model, the estimated camera),
``undistorted/images`` + ``undistorted/sparse`` (PINHOLE camera, for 3DGS), ``summary.json``; plus the
tables ``cameras.parquet`` and ``sharp_poses.parquet``.

Same frames and settings, same model, to the bit, on any number of threads (measured on the small demo:
three runs at 1 and at 2 threads give one cameras table and one pose table). Two COLMAP stages are not
deterministic on several threads, and run on one:

- SIFT extraction writes each image to the database when its thread finishes, so image ids (and GLOMAP,
  which follows them) would follow thread timing; on one thread the ids follow the frame names (images are
  added in name order). Image ids in name order also make every loop over ``reg_image_ids()`` a loop in
  name order.
- The mappers (GLOMAP's global positioning and bundle adjustment, incremental mapping) sum in thread
  order; on one thread their result is fixed (on two the focal length wandered by 0.8% between runs).

- Feature matching: on two threads the raw matches of a pair now and then came out short (2 of 276 pairs of
  the fast test build held 44 and 46 matches instead of 84 and 53, a subset, in one build of many, under
  load), which moved the focal length by 0.2% and every pose after it; on one thread they are fixed.

Undistortion keeps the job's threads (each image on its own). Every RANSAC and mapper seed is
``reconstruct.seed``.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import pandas as pd
import pycolmap

from ..capture.frames import check_frames_readable
from ..config import settings_from_config
from ..io import CAMERAS_SCHEMA, NAN_POSE, SHARP_POSES_SCHEMA, atomic_dir, write_table
from .model import cam_from_world, image_reprojection_errors, pose_of

log = logging.getLogger(__name__)


class SfMError(RuntimeError):
    """A scene cannot be reconstructed; the message names the scene and what usually helps."""


@dataclass(frozen=True)
class SfMSettings:
    """Config key ``reconstruct``."""

    camera_model: str = "SIMPLE_RADIAL"  # one shared camera per video
    max_num_features: int = 4096
    max_image_size: int = -1  # SIFT on frames resized to at most this side (-1: as extracted)
    matching: str = "auto"  # auto | sequential | exhaustive
    exhaustive_max_frames: int = 40  # auto: exhaustive up to this many frames, sequential above
    sequential_overlap: int = 10
    quadratic_overlap: bool = True
    mapper: str = "global"  # global (GLOMAP) | incremental
    fallback_share: float = 0.95  # global registering a smaller share -> also try incremental, keep the better
    min_registered_share: float = 0.8  # fail the scene below this share of sharp frames
    min_covisible_points: int = 15  # images sharing fewer 3D points are not connected
    seed: int = 0

    @classmethod
    def from_config(cls, cfg: dict) -> "SfMSettings":
        return settings_from_config(cls, cfg, "reconstruct")


MATCHING_THREADS = 1  # feature matching on several threads is not reproducible (module notes)


def _camera_mode():
    return pycolmap.CameraMode.SINGLE


def extract_sift(database: Path, image_dir: Path, names: list[str], settings: SfMSettings, camera_params: str = "",
                 existing_camera_id: int = -1, num_threads: int = 1) -> None:
    """SIFT features of ``names`` (in ``image_dir``) into ``database``, one shared camera. On one thread (the
    default) the images get their database ids in the order of ``sorted(names)`` (see the module notes); more
    threads give the same features per image but ids in the order the threads finish, so only a caller that
    looks images up by name (registration) passes them.

    ``existing_camera_id``: attach the images to that camera of ``database`` instead of a new one."""
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = settings.camera_model
    if camera_params:
        reader.camera_params = camera_params
    if existing_camera_id >= 0:
        reader.existing_camera_id = existing_camera_id
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = num_threads  # several threads write images in the order they finish: ids follow thread timing
    extraction.max_image_size = settings.max_image_size
    extraction.sift.max_num_features = settings.max_num_features
    pycolmap.extract_features(
        database, image_dir, image_names=sorted(names), camera_mode=_camera_mode(), reader_options=reader,
        extraction_options=extraction, device=pycolmap.Device.cpu,
    )


def match(database: Path, n_frames: int, settings: SfMSettings) -> str:
    """Match features: exhaustive for small sets, sequential (with overlap) for video, on one thread (the module
    notes). Returns the method."""
    method = settings.matching
    if method == "auto":
        method = "exhaustive" if n_frames <= settings.exhaustive_max_frames else "sequential"
    opts = pycolmap.FeatureMatchingOptions()
    opts.num_threads = MATCHING_THREADS
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = settings.seed
    if method == "exhaustive":
        pycolmap.match_exhaustive(database, matching_options=opts, verification_options=verification, device=pycolmap.Device.cpu)
    elif method == "sequential":
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = settings.sequential_overlap
        pairing.quadratic_overlap = settings.quadratic_overlap
        pairing.loop_detection = False  # needs a vocabulary tree, none is bundled
        pycolmap.match_sequential(database, matching_options=opts, pairing_options=pairing, verification_options=verification, device=pycolmap.Device.cpu)
    else:
        raise ValueError(f"reconstruct.matching must be auto, sequential or exhaustive, not {method!r}")
    return method


def run_mapper(kind: str, database: Path, image_dir: Path, out: Path, settings: SfMSettings,
               refine_intrinsics: bool = True, rank=None) -> pycolmap.Reconstruction | None:
    """Run GLOMAP (``global``) or incremental mapping on one thread (a fixed result: see the module notes);
    return the model with most registered images.

    ``refine_intrinsics=False`` keeps the database's camera parameters fixed in bundle adjustment;
    ``rank`` (a model -> sortable key) picks the model returned instead of the registered-image count."""
    out.mkdir(parents=True, exist_ok=True)
    pycolmap.set_random_seed(settings.seed)
    if kind == "global":
        opts = pycolmap.GlobalPipelineOptions()
        opts.num_threads = 1
        opts.random_seed = settings.seed
        opts.mapper.num_threads = 1
        opts.mapper.random_seed = settings.seed
        opts.mapper.global_positioning.use_gpu = False
        opts.mapper.bundle_adjustment.ceres.use_gpu = False
        if not refine_intrinsics:
            ba = opts.mapper.bundle_adjustment
            ba.refine_focal_length = ba.refine_principal_point = ba.refine_extra_params = False
        models = pycolmap.global_mapping(database, image_dir, out, opts)
    elif kind == "incremental":
        opts = pycolmap.IncrementalPipelineOptions()
        opts.num_threads = 1
        opts.random_seed = settings.seed
        if not refine_intrinsics:
            opts.ba_refine_focal_length = opts.ba_refine_principal_point = opts.ba_refine_extra_params = False
        models = pycolmap.incremental_mapping(database, image_dir, out, opts)
    else:
        raise ValueError(f"reconstruct.mapper must be global or incremental, not {kind!r}")
    if not models:
        return None
    return max(models.values(), key=rank or (lambda r: r.num_reg_images()))


def covisibility_components(rec: pycolmap.Reconstruction, min_shared: int) -> list[set[int]]:
    """Connected components of registered images, linked when they share >= min_shared 3D points."""
    from collections import Counter
    from itertools import combinations

    shared: Counter = Counter()
    for point in rec.points3D.values():
        ids = sorted({el.image_id for el in point.track.elements})
        for a, b in combinations(ids, 2):
            shared[(a, b)] += 1
    parent = {i: i for i in rec.reg_image_ids()}

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for (a, b), n in shared.items():
        if n >= min_shared and a in parent and b in parent:
            parent[find(a)] = find(b)
    groups: dict[int, set[int]] = {}
    for i in parent:
        groups.setdefault(find(i), set()).add(i)
    return sorted(groups.values(), key=len, reverse=True)


def keep_largest_component(rec: pycolmap.Reconstruction, min_shared: int) -> list[int]:
    """Deregister images outside the largest covisibility component; returns the dropped image ids."""
    comps = covisibility_components(rec, min_shared)
    dropped = sorted(i for comp in comps[1:] for i in comp)
    for image_id in dropped:
        rec.deregister_frame(rec.images[image_id].frame_id)
    return dropped


def reconstruct_scene(scene: str, frames: pd.DataFrame, sfm_dir: str | Path, cameras_path: str | Path, poses_path: str | Path, settings: SfMSettings,
                      num_threads: int = 2) -> dict:
    """Reconstruct the sharp frames of ``frames`` (a frames.parquet table); see the module docstring.

    ``num_threads``: COLMAP's threads for undistortion (the job's granted threads; extraction, matching and the
    mappers run on one: module notes); the model does not depend on it, and changing it does not rerun the rule."""
    sfm_dir = Path(sfm_dir)
    sharp = frames[frames.role == "sharp"].sort_values("index")
    if len(sharp) < 3:
        raise SfMError(f"scene '{scene}': only {len(sharp)} sharp frames; SfM needs at least 3 (lower extract.sharp.stride)")
    check_frames_readable(scene, sharp, "sharp")  # COLMAP would silently leave such a frame out of the model
    image_dir = Path(sharp.path.iloc[0]).parent
    names = [Path(p).name for p in sharp.path]
    timings: dict[str, float] = {}
    log.info("scene %s: COLMAP threads: %d", scene, num_threads)
    with atomic_dir(sfm_dir) as work:
        database = work / "database.db"
        t0 = time.perf_counter()
        extract_sift(database, image_dir, names, settings)
        timings["features_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        method = match(database, len(names), settings)
        timings["matching_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        rec = run_mapper(settings.mapper, database, image_dir, work / "mapper" / settings.mapper, settings)
        used = settings.mapper
        share = (rec.num_reg_images() if rec else 0) / len(names)
        fallback = None
        if settings.mapper == "global" and share < settings.fallback_share:
            log.info("global mapping registered %.0f%% of frames; trying incremental mapping", 100 * share)
            alt = run_mapper("incremental", database, image_dir, work / "mapper" / "incremental", settings)
            alt_share = (alt.num_reg_images() if alt else 0) / len(names)
            fallback = {"global_share": share, "incremental_share": alt_share}
            if alt is not None and alt_share > share:
                rec, used, share = alt, "incremental", alt_share
        timings["mapping_s"] = time.perf_counter() - t0
        if rec is None:
            raise SfMError(
                f"scene '{scene}': structure-from-motion found no model in {len(names)} sharp frames; "
                "the frames need more overlap and texture (film slower, lower extract.sharp.stride)"
            )
        dropped = keep_largest_component(rec, settings.min_covisible_points)
        registered = set(rec.reg_image_ids())
        share = len(registered) / len(names)
        if share < settings.min_registered_share:
            raise SfMError(
                f"scene '{scene}': the model registers {len(registered)}/{len(names)} sharp frames "
                f"({100 * share:.0f}%, below reconstruct.min_registered_share = {100 * settings.min_registered_share:.0f}%); "
                "usually helps: more overlap between frames (lower extract.sharp.stride, slower gimbal pass), "
                "more texture in view, or reconstruct.matching: exhaustive"
            )
        model_dir = work / "sparse"
        model_dir.mkdir()
        rec.write_binary(str(model_dir))
        shutil.rmtree(work / "mapper")
        t0 = time.perf_counter()
        pycolmap.undistort_images(str(work / "undistorted"), str(model_dir), str(image_dir), output_type="COLMAP", num_threads=num_threads)
        timings["undistort_s"] = time.perf_counter() - t0
        undistorted = pycolmap.Reconstruction(str(work / "undistorted" / "sparse"))

        by_name = {img.name: img for img in rec.images.values()}
        rows = []
        for (_, frame), name in zip(sharp.iterrows(), names):
            image = by_name.get(name)
            row = {"scene": scene, "index": int(frame["index"]), "name": name, "held_out": bool(frame.held_out)}
            if image is not None and image.image_id in registered:
                errs = image_reprojection_errors(rec, image)
                row.update(registered=True, reason="", **pose_of(cam_from_world(image)), num_points3D=len(errs), reprojection_error=float(errs.mean()) if len(errs) else float("nan"))
            else:
                reason = "in a weakly connected sub-model (dropped)" if image is not None and image.image_id in dropped else "not registered by the mapper (too few verified matches)"
                row.update(registered=False, reason=reason, **NAN_POSE, num_points3D=0, reprojection_error=float("nan"))
            rows.append(row)
        poses = pd.DataFrame(rows)

        (cam_id, cam), = undistorted.cameras.items() if len(undistorted.cameras) == 1 else (None, None)
        if cam is None:
            raise SfMError(f"scene '{scene}': expected one shared camera, the model has {len(undistorted.cameras)}")
        src = rec.cameras[cam_id]
        fx, fy, cx, cy = cam.focal_length_x, cam.focal_length_y, cam.principal_point_x, cam.principal_point_y
        cameras = pd.DataFrame([{
            "camera_id": cam_id, "model": cam.model_name, "width": cam.width, "height": cam.height,
            "fx": fx, "fy": fy, "cx": cx, "cy": cy, "source_model": src.model_name,
            "source_width": src.width, "source_height": src.height, "source_params": [float(v) for v in src.params],
        }])
        summary = {
            "scene": scene, "frames": len(names), "registered": len(registered), "share": share,
            "mapper": used, "requested_mapper": settings.mapper, "fallback": fallback, "matching": method,
            "dropped_disconnected": len(dropped), "points3D": rec.num_points3D(),
            "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
            "mean_track_length": float(rec.compute_mean_track_length()), "timings": timings,
            "camera": {"model": src.model_name, "params": [float(v) for v in src.params]},
            "settings": asdict(settings),
        }
        (work / "summary.json").write_text(json.dumps(summary, indent=2))
    write_table(cameras, cameras_path, CAMERAS_SCHEMA)
    write_table(poses, poses_path, SHARP_POSES_SCHEMA)
    log.info("scene %s: %d/%d sharp frames registered with %s mapping (%.2f px), %d points", scene, len(registered), len(names), used, summary["mean_reprojection_error_px"], summary["points3D"])
    return summary
