"""Tables that pass between stages (explicit pyarrow schemas), atomic writes, image read/write.

Every stage table's schema lives here, under one name per table (``<TABLE>_SCHEMA``), so that a reader
needs no import of the stage that writes it (the review server, the shard merge: no torch).

Images in memory are float32 in [0, 1], sRGB unless a function says linear, numpy layout (H, W, 3)
RGB; torch code uses (C, H, W).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq


class TableSchemaError(ValueError):
    """A Parquet table does not carry the columns or types its schema promises."""


POSE_COLUMNS = ("qw", "qx", "qy", "qz", "tx", "ty", "tz")
NAN_POSE = {c: float("nan") for c in POSE_COLUMNS}
POSE_FIELDS = [pa.field(c, pa.float64()) for c in POSE_COLUMNS]
INTRINSIC_FIELDS = [
    pa.field("width", pa.int32()),
    pa.field("height", pa.int32()),
    pa.field("fx", pa.float64()),
    pa.field("fy", pa.float64()),
    pa.field("cx", pa.float64()),
    pa.field("cy", pa.float64()),
]

# One row per extracted frame. `index` counts the kept frames of one role from 0; `source_index` is the
# frame's position in the input video (decoded order) or sorted image folder; `time` is the video
# timestamp in seconds (null for image folders); `path` is relative to the working directory.
FRAMES_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("role", pa.string()),  # "sharp" | "blurry"
        pa.field("index", pa.int32()),
        pa.field("source_index", pa.int32()),
        pa.field("time", pa.float64()),
        pa.field("path", pa.string()),
        pa.field("width", pa.int32()),
        pa.field("height", pa.int32()),
        pa.field("sharpness", pa.float64()),  # variance of the Laplacian of the grey image in [0, 255]
        pa.field("held_out", pa.bool_()),  # sharp frames kept out of 3DGS training; always False for blurry
        pa.field("source", pa.string()),  # the input video file or image folder
        pa.field("source_name", pa.string()),  # the frame's original file name (image folder) or the video file's name
    ]
)

# Ground truth of the synthetic demo capture. One row per frame of either video. Pose = the sharp frame's
# pose, or the blurry frame's mid-exposure pose (t = 0.5). `trajectory` holds the exposure's camera poses
# (n_samples x [qw qx qy qz tx ty tz]) for blurry frames, empty for sharp ones. `blur_px` is the longest
# image-space path length (pixels) of a grid of scene points over the exposure (0 for sharp frames).
GROUND_TRUTH_SCHEMA = pa.schema(
    [
        pa.field("role", pa.string()),
        pa.field("index", pa.int32()),
        *INTRINSIC_FIELDS,
        *POSE_FIELDS,
        pa.field("blur_px", pa.float64()),
        pa.field("trajectory", pa.list_(pa.list_(pa.float64(), 7))),
    ]
)


def write_table(df: pd.DataFrame, path: str | Path, schema: pa.Schema) -> pd.DataFrame:
    """Write ``df`` as Parquet with exactly ``schema``'s columns and types, atomically.

    Returns the table as a reader will see it (schema columns and dtypes)."""
    missing = [f.name for f in schema if f.name not in df.columns]
    if missing:
        raise TableSchemaError(f"cannot write {path}: columns {missing} missing from the table")
    table = pa.Table.from_pandas(df[[f.name for f in schema]], schema=schema, preserve_index=False)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)
    return table.to_pandas()


# Rule reconstruct (cameras.parquet): the undistorted PINHOLE camera of the scene, one row per camera.
CAMERAS_SCHEMA = pa.schema(
    [
        pa.field("camera_id", pa.int32()),
        pa.field("model", pa.string()),  # PINHOLE after undistortion
        pa.field("width", pa.int32()),
        pa.field("height", pa.int32()),
        pa.field("fx", pa.float64()),
        pa.field("fy", pa.float64()),
        pa.field("cx", pa.float64()),
        pa.field("cy", pa.float64()),
        pa.field("source_model", pa.string()),  # the camera SfM estimated, before undistortion
        pa.field("source_width", pa.int32()),
        pa.field("source_height", pa.int32()),
        pa.field("source_params", pa.list_(pa.float64())),
    ]
)

# Rule reconstruct (sharp_poses.parquet): one row per sharp frame (registered or not). reason is "" when registered.
SHARP_POSES_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("index", pa.int32()),
        pa.field("name", pa.string()),
        pa.field("held_out", pa.bool_()),
        pa.field("registered", pa.bool_()),
        pa.field("reason", pa.string()),
        *POSE_FIELDS,
        pa.field("num_points3D", pa.int32()),
        pa.field("reprojection_error", pa.float64()),  # mean over the frame's observations, px
    ]
)

# Rule estimate_pose (poses_initial.parquet): one row per blurry frame (registered or not); status "registered" | "failed".
POSES_INITIAL_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("index", pa.int32()),
        pa.field("name", pa.string()),
        pa.field("status", pa.string()),
        pa.field("reason", pa.string()),
        pa.field("num_keypoints", pa.int32()),
        pa.field("num_matches", pa.int32()),
        pa.field("num_inliers", pa.int32()),
        pa.field("inlier_ratio", pa.float64()),
        pa.field("reprojection_error", pa.float64()),  # mean over inliers, px
        *POSE_FIELDS,
        pa.field("retrieved", pa.string()),  # the sharp frames matched against, space separated
        pa.field("undistorted_path", pa.string()),  # PINHOLE-undistorted blurry frame ("" if failed)
    ]
)

# Rule train_3dgs: the held-out sharp frames' PSNR/SSIM (holdout.parquet) and the training log (train_log.parquet).
HOLDOUT_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("index", pa.int32()),
        pa.field("name", pa.string()),
        pa.field("psnr", pa.float64()),
        pa.field("ssim", pa.float64()),
    ]
)

SPLAT_TRAIN_LOG_SCHEMA = pa.schema(
    [
        pa.field("step", pa.int32()),
        pa.field("elapsed_s", pa.float64()),
        pa.field("loss", pa.float64()),
        pa.field("num_gaussians", pa.int32()),
        pa.field("holdout_psnr", pa.float64()),  # null except at evaluation steps
    ]
)

# Per-frame tables of the alignment stages (one row per blurry frame; see the stages that write them).
_POSE_INIT_FIELDS = [pa.field(c + "_init", pa.float64()) for c in POSE_COLUMNS]

# One row per blurry frame. status: refined | skipped (not registered, scene gate failed) | flagged.
POSES_REFINED_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("index", pa.int32()),
        pa.field("name", pa.string()),
        pa.field("status", pa.string()),
        pa.field("flags", pa.string()),  # space-separated: not_registered scene_gate_failed low_coverage nan diverged
        *POSE_FIELDS,
        *_POSE_INIT_FIELDS,
        pa.field("delta_rotation_deg", pa.float64()),
        pa.field("delta_translation", pa.float64()),  # scene units
        pa.field("loss_initial", pa.float64()),
        pa.field("loss_final", pa.float64()),
        pa.field("centroid_offset_initial_px", pa.float64()),
        pa.field("centroid_offset_final_px", pa.float64()),
        pa.field("coverage", pa.float64()),
        pa.field("iterations", pa.int32()),
        pa.field("seconds", pa.float64()),
        pa.field("kernel_magnitude_px", pa.float64()),
        pa.field("kernel_orientation_deg", pa.float64()),
        # model trajectory: the rolling-shutter read-out time (ms) of the fitted path, estimated within
        # refine_bpr.rolling_shutter_range_ms or refine_bpr.rolling_shutter_ms as given (0: a global shutter); NaN for
        # model bpr and for skipped frames
        pa.field("readout_ms", pa.float64()),
        pa.field("loss_trace", pa.list_(pa.float64())),
        pa.field("device", pa.string()),  # where BPR ran: cpu, cuda:0 (card name); empty when skipped
        pa.field("backend", pa.string()),  # rasterizer: torch | gsplat; empty when skipped
    ]
)

# One row per rendered pair (rule render).
RENDERS_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("index", pa.int32()),
        pa.field("name", pa.string()),
        pa.field("pose_status", pa.string()),  # refine_bpr's status: refined | flagged
        pa.field("flags", pa.string()),
        pa.field("blurry_path", pa.string()),  # the undistorted blurry frame
        pa.field("sharp_path", pa.string()),  # the render (sRGB PNG)
        pa.field("alpha_path", pa.string()),  # coverage, 8-bit PNG
        pa.field("inspect_path", pa.string()),  # anaglyph
        pa.field("coverage", pa.float64()),  # share of pixels with alpha > 0.5
        pa.field("device", pa.string()),  # where the render ran
        pa.field("backend", pa.string()),  # rasterizer: torch | gsplat
    ]
)

# One row per rendered pair (rule score).
SCORES_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("index", pa.int32()),
        pa.field("name", pa.string()),
        pa.field("quality", pa.float64()),  # the scorer's value (scale and direction: see quality_scorer)
        pa.field("quality_scorer", pa.string()),  # musiq (0-100, higher better) | piqe (0-100, lower better) | ...
        pa.field("hole_share", pa.float64()),
        pa.field("camera_distance", pa.float64()),  # mean sharp-camera spacings
        pa.field("centroid_offset_px", pa.float64()),
        pa.field("lowfreq_psnr", pa.float64()),
        pa.field("flow_lowfreq_px", pa.float64()),  # median optical flow (full-resolution px) render -> blurry frame, both x4 area-downsampled
        pa.field("blur_magnitude_px", pa.float64()),
        pa.field("blur_minor_px", pa.float64()),
        pa.field("blur_orientation_deg", pa.float64()),
        pa.field("device", pa.string()),  # where the kernel estimate ran
        pa.field("colour_model", pa.string()),  # none | gain_offset | affine (gsrealblur.photometric)
        pa.field("colour_coefficients", pa.list_(pa.float64())),  # 12 numbers [A | b] row-major: blurry ~ A render + b
    ]
)

# Rule filter: one row per pair (pairs.parquet) and per patch box (patches.parquet).
PAIRS_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("index", pa.int32()),
        pa.field("name", pa.string()),
        pa.field("kept", pa.bool_()),
        pa.field("reasons", pa.string()),  # automatic reasons, space-separated ('' = none)
        pa.field("review", pa.string()),  # accept | reject | '' (not reviewed)
        pa.field("review_note", pa.string()),
    ]
)

PATCHES_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("index", pa.int32()),
        pa.field("name", pa.string()),
        pa.field("patch", pa.int32()),
        pa.field("x", pa.int32()),
        pa.field("y", pa.int32()),
        pa.field("width", pa.int32()),
        pa.field("height", pa.int32()),
        pa.field("hole_share", pa.float64()),
        pa.field("kept", pa.bool_()),
        pa.field("reason", pa.string()),  # '' | holes
    ]
)

# Rule pack: the dataset's manifest.parquet, one row per pair or patch.
MANIFEST_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("frame", pa.string()),  # frame file name within the scene
        pa.field("index", pa.int32()),
        pa.field("kind", pa.string()),  # pair | patch
        pa.field("split", pa.string()),  # train | val | test
        pa.field("kept", pa.bool_()),
        pa.field("reasons", pa.string()),  # why rejected (space-separated; '' when kept on its merits)
        pa.field("review", pa.string()),  # accept | reject | ''
        pa.field("blurry_path", pa.string()),  # relative to the dataset folder; null when not written (rejected)
        pa.field("sharp_path", pa.string()),
        pa.field("mask_path", pa.string()),  # the sharp image's coverage: 8-bit PNG, 255 = covered (alpha >= score.hole_alpha), 0 = hole
        # SHA-256 of each file's bytes (null where the row names no file): the dataset digest covers them (curate.fingerprint)
        pa.field("blurry_sha256", pa.string()),
        pa.field("sharp_sha256", pa.string()),
        pa.field("mask_sha256", pa.string()),
        pa.field("image_width", pa.int32()),
        pa.field("image_height", pa.int32()),
        pa.field("patch", pa.int32()),  # patch number within the frame; null for pairs
        pa.field("patch_x", pa.int32()),  # patch box in image pixels (pairs: the whole image)
        pa.field("patch_y", pa.int32()),
        pa.field("patch_width", pa.int32()),
        pa.field("patch_height", pa.int32()),
        *_POSE_INIT_FIELDS,  # estimate_pose's world-to-camera pose (wxyz, t)
        *POSE_FIELDS,  # BPR-refined world-to-camera pose
        pa.field("delta_rotation_deg", pa.float64()),
        pa.field("delta_translation", pa.float64()),  # scene units
        pa.field("bpr_status", pa.string()),
        pa.field("bpr_flags", pa.string()),
        pa.field("quality", pa.float64()),
        pa.field("quality_scorer", pa.string()),
        pa.field("hole_share", pa.float64()),  # of the pair; patches: of the patch
        pa.field("camera_distance", pa.float64()),
        pa.field("centroid_offset_px", pa.float64()),
        pa.field("lowfreq_psnr", pa.float64()),
        pa.field("flow_lowfreq_px", pa.float64()),  # score's alignment indicator (px): see gsrealblur.flow.lowfreq_flow
        pa.field("blur_magnitude_px", pa.float64()),
        pa.field("blur_minor_px", pa.float64()),
        pa.field("blur_orientation_deg", pa.float64()),
        # colour model render -> blurry frame fitted by score (gsrealblur.photometric): blurry ~ A sharp + b, 12 numbers [A | b] row-major
        pa.field("colour_model", pa.string()),
        pa.field("colour_coefficients", pa.list_(pa.float64())),
        pa.field("sharp_colour_matched", pa.bool_()),  # pack.match_colour: the packed sharp image had the colour model applied
        pa.field("scene_holdout_psnr", pa.float64()),
        pa.field("scene_gate_passed", pa.bool_()),
        # lineage: where the blurry frame came from (frames.parquet of the scene, packed in scenes/<scene>/)
        pa.field("source_path", pa.string()),  # the blurry capture: video file or image folder, as the sheet names it
        pa.field("source_name", pa.string()),  # original file name (image folder) or the video's file name; null if unknown
        pa.field("source_index", pa.int32()),  # position in the video (decoded order) or in the sorted image folder
        pa.field("source_time", pa.float64()),  # video timestamp in seconds; null for image folders
        pa.field("frame_width", pa.int32()),  # the extracted frame (after extract.downscale, before undistortion)
        pa.field("frame_height", pa.int32()),
        pa.field("sharp_source_path", pa.string()),  # the sharp capture the scene's 3DGS model was built from
        pa.field("scene_notes", pa.string()),  # the scene sheet's notes
        # the pair's camera: undistorted PINHOLE intrinsics of the blurry frame and the render (cameras.parquet)
        pa.field("camera_model", pa.string()),
        pa.field("camera_width", pa.int32()),
        pa.field("camera_height", pa.int32()),
        pa.field("fx", pa.float64()),
        pa.field("fy", pa.float64()),
        pa.field("cx", pa.float64()),  # of the full image; a patch's principal point is (cx - patch_x, cy - patch_y)
        pa.field("cy", pa.float64()),
        pa.field("source_camera_model", pa.string()),  # the camera SfM estimated for the extracted frames (with distortion)
        pa.field("source_camera_params", pa.list_(pa.float64())),  # in COLMAP's parameter order for that model
        # the scene's SfM (sfm/summary.json) and 3DGS (3dgs/gate.json) summaries
        pa.field("scene_sfm_mapper", pa.string()),
        pa.field("scene_sfm_frames", pa.int32()),  # sharp frames given to SfM
        pa.field("scene_sfm_registered", pa.int32()),
        pa.field("scene_sfm_points3d", pa.int64()),
        pa.field("scene_sfm_reprojection_error_px", pa.float64()),
        pa.field("scene_sfm_track_length", pa.float64()),
        pa.field("scene_holdout_ssim", pa.float64()),
        pa.field("scene_gate_psnr", pa.float64()),
        pa.field("scene_3dgs_steps", pa.int32()),
        pa.field("scene_3dgs_gaussians", pa.int64()),
    ]
)

# Rule dynamic_bank: the CutMix-Dynamic patch bank (bank.parquet), one row per patch.
BANK_SCHEMA = pa.schema(
    [
        pa.field("patch", pa.int32()),
        pa.field("dataset", pa.string()),  # the source dataset: a dynamic_bank.extra entry's name, or "own" (our train split)
        pa.field("source", pa.string()),  # the file (pair) within it
        pa.field("class_id", pa.int32()),  # COCO id (one of the nine dynamic classes)
        pa.field("class_name", pa.string()),
        pa.field("score", pa.float64()),  # the detector's score in the blurry frame
        pa.field("detector", pa.string()),  # yolov8:<weights file> | opencv-hog-people
        pa.field("verified", pa.bool_()),  # own dataset: the detection was confirmed in the render
        pa.field("sharp_score", pa.float64()),  # verified: the matching detection's score in the sharp image (else NaN)
        pa.field("match_iou", pa.float64()),  # verified: IoU of the two boxes (else NaN)
        pa.field("lowfreq_psnr", pa.float64()),  # dB, x4-downsampled blurry vs sharp patch
        pa.field("x", pa.int32()),
        pa.field("y", pa.int32()),
        pa.field("width", pa.int32()),
        pa.field("height", pa.int32()),
        pa.field("blurry_path", pa.string()),  # relative to the bank folder
        pa.field("sharp_path", pa.string()),
    ]
)

# Rule alignment (scenes with ground truth): per pair, ground-truth reference pose and target pose, the misalignment in pixels.
ALIGNMENT_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("index", pa.int32()),  # the blurry frame's index
        pa.field("name", pa.string()),
        pa.field("reference", pa.string()),  # mean | mid: the ground-truth exposure pose the truth image is rendered at
        pa.field("pose", pa.string()),  # initial | refined: the pose the 3DGS target is rendered at
        pa.field("flow_median_px", pa.float64()),  # median optical-flow magnitude truth -> target over covered, textured pixels
        pa.field("flow_p90_px", pa.float64()),
        pa.field("flow_pixels", pa.int64()),  # how many pixels the flow statistics cover
        pa.field("psnr", pa.float64()),  # dB, over covered pixels
        pa.field("ssim", pa.float64()),
    ]
)

# Rule train_deblur: NAFNet's training log (results/deblur/train_log.parquet).
DEBLUR_TRAIN_LOG_SCHEMA = pa.schema(
    [
        pa.field("iteration", pa.int64()),
        pa.field("epoch", pa.float64()),  # iteration x batch_size / training pairs
        pa.field("elapsed_s", pa.float64()),
        pa.field("loss", pa.float64()),
        pa.field("lr", pa.float64()),
        pa.field("val_psnr", pa.float64()),
        pa.field("val_ssim", pa.float64()),
        # since the previous row: samples drawn (whole global batches), CutMix pastes among them, crops trained with a coverage mask
        pa.field("samples", pa.int64()),
        pa.field("pasted", pa.int64()),
        pa.field("masked_crops", pa.int64()),
    ]
)

# Rule evaluate: one row per image and method (metrics.parquet) and per benchmark, method, protocol (summary.parquet).
EVAL_METRICS_SCHEMA = pa.schema(
    [
        pa.field("benchmark", pa.string()),
        pa.field("image", pa.string()),
        pa.field("method", pa.string()),  # input | nafnet
        pa.field("protocol", pa.string()),  # realblur | plain | noref
        pa.field("psnr", pa.float64()),
        pa.field("ssim", pa.float64()),
        pa.field("lpips", pa.float64()),
        pa.field("noref", pa.float64()),
        pa.field("noref_scorer", pa.string()),
        pa.field("coverage", pa.float64()),  # share of pixels the full-reference metrics cover (the render's coverage mask; 1 without one)
        pa.field("aligned", pa.bool_()),  # realblur: False when the ECC fit failed and the image was scored unaligned; null without ground truth
        pa.field("seconds", pa.float64()),  # deblurring time of the image (nafnet rows)
        pa.field("megapixels", pa.float64()),
    ]
)

EVAL_SUMMARY_SCHEMA = pa.schema(
    [
        pa.field("benchmark", pa.string()),
        pa.field("method", pa.string()),
        pa.field("protocol", pa.string()),
        pa.field("images", pa.int64()),
        pa.field("unaligned", pa.int64()),  # of them, scored without the realblur alignment because its ECC fit failed
        pa.field("psnr", pa.float64()),
        pa.field("ssim", pa.float64()),
        pa.field("lpips", pa.float64()),
        pa.field("noref", pa.float64()),
        pa.field("noref_scorer", pa.string()),
        pa.field("seconds_per_megapixel", pa.float64()),
        pa.field("device", pa.string()),  # where the model ran: cpu, cuda:0 (card name)
        pa.field("note", pa.string()),  # "" when scored; "no images: <why>" for a dataset split without kept pairs
    ]
)

# Rule blur_stats: one row per image (blur_stats.parquet).
BLUR_STATS_SCHEMA = pa.schema(
    [
        pa.field("dataset", pa.string()),
        pa.field("image", pa.string()),
        pa.field("magnitude_px", pa.float64()),
        pa.field("minor_px", pa.float64()),
        pa.field("orientation_deg", pa.float64()),
        pa.field("centroid_offset_px", pa.float64()),
        pa.field("device", pa.string()),  # where the kernel estimate ran
    ]
)

# Rule pose_accuracy (synthetic scenes): per-frame pose errors against the ground truth (pose_errors.parquet).
POSE_ERRORS_SCHEMA = pa.schema(
    [
        pa.field("role", pa.string()),
        pa.field("index", pa.int32()),
        pa.field("rotation_error_deg", pa.float64()),
        pa.field("translation_error", pa.float64()),  # scene units (ground truth's)
        pa.field("translation_error_spacing", pa.float64()),  # in mean sharp-camera spacings
    ]
)

# Rule pose_benchmark: per view, variant and reference (pose_benchmark/errors.parquet), per synthetic frame
# (frames.parquet) and per reference and variant (summary.parquet).
POSE_BENCH_ERRORS_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("view", pa.string()),
        pa.field("blur", pa.string()),  # renders (3DGS, GS-Blur style) | exact (the demo's own scene): pose_benchmark.blur_source
        pa.field("start", pa.string()),  # registered | offset (the registered pose pushed by pose_benchmark.initial_offset_*)
        pa.field("variant", pa.string()),
        pa.field("reference", pa.string()),  # midpoint | mean
        pa.field("rotation_error_deg", pa.float64()),
        pa.field("translation_error", pa.float64()),
        pa.field("translation_error_spacing", pa.float64()),
        pa.field("misalignment_px", pa.float64()),  # mean image displacement (px) of the view's grid points between the estimate and the reference pose
        pa.field("seconds", pa.float64()),  # this variant's refinement of this frame
        pa.field("blur_px", pa.float64()),
        pa.field("device", pa.string()),  # where renders and refinement ran
        pa.field("backend", pa.string()),  # rasterizer: torch | gsplat
    ]
)

# One row per synthetic blurry frame, registered or not.
POSE_BENCH_FRAMES_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("view", pa.string()),  # the synthetic frame
        pa.field("source_view", pa.string()),  # the held-out sharp view it was made from
        pa.field("blur", pa.string()),  # renders | exact: what the frame was made from
        pa.field("size_by", pa.string()),  # pixels | spacing
        pa.field("target_px", pa.float64()),  # the blur length drawn from blur_px (NaN with size_by spacing)
        pa.field("blur_px", pa.float64()),  # the blur length the path has (mean image path of the view's scene points)
        pa.field("motion_scale", pa.float64()),  # path size relative to GS-Blur's spacing-sized path (1 with size_by spacing)
        pa.field("registered", pa.bool_()),
        pa.field("reason", pa.string()),  # why it did not register ("" when it did)
    ]
)

POSE_BENCH_SUMMARY_SCHEMA = pa.schema(
    [
        pa.field("blur", pa.string()),  # renders | exact
        pa.field("start", pa.string()),
        pa.field("reference", pa.string()),
        pa.field("variant", pa.string()),
        pa.field("frames", pa.int64()),  # registered frames this variant scored
        pa.field("translation_spacing_mean", pa.float64()),
        pa.field("translation_spacing_median", pa.float64()),
        pa.field("translation_mean", pa.float64()),
        pa.field("rotation_deg_mean", pa.float64()),
        pa.field("rotation_deg_median", pa.float64()),
        pa.field("misalignment_px_median", pa.float64()),
        pa.field("misalignment_px_mean", pa.float64()),
        pa.field("seconds_mean", pa.float64()),  # refinement seconds per frame
    ]
)


def read_table(path: str | Path, schema: pa.Schema) -> pd.DataFrame:
    """Read a Parquet table and check it against ``schema``; errors name the file and the column."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: table not found")
    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for corrupt files
        raise TableSchemaError(f"{path}: not a readable Parquet file ({exc}); delete it and rerun the stage that writes it") from exc
    for field in schema:
        if field.name not in table.schema.names:
            raise TableSchemaError(f"{path}: column '{field.name}' missing (expected {field.type}); rerun the stage that writes it")
        actual = table.schema.field(field.name).type
        if actual != field.type:
            raise TableSchemaError(f"{path}: column '{field.name}' has type {actual}, expected {field.type}")
    return table.select(schema.names).to_pandas()


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary file path beside ``path``; rename it to ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield a temporary directory beside ``path``; it replaces ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        if path.exists():
            shutil.rmtree(path)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


def to_uint8(image: np.ndarray) -> np.ndarray:
    """A float image in [0, 1] as uint8 (rounded, clipped); a uint8 image as it is."""
    if image.dtype == np.uint8:
        return image
    return np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)


def write_image(path: str | Path, image: np.ndarray) -> None:
    """Write an RGB image (float in [0, 1] or uint8, (H, W, 3) or (H, W)) as PNG/JPEG, deterministically."""
    path = Path(path)
    image = to_uint8(image)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: could not write image")


def read_image_uint8(path: str | Path) -> np.ndarray:
    """Read an image file as uint8 sRGB RGB (H, W, 3); honours EXIF orientation. 1 byte per channel:
    what a stage keeps on the host for many frames (see :func:`uint8_to_float`)."""
    data = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if data is None:
        raise OSError(f"{path}: not a readable image (corrupt or unsupported format)")
    return cv2.cvtColor(data, cv2.COLOR_BGR2RGB)


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file as float32 sRGB RGB (H, W, 3) in [0, 1]; honours EXIF orientation."""
    return read_image_uint8(path).astype(np.float32) / 255.0


def uint8_to_float(image: "torch.Tensor") -> "torch.Tensor":
    """uint8 tensor -> float32 in [0, 1] on the tensor's device; on the CPU bit-identical to
    :func:`read_image` (IEEE float32 division by 255, as numpy's; CUDA may differ in the last bit)."""
    return image.float() / 255


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """sRGB [0, 1] to linear RGB (IEC 61966-2-1)."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """Linear RGB to sRGB [0, 1] (IEC 61966-2-1)."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()
