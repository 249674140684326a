"""The Gaussian parameters being optimised, and their initialisation from SfM points.

Stored as in gsplat's trainer: ``means`` (N, 3) world, ``quats`` (N, 4) wxyz unnormalised, ``scales``
(N, 3) log, ``opacities`` (N,) logits, ``sh0`` (N, 1, 3) and ``shN`` (N, K-1, 3) SH coefficients.
"""

from __future__ import annotations

import numpy as np
import torch

from .sh import num_sh_bases, rgb_to_sh0

PARAM_NAMES = ("means", "quats", "scales", "opacities", "sh0", "shN")


def knn_mean_distance(points: np.ndarray, k: int = 3) -> np.ndarray:
    """Mean distance of each point to its k nearest neighbours (for initial scales)."""
    from scipy.spatial import cKDTree

    k = min(k, len(points) - 1)
    if k < 1:
        return np.full(len(points), 0.01)
    dist, _ = cKDTree(points).query(points, k=k + 1)
    return dist[:, 1:].mean(axis=1)


def init_from_points(points: np.ndarray, colors: np.ndarray, sh_degree: int, init_opacity: float = 0.1, init_scale: float = 1.0) -> torch.nn.ParameterDict:
    """Gaussians at SfM points: isotropic scale = mean 3-NN distance, colour from the points (sRGB [0, 1])."""
    pts = torch.as_tensor(points, dtype=torch.float32)
    n = len(pts)
    dist = torch.as_tensor(knn_mean_distance(points), dtype=torch.float32).clamp(min=1e-7)
    scales = torch.log(dist * init_scale)[:, None].repeat(1, 3)
    quats = torch.zeros(n, 4)
    quats[:, 0] = 1.0
    opacities = torch.logit(torch.full((n,), init_opacity))
    sh = torch.zeros(n, num_sh_bases(sh_degree), 3)
    sh[:, 0] = rgb_to_sh0(torch.as_tensor(colors, dtype=torch.float32))
    return torch.nn.ParameterDict(
        {
            "means": torch.nn.Parameter(pts),
            "quats": torch.nn.Parameter(quats),
            "scales": torch.nn.Parameter(scales),
            "opacities": torch.nn.Parameter(opacities),
            "sh0": torch.nn.Parameter(sh[:, :1].contiguous()),
            "shN": torch.nn.Parameter(sh[:, 1:].contiguous()),
        }
    )


def activated(params: torch.nn.ParameterDict) -> dict[str, torch.Tensor]:
    """Rasterizer inputs: linear scales, opacities in [0, 1], SH coefficients (N, K, 3)."""
    return {
        "means": params["means"],
        "quats": params["quats"],
        "scales": torch.exp(params["scales"]),
        "opacities": torch.sigmoid(params["opacities"]),
        "colors": torch.cat([params["sh0"], params["shN"]], dim=1),
    }
