"""Joint localisation (``estimate_pose.mode: joint``): the blurry frames take part in one GLOMAP model with
the sharp frames, as the paper calibrates its blurry frames; the sharp model stays the one 3DGS trains on.

In a scratch folder (the sharp model and its database are only read):

1. the sharp database is copied (its SIFT features and sharp-sharp matches are reused) and its camera set to
   the sharp model's refined camera, marked as a prior; the blurry frames' SIFT goes into the copy on that
   same camera (same phone), so there is one shared camera and it stays fixed in every bundle adjustment;
2. pairs: each blurry frame with the ``retrieval_top_k`` sharp frames its descriptors vote for (register
   mode's retrieval) and with its ``joint_blurry_overlap`` following blurry frames; matched and verified;
3. ``joint_mapper`` (GLOMAP by default; incremental when it places fewer than ``joint_fallback_share`` of the
   blurry frames, the better of the two is kept, as in reconstruct); the model holding most sharp frames is
   kept, and in it the largest covisibility component;
4. a Sim(3) from the joint model to the sharp model by the shared sharp frames: inliers by LO-RANSAC on their
   camera centres (``pycolmap.align_reconstructions_via_proj_centers``, threshold ``joint_max_alignment_error``
   mean sharp spacings), then refitted on the inliers from orientations and centres
   (:func:`gsrealblur.geometry.align_trajectory`); the shared frames' centre residuals (median, max; in scene
   units and in mean spacings) and rotation residuals are reported; the joint model is moved into the sharp
   model's frame and each placed blurry frame's pose read from it.

Columns of poses_initial in this mode: ``num_matches`` = verified 2D-2D matches with its paired sharp frames,
``num_inliers`` = its observations (keypoints in a 3D point's track) in the joint model, ``inlier_ratio`` =
``num_inliers / num_keypoints``, ``reprojection_error`` = mean over those observations, ``retrieved`` = the
sharp frames it was paired with. A placed frame with fewer than ``min_inliers`` observations fails.
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pycolmap

from ..geometry import align_trajectory, mean_spacing, rotation_error_deg
from ..io import NAN_POSE
from .model import cam_from_world, image_reprojection_errors, pose_of
from .reconstruct import MATCHING_THREADS, SfMSettings, extract_sift, keep_largest_component, run_mapper
from .matching import ObservationBank, RegisterSettings, _normalised, retrieve_images

log = logging.getLogger(__name__)

BLURRY_PREFIX = "blurry/"  # blurry image names in the joint database (the sharp and blurry folders may share file names)


def _centre(rigid: pycolmap.Rigid3d) -> np.ndarray:
    mat = np.asarray(rigid.matrix())
    return -mat[:, :3].T @ mat[:, 3]


def _prepare(sharp: pd.DataFrame, blurry: pd.DataFrame, rec: pycolmap.Reconstruction, database: Path, work: Path,
             settings: RegisterSettings, num_threads: int) -> tuple[Path, Path, dict[str, str]]:
    """The joint database and image folder in ``work``; returns (database, image folder, blurry name -> db name)."""
    images = work / "images"
    (images / BLURRY_PREFIX).mkdir(parents=True)
    for path in sharp.path:
        os.symlink(Path(path).resolve(), images / Path(path).name)
    db_names = {}
    for path in blurry.path:
        name = Path(path).name
        db_names[name] = BLURRY_PREFIX + name
        os.symlink(Path(path).resolve(), images / db_names[name])
    joint_db = work / "database.db"
    shutil.copyfile(database, joint_db)
    (_, model_camera), = rec.cameras.items()
    db = pycolmap.Database.open(str(joint_db))
    try:
        any_sharp = next(iter(rec.images.values())).name
        camera_id = db.read_image_with_name(any_sharp).camera_id
        camera = db.read_camera(camera_id)
        if (camera.model_name, camera.width, camera.height) != (model_camera.model_name, model_camera.width, model_camera.height):
            raise ValueError(f"the sharp database's camera {camera.model_name} {camera.width}x{camera.height} is not the model's")
        camera.params = model_camera.params  # the refined camera of the sharp model, kept fixed from here on
        camera.has_prior_focal_length = True
        db.update_camera(camera)
    finally:
        db.close()
    feat = SfMSettings(camera_model=model_camera.model_name, max_num_features=settings.max_num_features)
    extract_sift(joint_db, images, list(db_names.values()), feat, existing_camera_id=camera_id)
    return joint_db, images, db_names


def _pairs(joint_db: Path, blurry_db_names: list[str], bank: ObservationBank, settings: RegisterSettings) -> tuple[list[tuple[str, str]], dict[str, list[str]]]:
    """Image pairs to match: each blurry frame with its retrieved sharp frames and its following blurry frames."""
    db = pycolmap.Database.open(str(joint_db))
    retrieved: dict[str, list[str]] = {}
    try:
        for name in blurry_db_names:
            image = db.read_image_with_name(name)
            if db.num_keypoints_for_image(image.image_id) < settings.min_inliers:
                retrieved[name] = []
                continue
            desc = _normalised(np.asarray(db.read_descriptors(image.image_id).data))
            retrieved[name] = [bank.names[i] for i in retrieve_images(desc, bank, settings.retrieval_top_k)]
    finally:
        db.close()
    pairs = [(b, s) for b in blurry_db_names for s in retrieved[b]]
    for i, b in enumerate(blurry_db_names):
        pairs += [(b, other) for other in blurry_db_names[i + 1 : i + 1 + settings.joint_blurry_overlap]]
    return pairs, retrieved


def _match_pairs(joint_db: Path, pairs: list[tuple[str, str]], work: Path, settings: RegisterSettings) -> None:
    pair_file = work / "pairs.txt"
    pair_file.write_text("".join(f"{a} {b}\n" for a, b in pairs))
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = MATCHING_THREADS  # not reproducible on several threads (sfm.reconstruct's notes)
    pairing = pycolmap.ImportedPairingOptions()
    pairing.match_list_path = str(pair_file)
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = settings.seed
    pycolmap.match_image_pairs(joint_db, matching_options=matching, pairing_options=pairing, verification_options=verification, device=pycolmap.Device.cpu)


def _sharp_matches(joint_db: Path, db_names: dict[str, str], retrieved: dict[str, list[str]]) -> dict[str, int]:
    """Verified 2D-2D matches of each blurry frame (db name) with its paired sharp frames."""
    db = pycolmap.Database.open(str(joint_db))
    out = {}
    try:
        for db_name in db_names.values():
            bid = db.read_image_with_name(db_name).image_id
            total = 0
            for sharp_name in retrieved[db_name]:
                sid = db.read_image_with_name(sharp_name).image_id
                if db.exists_two_view_geometry(bid, sid):
                    total += len(db.read_two_view_geometry(bid, sid).inlier_matches)
            out[db_name] = total
    finally:
        db.close()
    return out


def align_to_sharp(joint: pycolmap.Reconstruction, sharp: pycolmap.Reconstruction, settings: RegisterSettings) -> tuple[pycolmap.Sim3d | None, dict]:
    """Sim(3) from the joint model to the sharp model by the shared sharp frames, and its residuals.

    Inliers: LO-RANSAC on the camera centres (``pycolmap.align_reconstructions_via_proj_centers``, threshold
    ``joint_max_alignment_error`` mean sharp spacings). The similarity is then refitted on the inliers with
    :func:`gsrealblur.geometry.align_trajectory` (rotation from the cameras' orientations, scale and
    translation from their centres): a fit on centres alone leaves the rotation about a near-straight
    camera path poorly determined (0.2 deg off on the small demo), which every blurry pose would inherit."""
    order = sorted(sharp.reg_image_ids(), key=lambda i: sharp.images[i].name)
    spacing = mean_spacing(np.stack([_centre(cam_from_world(sharp.images[i])) for i in order])) if len(order) > 1 else float("nan")
    common = joint.find_common_reg_image_ids(sharp)
    threshold = settings.joint_max_alignment_error * spacing
    info = {"method": "inliers by LO-RANSAC on shared sharp camera centres (pycolmap.align_reconstructions_via_proj_centers), "
                      "then rotation from their orientations and scale+translation from their centres (geometry.align_trajectory)",
            "shared_sharp_frames": len(common), "sharp_frames": len(order), "mean_sharp_spacing": spacing,
            "threshold": threshold, "threshold_spacings": settings.joint_max_alignment_error}
    ransac = pycolmap.align_reconstructions_via_proj_centers(joint, sharp, threshold) if len(common) >= 3 else None
    if ransac is None:
        return None, info
    poses = [(cam_from_world(joint.images[j]), cam_from_world(sharp.images[s])) for j, s in common]
    rot_j = np.stack([np.asarray(pj.matrix())[:, :3] for pj, _ in poses])
    rot_s = np.stack([np.asarray(ps.matrix())[:, :3] for _, ps in poses])
    c_j = np.stack([_centre(pj) for pj, _ in poses])
    c_s = np.stack([_centre(ps) for _, ps in poses])
    mat = np.asarray(ransac.matrix())
    inliers = np.linalg.norm(c_j @ mat[:, :3].T + mat[:, 3] - c_s, axis=1) <= threshold
    if inliers.sum() < 3:
        return None, {**info, "inliers": int(inliers.sum())}
    sim = align_trajectory(c_j[inliers], c_s[inliers], rot_j[inliers], rot_s[inliers])
    res = np.linalg.norm(sim.apply(c_j) - c_s, axis=1)
    rot_res = [rotation_error_deg(rj @ sim.rotation.T, rs) for rj, rs in zip(rot_j, rot_s)]
    info.update(scale=sim.scale, inliers=int(inliers.sum()),
                residual_median=float(np.median(res)), residual_max=float(res.max()),
                residual_median_spacings=float(np.median(res) / spacing), residual_max_spacings=float(res.max() / spacing),
                rotation_residual_median_deg=float(np.median(rot_res)), rotation_residual_max_deg=float(np.max(rot_res)))
    return pycolmap.Sim3d(sim.scale, pycolmap.Rotation3d(sim.rotation), sim.translation), info


def _place(joint: pycolmap.Reconstruction | None, sharp: pycolmap.Reconstruction, blurry_names: list[str], db_names: dict[str, str],
           keypoints: dict[str, int], sharp_matches: dict[str, int], retrieved: dict[str, list[str]], settings: RegisterSettings,
           mapper_error: str = "") -> tuple[list[dict], dict]:
    """One row per blurry frame from a joint model (moved into the sharp model's frame in place); ``mapper_error``:
    why there is no model, when the mapper raised."""
    info: dict = {"model_images": 0}
    dropped: set[int] = set()
    sim = None
    if joint is not None:
        dropped = set(keep_largest_component(joint, settings.joint_min_covisible_points))
        info["model_images"] = joint.num_reg_images()
        info["dropped_disconnected"] = len(dropped)
        sim, info["alignment"] = align_to_sharp(joint, sharp, settings)
        if sim is not None:
            joint.transform(sim)
        (_, jcam), = joint.cameras.items() if len(joint.cameras) == 1 else ((None, None),)
        (_, scam), = sharp.cameras.items()
        info["camera_max_param_change"] = float(np.abs(np.asarray(jcam.params) - np.asarray(scam.params)).max()) if jcam is not None else float("nan")
    by_name = {img.name: img for img in joint.images.values()} if joint is not None else {}
    registered = set(joint.reg_image_ids()) if joint is not None else set()
    rows = []
    for name in blurry_names:
        db_name = db_names[name]
        n_kp = keypoints[db_name]
        row = {"name": name, "num_keypoints": n_kp, "num_matches": sharp_matches.get(db_name, 0), "num_inliers": 0, "inlier_ratio": 0.0,
               "reprojection_error": float("nan"), "retrieved": " ".join(retrieved.get(db_name, [])), "cam_from_world": None}
        image = by_name.get(db_name)
        reason = ""
        if n_kp < settings.min_inliers:
            reason = f"too few features ({n_kp}): frame too blurry or textureless"
        elif joint is None:
            reason = mapper_error or "the joint mapper found no model"
        elif image is None or image.image_id not in registered:
            reason = ("in a weakly connected sub-model of the joint model (dropped)" if image is not None and image.image_id in dropped
                      else f"not in the joint model (too few verified matches: {row['num_matches']} with its sharp frames)")
        elif sim is None:
            a = info["alignment"]
            reason = f"the joint model could not be aligned to the sharp model ({a['shared_sharp_frames']} shared sharp frames)"
        else:
            errs = image_reprojection_errors(joint, image)
            row.update(num_inliers=len(errs), inlier_ratio=len(errs) / max(1, n_kp), reprojection_error=float(errs.mean()) if len(errs) else float("nan"))
            if len(errs) < settings.min_inliers:
                reason = f"too few observations in the joint model ({len(errs)} < {settings.min_inliers})"
            else:
                row["cam_from_world"] = cam_from_world(image)
        if row["cam_from_world"] is None:
            row.update(status="failed", reason=reason, **NAN_POSE)
        else:
            row.update(status="registered", reason="", **pose_of(row["cam_from_world"]))
        rows.append(row)
    return rows, info


def localise_joint(scene: str, sharp: pd.DataFrame, blurry: pd.DataFrame, rec: pycolmap.Reconstruction, database: Path, bank: ObservationBank,
                   settings: RegisterSettings, work_dir: Path, num_threads: int = 2) -> tuple[list[dict], dict]:
    """Place the (readable) ``blurry`` frames by one joint model with the ``sharp`` frames (rows of frames.parquet).

    ``rec``/``database``: the sharp model and its SIFT database (only read). Returns one dict per blurry frame
    (as :func:`gsrealblur.sfm.register.register_frames`, poses in the sharp model's frame) and a summary
    (mapper, fallback, the Sim(3) and its residuals, timings). Scratch files live in ``work_dir`` and are removed."""
    if sharp.empty:
        raise ValueError(f"scene '{scene}': estimate_pose.mode joint needs the sharp frames' rows of frames.parquet")
    work = work_dir / ".joint"
    timings: dict[str, float] = {}
    blurry_names = [Path(p).name for p in blurry.path]
    try:
        t0 = time.perf_counter()
        joint_db, images, db_names = _prepare(sharp, blurry, rec, database, work, settings, num_threads)
        db = pycolmap.Database.open(str(joint_db))
        try:
            keypoints = {n: db.num_keypoints_for_image(db.read_image_with_name(n).image_id) for n in db_names.values()}
        finally:
            db.close()
        timings["features_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        pairs, retrieved = _pairs(joint_db, [db_names[n] for n in blurry_names], bank, settings)
        _match_pairs(joint_db, pairs, work, settings)
        sharp_matches = _sharp_matches(joint_db, db_names, retrieved)
        timings["matching_s"] = time.perf_counter() - t0
        mapper = SfMSettings(seed=settings.seed)
        n_sharp = lambda r: sum(1 for i in r.reg_image_ids() if not r.images[i].name.startswith(BLURRY_PREFIX))
        rank = lambda r: (n_sharp(r), r.num_reg_images())

        def attempt(kind: str) -> tuple[list[dict], dict]:
            t = time.perf_counter()
            error = ""
            try:
                model = run_mapper(kind, joint_db, images, work / "mapper" / kind, mapper, refine_intrinsics=False, rank=rank)
            except Exception as exc:  # a mapper failure fails this shard's frames with the reason, not the job
                log.warning("scene %s: joint %s mapping failed: %s", scene, kind, exc)
                model, error = None, f"the joint {kind} mapper failed: {type(exc).__name__}: {exc}"
            rows, info = _place(model, rec, blurry_names, db_names, keypoints, sharp_matches, retrieved, settings, error)
            info.update(mapper=kind, seconds=time.perf_counter() - t, registered=sum(r["status"] == "registered" for r in rows))
            return rows, info

        t0 = time.perf_counter()
        rows, info = attempt(settings.joint_mapper)
        share = info["registered"] / max(1, len(rows))
        fallback = None
        if settings.joint_mapper == "global" and share < settings.joint_fallback_share:
            log.info("scene %s: joint global mapping placed %.0f%% of blurry frames; trying incremental mapping", scene, 100 * share)
            alt_rows, alt_info = attempt("incremental")
            fallback = {"global_registered": info["registered"], "incremental_registered": alt_info["registered"]}
            if alt_info["registered"] > info["registered"]:
                rows, info = alt_rows, alt_info
        timings["mapping_s"] = time.perf_counter() - t0
    finally:
        shutil.rmtree(work, ignore_errors=True)
    summary = {**info, "requested_mapper": settings.joint_mapper, "fallback": fallback, "pairs": len(pairs), "timings": timings,
               "camera": "the sharp model's camera, shared and fixed (no intrinsics refined in the joint bundle adjustment)"}
    a = info.get("alignment", {})
    if "residual_median" in a:
        log.info("scene %s: joint model (%s) aligned to the sharp model on %d/%d shared sharp frames: scale %.4f, centre residual median %.4g (%.3f spacings), "
                 "max %.4g (%.3f spacings), rotation residual median %.3f deg", scene, info["mapper"], a["inliers"], a["shared_sharp_frames"], a["scale"],
                 a["residual_median"], a["residual_median_spacings"], a["residual_max"], a["residual_max_spacings"], a["rotation_residual_median_deg"])
    else:
        log.warning("scene %s: joint model (%s) not aligned to the sharp model (%s shared sharp frames)", scene, info["mapper"], a.get("shared_sharp_frames", 0))
    return rows, summary
