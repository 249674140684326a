"""Differentiable SO(3) exponential map in torch (BPR's rotation update ``R = exp(omega) R0``)."""

from __future__ import annotations

import torch


def hat(omega: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric (3, 3) matrix of a 3-vector."""
    zero = omega.new_zeros(())
    wx, wy, wz = omega.unbind(-1)
    return torch.stack([torch.stack([zero, -wz, wy]), torch.stack([wz, zero, -wx]), torch.stack([-wy, wx, zero])])


def so3_exp_torch(omega: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula, differentiable and finite at omega = 0 (Taylor series below 1e-4 rad)."""
    theta2 = (omega * omega).sum()
    k = hat(omega)
    small = theta2 < 1e-8
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / torch.where(small, torch.ones_like(theta2), theta2))
    return torch.eye(3, dtype=omega.dtype, device=omega.device) + a * k + b * (k @ k)
