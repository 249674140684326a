"""Reading a pycolmap model into the project's tables (pose convention: world-to-camera, wxyz)."""

from __future__ import annotations

import numpy as np
import pycolmap

from ..geometry import rotmat_to_quat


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
