"""Image losses and metrics for 3DGS training (images (B, 3, H, W) in [0, 1])."""

from __future__ import annotations

from functools import lru_cache

import torch
import torch.nn.functional as F


def _gaussian_window(size: int = 11, sigma: float = 1.5, dtype=torch.float32) -> torch.Tensor:
    x = torch.arange(size, dtype=dtype) - (size - 1) / 2
    w = torch.exp(-(x**2) / (2 * sigma**2))
    return w / w.sum()


@lru_cache(maxsize=16)
def _separable_windows(channels: int, size: int, sigma: float, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """The grouped-convolution weights (C, 1, 1, size) and (C, 1, size, 1) of the Gaussian window, made once per
    device (no host-to-device copy per call). Read only."""
    w = _gaussian_window(size, sigma, dtype).to(device)
    return w.reshape(1, 1, 1, -1).repeat(channels, 1, 1, 1), w.reshape(1, 1, -1, 1).repeat(channels, 1, 1, 1)


def ssim(img1: torch.Tensor, img2: torch.Tensor, window: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """Mean SSIM (Wang et al. 2004, Gaussian 11x11 window, sigma 1.5, 'valid' region), images in [0, 1]."""
    c = img1.shape[1]
    wx, wy = _separable_windows(c, window, sigma, img1.dtype, img1.device)

    def blur(x):
        return F.conv2d(F.conv2d(x, wx, groups=c), wy, groups=c)

    mu1, mu2 = blur(img1), blur(img2)
    s11 = blur(img1 * img1) - mu1**2
    s22 = blur(img2 * img2) - mu2**2
    s12 = blur(img1 * img2) - mu1 * mu2
    c1, c2 = 0.01**2, 0.03**2
    m = ((2 * mu1 * mu2 + c1) * (2 * s12 + c2)) / ((mu1**2 + mu2**2 + c1) * (s11 + s22 + c2))
    return m.mean()


def psnr(img1: torch.Tensor, img2: torch.Tensor) -> torch.Tensor:
    mse = F.mse_loss(img1.clamp(0, 1), img2.clamp(0, 1))
    return -10.0 * torch.log10(mse.clamp(min=1e-12))


def photometric_loss(render: torch.Tensor, target: torch.Tensor, ssim_lambda: float = 0.2) -> torch.Tensor:
    """3DGS loss: (1 - lambda) L1 + lambda (1 - SSIM)."""
    return (1.0 - ssim_lambda) * (render - target).abs().mean() + ssim_lambda * (1.0 - ssim(render, target))
