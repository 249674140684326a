"""Pose and rotation helpers in numpy (float64).

Pose convention: world-to-camera, ``x_cam = R @ x_world + t`` (COLMAP). Quaternions are ``(w, x, y, z)``,
normalised with ``w >= 0``. Camera frame: OpenCV (x right, y down, z forward).
"""

from __future__ import annotations

import numpy as np


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) from quaternion(s) (..., 4) in wxyz order (normalised here)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    rot = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return rot.reshape(q.shape[:-1] + (3, 3))


def rotmat_to_quat(rot: np.ndarray) -> np.ndarray:
    """Quaternion(s) (..., 4) wxyz with w >= 0 from rotation matrices (..., 3, 3) (Shepperd's method)."""
    rot = np.asarray(rot, dtype=np.float64)
    flat = rot.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, m in enumerate(flat):
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0:
            s = np.sqrt(tr + 1.0) * 2
            q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
            q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        elif m[1, 1] > m[2, 2]:
            s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
            q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        else:
            s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
            q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
        q = np.asarray(q)
        q /= np.linalg.norm(q)
        out[i] = q if q[0] >= 0 else -q
    return out.reshape(rot.shape[:-2] + (4,))


def so3_exp(omega: np.ndarray) -> np.ndarray:
    """Rotation matrix from an axis-angle 3-vector (Rodrigues), Taylor-safe at zero."""
    omega = np.asarray(omega, dtype=np.float64)
    theta2 = float(omega @ omega)
    k = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    if theta2 < 1e-12:
        a, b = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    else:
        theta = np.sqrt(theta2)
        a, b = np.sin(theta) / theta, (1.0 - np.cos(theta)) / theta2
    return np.eye(3) + a * k + b * (k @ k)


def so3_log(rot: np.ndarray) -> np.ndarray:
    """Axis-angle 3-vector of a rotation matrix (inverse of :func:`so3_exp` for angles < pi)."""
    rot = np.asarray(rot, dtype=np.float64)
    cos = np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    vee = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    if theta < 1e-6:
        return 0.5 * vee
    if np.pi - theta < 1e-4:  # near pi: axis from the symmetric part
        axis = np.sqrt(np.clip((np.diag(rot) + 1.0) / 2.0, 0.0, None))
        axis *= np.sign(vee + (vee == 0))
        return theta * axis / np.linalg.norm(axis)
    return theta / (2.0 * np.sin(theta)) * vee


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, -1.0, 0.0])) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera (R, t) of an OpenCV camera at ``eye`` looking at ``target``.

    ``up`` is the world direction that should appear up in the image (image y points down, so the
    camera's -y axis is aligned with it as far as possible).
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])  # rows: camera axes in world coordinates
    return rot, -rot @ eye


def camera_center(rot: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Camera centre in world coordinates, ``-R^T t``."""
    return -np.asarray(rot).T @ np.asarray(t)


def camera_centers(rots, translations) -> np.ndarray:
    """(N, 3) camera centres of N world-to-camera poses (rotations (N, 3, 3), translations (N, 3)): :func:`camera_center` of each."""
    return np.stack([camera_center(r, t) for r, t in zip(rots, translations)]).reshape(-1, 3)


def project(points_world: np.ndarray, rot: np.ndarray, t: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of (N, 3) world points; returns pixel coordinates (N, 2) and depths (N,).

    Pixel coordinates follow COLMAP and gsplat: the top-left pixel covers [0, 1) x [0, 1), so its centre
    is (0.5, 0.5) and a centred camera has cx = W / 2, cy = H / 2. Pixel (row i, col j) has its centre
    at (u, v) = (j + 0.5, i + 0.5).
    """
    cam = np.asarray(points_world, dtype=np.float64) @ np.asarray(rot).T + np.asarray(t)
    z = cam[:, 2]
    uv = np.stack([fx * cam[:, 0] / z + cx, fy * cam[:, 1] / z + cy], axis=-1)
    return uv, z


def image_displacement_px(points_world: np.ndarray, pose_a: tuple[np.ndarray, np.ndarray], pose_b: tuple[np.ndarray, np.ndarray],
                          fx: float, fy: float, cx: float, cy: float, width: int | None = None, height: int | None = None) -> float:
    """Mean image displacement (px) of world points between world-to-camera poses a and b: over the points in
    front of camera a (depth > 0) and, when ``width`` / ``height`` are given, inside its image. How far a
    target rendered at pose b sits from one at pose a; NaN when no point qualifies."""
    uv_a, z_a = project(points_world, *pose_a, fx, fy, cx, cy)
    uv_b, _ = project(points_world, *pose_b, fx, fy, cx, cy)
    keep = z_a > 0
    if width is not None and height is not None:
        keep &= (uv_a[:, 0] >= 0) & (uv_a[:, 0] < width) & (uv_a[:, 1] >= 0) & (uv_a[:, 1] < height)
    return float(np.linalg.norm(uv_a[keep] - uv_b[keep], axis=1).mean()) if keep.any() else float("nan")


def blur_length_px(points_world: np.ndarray, poses: list[tuple[np.ndarray, np.ndarray]], fx: float, fy: float) -> float:
    """Mean image-space path length (px) of world points over an exposure's world-to-camera ``poses``, in
    order: the blur length of the demo capture's ``blur_px`` and of the pose benchmark's paths (the
    principal point cancels in the steps)."""
    uv = np.stack([project(points_world, rot, t, fx, fy, 0.0, 0.0)[0] for rot, t in poses])  # (S, P, 2)
    return float(np.linalg.norm(np.diff(uv, axis=0), axis=-1).sum(0).mean())
