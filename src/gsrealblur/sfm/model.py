"""Reading a pycolmap model into the project's tables (pose convention: world-to-camera, wxyz)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pycolmap

from ..geometry import rotmat_to_quat
from ..io import NAN_POSE, POSE_FIELDS  # noqa: F401  (NAN_POSE re-exported for sfm)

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


# One row per sharp frame (registered or not). reason is "" when registered.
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

# One row per blurry frame (registered or not); status "registered" | "failed".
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


def pose_of(rigid: pycolmap.Rigid3d) -> dict[str, float]:
    """qw..tz columns of a pycolmap ``cam_from_world`` (world-to-camera)."""
    mat = np.asarray(rigid.matrix())
    q = rotmat_to_quat(mat[:, :3])
    t = mat[:, 3]
    return {"qw": q[0], "qx": q[1], "qy": q[2], "qz": q[3], "tx": t[0], "ty": t[1], "tz": t[2]}




def cam_from_world(image: pycolmap.Image) -> pycolmap.Rigid3d:
    cfw = image.cam_from_world
    return cfw() if callable(cfw) else cfw


def image_reprojection_errors(rec: pycolmap.Reconstruction, image: pycolmap.Image) -> np.ndarray:
    """Reprojection errors (px) of an image's observations that have a 3D point."""
    pose = cam_from_world(image)
    camera = rec.cameras[image.camera_id]
    errs = []
    pts2d, pts3d = [], []
    for p2d in image.points2D:
        if p2d.has_point3D():
            pts2d.append(p2d.xy)
            pts3d.append(rec.points3D[p2d.point3D_id].xyz)
    if not pts2d:
        return np.zeros(0)
    mat = np.asarray(pose.matrix())
    cam = np.asarray(pts3d) @ mat[:, :3].T + mat[:, 3]
    proj = np.asarray(camera.img_from_cam(cam))
    errs = np.linalg.norm(proj - np.asarray(pts2d), axis=1)
    return errs
