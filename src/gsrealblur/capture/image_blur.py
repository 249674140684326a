"""Image-space motion blur of real photographs: blurry frames whose sharp truth is a real photo (bench/bench_real_blur.py).

A handheld shake seen by a distant scene moves the whole image along a short curve; its blur is the photo
convolved, in linear light, with the curve drawn as a kernel. :func:`motion_kernel` draws a smooth random curve
(a quadratic Bézier whose control points are random, scaled to ``length_px``) and splats ``samples`` points
along it bilinearly into a (size, size) kernel that sums to 1, *centred on its centroid*: the blurry image's
content then sits where the sharp photo's does (the pose a blur kernel's centroid points to, as BPR assumes),
so the photo itself is the alignment truth. :func:`blur_photo` converts an sRGB uint8 photo to linear RGB,
convolves each channel (OpenCV ``filter2D``, reflected border), adds shot and read noise as the demo capture
does, and encodes back to sRGB uint8. Unlike the demo's blur (the mean of renders along a camera path) this
blur has no parallax and no occlusion change, so it is not any refinement model's forward model.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..io import linear_to_srgb, srgb_to_linear


def motion_kernel(length_px: float, rng: np.random.Generator, samples: int = 256, size: int | None = None) -> np.ndarray:
    """A (size, size) float32 kernel summing to 1 (``size`` odd, default just large enough): a smooth random
    curve ``length_px`` long (arc length, pixels), its centroid on the centre pixel's centre."""
    ctrl = rng.normal(size=(3, 2))
    ts = np.linspace(0.0, 1.0, samples)[:, None]
    curve = (1 - ts) ** 2 * ctrl[0] + 2 * ts * (1 - ts) * ctrl[1] + ts**2 * ctrl[2]
    arc = np.linalg.norm(np.diff(curve, axis=0), axis=1).sum()
    curve = curve * (length_px / max(arc, 1e-9))
    curve -= curve.mean(0)  # the centroid at the origin
    if size is None:
        size = 2 * int(np.ceil(np.abs(curve).max())) + 3
    size += 1 - size % 2
    centre = size // 2
    kernel = np.zeros((size, size), np.float64)
    for x, y in curve + centre:  # bilinear splat: each point's weight on its four pixels keeps its centroid exact
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        kernel[y0, x0] += (1 - fx) * (1 - fy)
        kernel[y0, x0 + 1] += fx * (1 - fy)
        kernel[y0 + 1, x0] += (1 - fx) * fy
        kernel[y0 + 1, x0 + 1] += fx * fy
    return (kernel / kernel.sum()).astype(np.float32)


def kernel_centroid(kernel: np.ndarray) -> np.ndarray:
    """(x, y) of a kernel's centroid relative to its centre pixel, in pixels."""
    h, w = kernel.shape
    ys, xs = np.mgrid[0:h, 0:w]
    total = kernel.sum()
    return np.array([(kernel * xs).sum() / total - w // 2, (kernel * ys).sum() / total - h // 2])


def blur_photo(rgb: np.ndarray, kernel: np.ndarray, rng: np.random.Generator, shot_noise: float = 0.002, read_noise: float = 0.002) -> np.ndarray:
    """``rgb`` (H, W, 3) sRGB uint8 convolved with ``kernel`` in linear light, with Gaussian shot (variance
    ``shot_noise`` x intensity) and read (standard deviation ``read_noise``) noise; sRGB uint8."""
    linear = srgb_to_linear(rgb.astype(np.float32) / 255.0)
    blurred = cv2.filter2D(linear, -1, kernel, borderType=cv2.BORDER_REFLECT)
    noisy = blurred + rng.normal(size=blurred.shape) * np.sqrt(shot_noise * np.clip(blurred, 0, None) + read_noise**2)
    return np.round(np.clip(linear_to_srgb(np.clip(noisy, 0, 1).astype(np.float32)), 0, 1) * 255).astype(np.uint8)
