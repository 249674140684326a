"""Blur-kernel estimation between a sharp render S and a blurry frame B, and the kernel's centroid.

``K = argmin_K |K * grad S - grad B|^2 + lam |grad K|^2`` (``*`` = convolution, so ``B ~ K * S``), solved in
closed form in the Fourier domain (RealBlur's post-processing):

    K = (conj(F dx S) F dx B + conj(F dy S) F dy B) / (|F dx S|^2 + |F dy S|^2 + lam (|F dx|^2 + |F dy|^2))

The gradient images are zero-padded by the kernel radius against circular wrap-around, the estimate is
cropped to a ``size`` x ``size`` window around the zero shift, negative taps and taps under ``threshold``
x the peak are removed with a soft (ReLU) threshold, and the kernel is normalised to sum 1. Everything is
differentiable with respect to S, so the centroid term sends gradients to the pose.

``lam`` is stated for intensities in [0, 255] (RealBlur's λ = 1000); images here are in [0, 1], so the
solver uses ``lam / 255^2``. The kernel is a convolution kernel: a blurry frame shifted by +d pixels
relative to S gives a kernel whose centroid sits at +d from the kernel's centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ..photometric import lowpass


def _grey(img: torch.Tensor) -> torch.Tensor:
    """(H, W) luminance of (H, W, 3) or (3, H, W) or (H, W) images."""
    if img.dim() == 2:
        return img
    if img.shape[-1] == 3:
        img = img.permute(2, 0, 1)
    return 0.299 * img[0] + 0.587 * img[1] + 0.114 * img[2]


def _grads(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward differences, zero at the last row/column (no wrap)."""
    gx = torch.zeros_like(x)
    gy = torch.zeros_like(x)
    gx[:, :-1] = x[:, 1:] - x[:, :-1]
    gy[:-1, :] = x[1:, :] - x[:-1, :]
    return gx, gy


def estimate_kernel(sharp: torch.Tensor, blurry: torch.Tensor, size: int = 31, lam: float = 1e3, threshold: float = 0.05, intensity_scale: float = 255.0) -> torch.Tensor:
    """Blur kernel (size, size), non-negative, sum 1, with B ~ K * S. Images in [0, 1], same shape."""
    if size % 2 == 0:
        raise ValueError(f"kernel size must be odd, got {size}")
    s, b = _grey(sharp), _grey(blurry)
    r = size // 2
    sx, sy = _grads(s)
    bx, by = _grads(b)
    pad = (r, r, r, r)
    sx, sy, bx, by = (F.pad(t[None, None], pad)[0, 0] for t in (sx, sy, bx, by))
    H, W = sx.shape
    fsx, fsy, fbx, fby = (torch.fft.rfft2(t) for t in (sx, sy, bx, by))
    # frequency response of the forward differences: |e^{iw} - 1|^2 = 2 - 2 cos w
    wy = 2 * torch.pi * torch.fft.fftfreq(H, device=s.device, dtype=s.dtype)
    wx = 2 * torch.pi * torch.fft.rfftfreq(W, device=s.device, dtype=s.dtype)
    reg = (2 - 2 * torch.cos(wy))[:, None] + (2 - 2 * torch.cos(wx))[None, :]
    num = torch.conj(fsx) * fbx + torch.conj(fsy) * fby
    den = fsx.abs() ** 2 + fsy.abs() ** 2 + (lam / intensity_scale**2) * reg
    k_full = torch.fft.irfft2(num / den, s=(H, W))
    k = torch.roll(k_full, shifts=(r, r), dims=(0, 1))[:size, :size]  # zero shift at (r, r)
    k = F.relu(k - threshold * k.max().detach().clamp(min=0))
    return k / k.sum().clamp(min=1e-12)


def centroid(kernel: torch.Tensor) -> torch.Tensor:
    """Intensity-weighted centre (x, y) of a normalised kernel, in kernel pixel coordinates."""
    h, w = kernel.shape
    ys = torch.arange(h, dtype=kernel.dtype, device=kernel.device)
    xs = torch.arange(w, dtype=kernel.dtype, device=kernel.device)
    total = kernel.sum().clamp(min=1e-12)
    return torch.stack([(kernel.sum(0) * xs).sum() / total, (kernel.sum(1) * ys).sum() / total])


def geometric_centre(kernel: torch.Tensor) -> torch.Tensor:
    """Geometric centre (x, y) of the kernel window: the zero shift."""
    h, w = kernel.shape
    return torch.tensor([(w - 1) / 2, (h - 1) / 2], dtype=kernel.dtype, device=kernel.device)


def kernel_stats(kernel: torch.Tensor) -> dict[str, float]:
    """Magnitude (spread) and dominant orientation of a kernel: 2-sigma extent of its principal axes (px),
    orientation of the major axis in degrees [0, 180) (x right, y down), centroid offset (px)."""
    h, w = kernel.shape
    k = kernel.detach().double().cpu()
    c = centroid(k)
    ys, xs = torch.meshgrid(torch.arange(h, dtype=k.dtype), torch.arange(w, dtype=k.dtype), indexing="ij")
    dx, dy = xs - c[0], ys - c[1]
    cov = torch.stack([torch.stack([(k * dx * dx).sum(), (k * dx * dy).sum()]), torch.stack([(k * dx * dy).sum(), (k * dy * dy).sum()])])
    evals, evecs = torch.linalg.eigh(cov)
    major = evecs[:, 1]
    angle = float(torch.rad2deg(torch.atan2(major[1], major[0]))) % 180.0
    off = c - geometric_centre(k)
    return {"magnitude_px": float(4 * torch.sqrt(evals[1].clamp(min=0))), "minor_px": float(4 * torch.sqrt(evals[0].clamp(min=0))),
            "orientation_deg": angle, "centroid_dx": float(off[0]), "centroid_dy": float(off[1]), "centroid_offset_px": float(off.norm())}


@dataclass(frozen=True)
class BlurMeasureSettings:
    """Config key ``blur_kernel``: the one blur measure of a pair (rules ``score`` and ``blur_stats``), so the
    magnitudes in the manifest and the blur statistics of every dataset are the same quantity. BPR's
    centroid term estimates its own kernel (``refine_bpr.kernel_*``), a step of the refinement only."""

    kernel_size: int = 41  # window at the analysed resolution (odd)
    kernel_lambda: float = 1e3  # for intensities in [0, 255]
    downscale: int = 1  # both images averaged over downscale x downscale blocks first (4K data); magnitudes stay in full-resolution px

    def __post_init__(self):
        if self.kernel_size < 3 or self.kernel_size % 2 == 0:
            raise ValueError(f"blur_kernel.kernel_size must be odd and at least 3, not {self.kernel_size}")
        if self.downscale < 1:
            raise ValueError(f"blur_kernel.downscale must be at least 1, not {self.downscale}")

    @classmethod
    def from_config(cls, cfg: dict) -> "BlurMeasureSettings":
        from ..config import settings_from_config

        return settings_from_config(cls, cfg, "blur_kernel")


def measure_blur(sharp: torch.Tensor, blurry: torch.Tensor, s: BlurMeasureSettings) -> dict[str, float]:
    """Blur of a pair of (H, W, 3) images (sRGB in [0, 1], same size, any float dtype and device): the kernel
    taking ``sharp`` to ``blurry`` (:func:`estimate_kernel`) and its :func:`kernel_stats`, in full-resolution
    pixels whatever ``downscale``."""
    if sharp.shape != blurry.shape:
        raise ValueError(f"sharp {tuple(sharp.shape)} and blurry {tuple(blurry.shape)} differ in size")
    f = max(1, int(s.downscale))
    k = estimate_kernel(lowpass(sharp, f).permute(2, 0, 1), lowpass(blurry, f).permute(2, 0, 1), size=s.kernel_size, lam=s.kernel_lambda)
    st = kernel_stats(k)
    return {"magnitude_px": st["magnitude_px"] * f, "minor_px": st["minor_px"] * f, "orientation_deg": st["orientation_deg"],
            "centroid_offset_px": st["centroid_offset_px"] * f}
