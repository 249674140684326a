"""The fixed sharp model's observations and the matching of a new frame to them, shared by both ``estimate_pose``
modes (:mod:`gsrealblur.sfm.register`, :mod:`gsrealblur.sfm.joint`), with their settings.

The bank holds the unit-normalised SIFT descriptors of every observation of a 3D point in the sharp frames;
a frame retrieves the sharp images its descriptors vote for, then matches 2D-3D with a ratio test against
the nearest *other* 3D point.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap
import torch

from ..config import settings_from_config
from ..shards import DEFAULT_MIN_REGISTERED_SHARE, RegistrationError


@dataclass(frozen=True)
class RegisterSettings:
    """Config key ``estimate_pose``."""

    mode: str = "register"  # register (into the fixed sharp-only model) | joint (one GLOMAP model of sharp + blurry, Sim(3)-aligned to it)
    max_num_features: int = 4096
    retrieval_top_k: int = 6  # sharp frames to match each blurry frame against
    ratio: float = 0.85  # nearest / nearest-other-3D-point descriptor distance
    max_error_px: float = 6.0  # RANSAC reprojection threshold (blurred keypoints are less precise)
    min_inliers: int = 25
    min_inlier_ratio: float = 0.2
    min_registered_share: float = DEFAULT_MIN_REGISTERED_SHARE  # the scene fails when fewer blurry frames register
    seed: int = 0
    # mode joint only (sfm/joint.py):
    joint_mapper: str = "global"  # global (GLOMAP) | incremental
    joint_fallback_share: float = 0.95  # global placing a smaller share of blurry frames -> also try incremental, keep the better
    joint_blurry_overlap: int = 5  # each blurry frame is also matched with this many following blurry frames
    joint_max_alignment_error: float = 0.5  # Sim(3) RANSAC threshold on shared sharp camera centres, in mean sharp spacings
    joint_min_covisible_points: int = 15  # joint-model images sharing fewer 3D points are not connected

    @classmethod
    def from_config(cls, cfg: dict) -> "RegisterSettings":
        return settings_from_config(cls, cfg, "estimate_pose")


def _normalised(desc: np.ndarray) -> torch.Tensor:
    d = torch.from_numpy(np.asarray(desc, dtype=np.float32))
    return d / d.norm(dim=1, keepdim=True).clamp(min=1e-6)


@dataclass
class ObservationBank:
    """Descriptors of every observation of a 3D point in the registered sharp frames."""

    descriptors: torch.Tensor  # (M, 128) L2-normalised
    point3D_ids: np.ndarray  # (M,)
    image_ids: np.ndarray  # (M,)
    xyz: dict[int, np.ndarray]
    names: dict[int, str]

    @classmethod
    def build(cls, rec: pycolmap.Reconstruction, database: Path) -> "ObservationBank":
        db = pycolmap.Database.open(str(database))
        descs, pids, iids = [], [], []
        try:
            for image_id in sorted(rec.reg_image_ids(), key=lambda i: rec.images[i].name):  # frame-name order
                image = rec.images[image_id]
                db_image = db.read_image_with_name(image.name)
                desc = np.asarray(db.read_descriptors(db_image.image_id).data)
                for idx, p2d in enumerate(image.points2D):
                    if p2d.has_point3D():
                        descs.append(desc[idx])
                        pids.append(p2d.point3D_id)
                        iids.append(image_id)
        finally:
            db.close()
        if not descs:
            raise RegistrationError("the sharp model has no 3D points with descriptors")
        return cls(
            _normalised(np.stack(descs)), np.asarray(pids), np.asarray(iids),
            {pid: p.xyz for pid, p in rec.points3D.items()}, {i: rec.images[i].name for i in rec.reg_image_ids()},
        )


def retrieve_images(query: torch.Tensor, bank: ObservationBank, top_k: int, chunk: int = 1024) -> list[int]:
    """The ``top_k`` sharp model images a frame's descriptors vote for (each votes for the image of its
    nearest observation), most votes first."""
    votes = np.zeros(int(bank.image_ids.max()) + 1, dtype=np.int64)
    for s in range(0, len(query), chunk):
        nearest = (query[s : s + chunk] @ bank.descriptors.T).argmax(dim=1).numpy()
        np.add.at(votes, bank.image_ids[nearest], 1)
    return [int(i) for i in np.argsort(-votes)[:top_k] if votes[i] > 0]


def match_to_model(query: torch.Tensor, bank: ObservationBank, settings: RegisterSettings, chunk: int = 1024) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """2D-3D matches of a frame's descriptors: (query indices, 3D point ids, retrieved image ids)."""
    retrieved = retrieve_images(query, bank, settings.retrieval_top_k, chunk)
    sel = np.flatnonzero(np.isin(bank.image_ids, retrieved))
    local = bank.descriptors[sel]
    local_pids = bank.point3D_ids[sel]
    k = min(8, len(sel))
    q_idx, p_ids, dists = [], [], []
    for s in range(0, len(query), chunk):
        sims, nn = (query[s : s + chunk] @ local.T).topk(k, dim=1)
        dist = torch.sqrt((2 - 2 * sims).clamp(min=0)).numpy()
        pid_nn = local_pids[nn.numpy()]
        for r in range(len(dist)):
            other = np.flatnonzero(pid_nn[r] != pid_nn[r, 0])
            if other.size and dist[r, 0] > settings.ratio * dist[r, other[0]]:
                continue
            q_idx.append(s + r)
            p_ids.append(pid_nn[r, 0])
            dists.append(dist[r, 0])
    if not q_idx:
        return np.zeros(0, int), np.zeros(0, int), retrieved
    # one 2D feature per 3D point: keep the closest
    order = np.argsort(dists)
    q_idx, p_ids = np.asarray(q_idx)[order], np.asarray(p_ids)[order]
    _, first = np.unique(p_ids, return_index=True)
    return q_idx[first], p_ids[first], retrieved
