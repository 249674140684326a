"""Camera model, pose conventions and rotation maps.

Convention (COLMAP's): a pose is world-to-camera, ``x_cam = R @ x_world + t``; quaternions are
``(w, x, y, z)`` with ``w >= 0``; the camera frame is OpenCV's (x right, y down, z forward).
"""

from .pose import (
    blur_length_px,
    camera_center,
    camera_centers,
    image_displacement_px,
    look_at,
    project,
    quat_to_rotmat,
    rotmat_to_quat,
    so3_exp,
    so3_log,
)

__all__ = [
    "blur_length_px",
    "camera_center",
    "camera_centers",
    "image_displacement_px",
    "look_at",
    "project",
    "quat_to_rotmat",
    "rotmat_to_quat",
    "so3_exp",
    "so3_log",
]

from .align import Sim3, align_trajectory, mean_pose, mean_rotation, mean_spacing, rotation_error_deg, umeyama  # noqa: E402

__all__ += ["Sim3", "align_trajectory", "mean_pose", "mean_rotation", "mean_spacing", "rotation_error_deg", "umeyama"]
