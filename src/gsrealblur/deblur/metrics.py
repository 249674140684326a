"""Full-reference metrics and the RealBlur evaluation protocol (also used by RSBlur and BSD).

Protocol ``realblur``: scale the output's intensity to the ground truth (least squares, one factor),
align it to the ground truth with ECC (homography, 100 iterations, Gaussian filter 5, on grey images),
warp it and a validity mask into the ground-truth frame, then PSNR over the valid area and the
Gaussian-weighted SSIM (sigma 1.5) averaged over the valid area away from the border. Protocol ``plain``:
PSNR and Gaussian-weighted SSIM over the whole image, no alignment. Images are float (H, W, 3) sRGB in
[0, 1].
"""

from __future__ import annotations

import math

import cv2
import numpy as np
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
