"""Image metrics at the bottom of the package: full-reference (PSNR, SSIM, the RealBlur protocol) and
no-reference scorers (PIQE, pyiqa's MUSIQ & co.). Used by curate (score), deblur (train, evaluate) and benches.

Images are float (H, W, 3) sRGB in [0, 1]. numpy / OpenCV / scikit-image / SciPy only: torch is imported
inside a pyiqa scorer, never at import time.

Full reference. Protocol ``realblur`` (also used by RSBlur and BSD): scale the output's intensity to the
ground truth (least squares, one factor), align it to the ground truth with ECC (homography, 100
iterations, Gaussian filter 5, on grey images), warp it and a validity mask into the ground-truth frame,
then PSNR over the valid area and the Gaussian-weighted SSIM (sigma 1.5) averaged over the valid area away
from the border. Protocol ``plain``: PSNR and Gaussian-weighted SSIM over the whole image, no alignment.

No reference, of the rendered sharp images: MUSIQ (pyiqa, local KonIQ weights; the paper's 0-100 scale,
higher is better) or the weights-free PIQE (0-100, lower is better). Every score carries the name of the
scorer that produced it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage
from skimage.metrics import structural_similarity

SSIM_SIGMA = 1.5
SSIM_RADIUS = int(3.5 * SSIM_SIGMA + 0.5)  # skimage's Gaussian window (truncate 3.5): 11 x 11


def psnr(reference: np.ndarray, test: np.ndarray, mask: np.ndarray | None = None) -> float:
    err = (reference.astype(np.float64) - test.astype(np.float64)) ** 2
    if mask is None:
        mse = err.mean()
    else:
        m = np.broadcast_to(mask, err.shape)
        mse = err[m > 0].mean() if (m > 0).any() else float("nan")
    return float("inf") if mse == 0 else float(10 * math.log10(1.0 / mse))


def ssim(reference: np.ndarray, test: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Gaussian-weighted SSIM (sigma 1.5, population covariance); with ``mask``, the SSIM map is averaged
    over masked pixels at least one window radius from the border."""
    _, smap = structural_similarity(reference, test, channel_axis=2, gaussian_weights=True, sigma=SSIM_SIGMA,
                                    use_sample_covariance=False, data_range=1.0, full=True)
    if mask is None:
        return float(smap.mean())
    r = SSIM_RADIUS
    m = np.broadcast_to(mask, smap.shape)[r:-r, r:-r]
    s = (smap * np.broadcast_to(mask, smap.shape))[r:-r, r:-r]
    per_channel = s.sum(axis=(0, 1)) / np.maximum(m.sum(axis=(0, 1)), 1e-12)
    return float(per_channel.mean())


def align_realblur(output: np.ndarray, reference: np.ndarray, iterations: int = 100, gauss_filter: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Intensity-scale ``output`` to ``reference``, then ECC-homography-align it.

    Returns (aligned output, reference, validity mask (H, W, 1), homography). If ECC fails to converge the
    identity is used (the mask is then the whole image)."""
    z = output.astype(np.float32)
    x = reference.astype(np.float32)
    zs = z * float(np.sum(x * z) / max(np.sum(z * z), 1e-12))
    warp = np.eye(3, dtype=np.float32)
    grey = lambda im: cv2.cvtColor(im, cv2.COLOR_RGB2GRAY)  # noqa: E731
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, iterations, 0)
    try:
        _, warp = cv2.findTransformECC(grey(x), grey(np.clip(zs, 0, 1)), warp, cv2.MOTION_HOMOGRAPHY, criteria, None, gauss_filter)
    except cv2.error:
        warp = np.eye(3, dtype=np.float32)
    h, w = x.shape[:2]
    flags = cv2.WARP_INVERSE_MAP
    zr = cv2.warpPerspective(zs, warp, (w, h), flags=cv2.INTER_CUBIC + flags, borderMode=cv2.BORDER_REFLECT)
    valid = cv2.warpPerspective(np.ones((h, w), np.float32), warp, (w, h), flags=cv2.INTER_NEAREST + flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    mask = valid[..., None]
    return np.clip(zr, 0, 1) * mask, x * mask, mask, warp


def full_reference(output: np.ndarray, reference: np.ndarray, protocol: str = "realblur") -> dict[str, float]:
    """PSNR and SSIM of ``output`` against ``reference`` under ``protocol`` (realblur | plain)."""
    if output.shape != reference.shape:
        raise ValueError(f"output {output.shape} and reference {reference.shape} differ in size")
    if protocol == "plain":
        return {"psnr": psnr(reference, output), "ssim": ssim(reference, output)}
    if protocol != "realblur":
        raise ValueError(f"protocol must be realblur or plain, not {protocol!r}")
    zr, xr, mask, _ = align_realblur(output, reference)
    return {"psnr": psnr(xr, zr, mask), "ssim": ssim(xr, zr, mask)}


# No-reference scorers.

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
