"""Tables that pass between stages (explicit pyarrow schemas), atomic writes, image read/write.

Images in memory are float32 in [0, 1], sRGB unless a function says linear, numpy layout (H, W, 3)
RGB; torch code uses (C, H, W).
"""

from __future__ import annotations

import contextlib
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
        pa.field("blur_magnitude_px", pa.float64()),
        pa.field("blur_minor_px", pa.float64()),
        pa.field("blur_orientation_deg", pa.float64()),
        pa.field("device", pa.string()),  # where the kernel estimate ran
        pa.field("colour_model", pa.string()),  # none | gain_offset | affine (gsrealblur.photometric)
        pa.field("colour_coefficients", pa.list_(pa.float64())),  # 12 numbers [A | b] row-major: blurry ~ A render + b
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


def write_image(path: str | Path, image: np.ndarray) -> None:
    """Write an RGB image (float in [0, 1] or uint8, (H, W, 3) or (H, W)) as PNG/JPEG, deterministically."""
    path = Path(path)
    if image.dtype != np.uint8:
        image = np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)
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
