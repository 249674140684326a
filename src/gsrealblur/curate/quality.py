"""No-reference image quality of the rendered sharp images: MUSIQ (pyiqa, local KonIQ weights; the
paper's 0-100 scale, higher is better) or the weights-free PIQE (0-100, lower is better).

Images are sRGB floats in [0, 1], (H, W, 3). Every score carries the name of the scorer that produced it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

log = logging.getLogger(__name__)

PIQE_BLOCK = 16
PIQE_ACTIVITY = 0.1  # MSCN block variance above which a block is spatially active
PIQE_EDGE_STD = 0.1  # an edge segment flatter than this marks a noticeable artifact
PIQE_SEGMENT = 6


def _mscn(grey255: np.ndarray) -> np.ndarray:
    """Mean-subtracted contrast-normalised coefficients with a 7x7 Gaussian window (sigma 7/6)."""
    blur = lambda x: ndimage.gaussian_filter(x, 7 / 6, truncate=3 / (7 / 6), mode="nearest")  # noqa: E731  7x7 support
    mu = blur(grey255)
    sigma = np.sqrt(np.abs(blur(grey255 * grey255) - mu * mu))
    return (grey255 - mu) / (sigma + 1.0)


def piqe(image: np.ndarray) -> float:
    """PIQE (Venkatanath et al., NCC 2015; the algorithm of MATLAB's ``piqe``): 0 (best) to 100 (worst).

    The luma (BT.601) is scaled to 0-255 by its maximum, turned into MSCN coefficients and cut into
    16x16 blocks (the image is cropped to whole blocks). Among spatially active blocks (MSCN variance >
    0.1), a block with a flat edge segment (6 px, std < 0.1) counts as a noticeable artifact with weight
    1 - variance, a block whose centre/surround deviation ratio betrays noise counts with weight
    variance; the score is 100 (sum + 1) / (active + 1).
    """
    img = np.asarray(image, dtype=np.float64)
    grey = img if img.ndim == 2 else 0.299 * img[..., 0] + 0.587 * img[..., 1] + 0.114 * img[..., 2]
    h, w = (grey.shape[0] // PIQE_BLOCK) * PIQE_BLOCK, (grey.shape[1] // PIQE_BLOCK) * PIQE_BLOCK
    if h == 0 or w == 0:
        raise ValueError(f"PIQE needs an image of at least {PIQE_BLOCK}x{PIQE_BLOCK} pixels, got {grey.shape[1]}x{grey.shape[0]}")
    peak = grey.max()
    grey255 = np.round(255.0 * grey / peak) if peak > 0 else np.zeros_like(grey)
    mscn = _mscn(grey255)[:h, :w]
    blocks = mscn.reshape(h // PIQE_BLOCK, PIQE_BLOCK, w // PIQE_BLOCK, PIQE_BLOCK).transpose(0, 2, 1, 3).reshape(-1, PIQE_BLOCK, PIQE_BLOCK)
    var = blocks.reshape(len(blocks), -1).var(axis=1, ddof=1)
    active = var > PIQE_ACTIVITY
    if not active.any():
        return 100.0  # nothing to judge: (0 + 1) / (0 + 1), the worst score, as MATLAB returns
    b, v = blocks[active], var[active]
    # noticeable distortion: any 6-px segment of any of the 4 edges with std below the threshold
    edges = np.stack([b[:, 0, :], b[:, -1, :], b[:, :, 0], b[:, :, -1]], axis=1)  # (B, 4, 16)
    windows = np.lib.stride_tricks.sliding_window_view(edges, PIQE_SEGMENT, axis=-1)  # (B, 4, 11, 6)
    impaired = (windows.std(axis=-1, ddof=1) < PIQE_EDGE_STD).any(axis=(1, 2))
    # noise: the two centre columns against the rest of the block
    c1 = PIQE_BLOCK // 2 - 1
    centre = b[:, :, c1 : c1 + 2].reshape(len(b), -1)
    surround = np.concatenate([b[:, :, :c1], b[:, :, c1 + 2 :]], axis=2).reshape(len(b), -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.nan_to_num(centre.std(axis=1, ddof=1) / surround.std(axis=1, ddof=1))
        sigma = np.sqrt(v)
        beta = np.abs(sigma - ratio) / np.maximum(sigma, ratio)
    noisy = sigma > 2 * beta
    dist = (impaired * (1 - v)).sum() + (noisy * v).sum()
    return float(100.0 * (dist + 1.0) / (active.sum() + 1.0))


@dataclass
class Scorer:
    """A no-reference scorer: ``name``, whether higher is better, and ``score(image) -> float``."""

    name: str
    higher_is_better: bool

    def score(self, image: np.ndarray) -> float:  # pragma: no cover - overridden
        raise NotImplementedError


class PiqeScorer(Scorer):
    def __init__(self):
        super().__init__("piqe", higher_is_better=False)

    def score(self, image: np.ndarray) -> float:
        return piqe(image)


def import_pyiqa(purpose: str):
    """pyiqa, or an ImportError saying how to install it for ``purpose``."""
    try:
        import pyiqa
    except ImportError as exc:
        raise ImportError(f"{purpose} needs pyiqa: pip install -e '.[iqa]'") from exc
    return pyiqa


class PyiqaScorer(Scorer):
    """A pyiqa metric (musiq, maniqa, clipiqa, ...) with its weights loaded from a local file only."""

    def __init__(self, metric: str, weights: str | Path, device: str = "cpu"):
        weights = Path(weights)
        if not weights.is_file():
            raise FileNotFoundError(f"{metric} weights {weights} not found: download the checkpoint once and point the config at it, or set the scorer to piqe")
        pyiqa = import_pyiqa(f"scoring with {metric} (or set the scorer to piqe)")
        import torch

        self._torch = torch
        self.model = pyiqa.create_metric(metric, device=device, as_loss=False, pretrained_model_path=str(weights))
        super().__init__(metric, higher_is_better=bool(not self.model.lower_better))

    def score(self, image: np.ndarray) -> float:
        x = self._torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32)).permute(2, 0, 1)[None]
        with self._torch.no_grad():
            return float(self.model(x).reshape(-1)[0])


def make_scorer(kind: str, weights: str | None) -> Scorer:
    """``kind``: musiq (needs ``weights``), piqe, or auto (musiq when weights are configured, else piqe)."""
    if kind == "auto":
        kind = "musiq" if weights else "piqe"
    if kind == "piqe":
        return PiqeScorer()
    if not weights:
        raise ValueError(f"score.scorer is {kind!r} but score.weights is not set: give the local checkpoint path or use piqe")
    return PyiqaScorer(kind, weights)
