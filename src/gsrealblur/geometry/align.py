"""Sim(3) alignment of camera trajectories (Umeyama) and pose errors.

Poses are world-to-camera (R, t). A similarity ``(s, Ra, ta)`` maps points of frame A into frame B:
``x_B = s * Ra @ x_A + ta``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Sim3:
    scale: float
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)

    def apply(self, points: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(points) @ self.rotation.T + self.translation

    def transform_pose(self, rot: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World-to-camera pose of frame A expressed in frame B (same camera, moved world)."""
        rot_b = rot @ self.rotation.T
        return rot_b, self.scale * t - rot_b @ self.translation


def umeyama(src: np.ndarray, dst: np.ndarray) -> Sim3:
    """Least-squares similarity mapping ``src`` (N, 3) onto ``dst`` (N, 3) (Umeyama 1991)."""
    src, dst = np.asarray(src, dtype=np.float64), np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.shape[0] < 3:
        raise ValueError(f"need >= 3 corresponding points, got {src.shape} and {dst.shape}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    u, d, vt = np.linalg.svd(cov)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1
    rot = u @ sign @ vt
    var_s = (xs**2).sum() / len(src)
    scale = float(np.trace(np.diag(d) @ sign) / var_s)
    return Sim3(scale, rot, mu_d - scale * rot @ mu_s)


def rotation_error_deg(rot_a: np.ndarray, rot_b: np.ndarray) -> float:
    """Angle (degrees) of the relative rotation between two rotation matrices."""
    cos = (np.trace(np.asarray(rot_a) @ np.asarray(rot_b).T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def scene_scale(centres: np.ndarray) -> float:
    """The scene scale of 3DGS training and BPR's translation step: 1.1 x the largest distance of the
    training cameras' centres (N, 3) from their mean (gsplat's ``simple_trainer`` convention)."""
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    return float(np.linalg.norm(centres - centres.mean(0), axis=1).max() * 1.1)


def mean_spacing(centres: np.ndarray) -> float:
    """Mean distance between consecutive camera centres (N, 3)."""
    centres = np.asarray(centres)
    return float(np.linalg.norm(np.diff(centres, axis=0), axis=1).mean())


def mean_rotation(rotations) -> np.ndarray:
    """Chordal L2 mean of rotation matrices: the rotation nearest (Frobenius) to their sum."""
    u, _, vt = np.linalg.svd(sum(np.asarray(r) for r in rotations))
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


def mean_pose(rotations, translations) -> tuple[np.ndarray, np.ndarray]:
    """Mean of world-to-camera poses: chordal mean rotation and mean camera centre (the pose a blurry frame's
    content is centred on, for the poses of its exposure)."""
    rots = [np.asarray(r) for r in rotations]
    rot = mean_rotation(rots)
    centre = np.mean([-r.T @ np.asarray(t) for r, t in zip(rots, translations)], axis=0)
    return rot, -rot @ centre


def align_trajectory(centres_src: np.ndarray, centres_dst: np.ndarray, rots_src: np.ndarray, rots_dst: np.ndarray) -> Sim3:
    """Similarity from frame A (src) to frame B (dst) using camera orientations and centres.

    The rotation is the chordal mean of the per-camera rotations ``R_dst^T R_src`` (well conditioned even
    for a nearly straight camera path, where a fit on centres alone leaves the rotation about the path
    poorly determined); scale and translation then follow from the centres in least squares.
    Poses are world-to-camera rotations (N, 3, 3); centres (N, 3).
    """
    rot = mean_rotation(rd.T @ rs for rs, rd in zip(rots_src, rots_dst))
    xs = np.asarray(centres_src) - np.mean(centres_src, 0)
    xd = np.asarray(centres_dst) - np.mean(centres_dst, 0)
    scale = float(((xs @ rot.T) * xd).sum() / (xs**2).sum())
    return Sim3(scale, rot, np.mean(centres_dst, 0) - scale * rot @ np.mean(centres_src, 0))
