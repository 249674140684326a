"""Pose helpers in torch, differentiable and on any device: the torch twins of ``geometry.pose``.

The SO(3) exponential map (BPR's rotation update ``R = exp(omega) R0``), the 4x4 view matrix of a pose and the
camera centre. Not imported by ``gsrealblur.geometry`` itself, which stays numpy-only so that torch-free jobs
(reconstruct, pose accuracy) can use it; import them from ``gsrealblur.geometry.lie``.
"""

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


def viewmat(rot: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """4x4 world-to-camera view matrix ``[[R, t], [0 0 0 1]]`` of a pose (``x_cam = R x_world + t``), in the
    dtype and on the device of ``rot``; differentiable in ``rot`` and ``t`` (BPR optimises through it)."""
    top = torch.cat([rot, t[:, None]], dim=1)
    return torch.cat([top, torch.tensor([[0.0, 0, 0, 1]], dtype=rot.dtype, device=rot.device)], dim=0)


def camera_center_torch(rot: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Camera centre in world coordinates, ``-R^T t`` (``geometry.camera_center`` in torch)."""
    return -rot.T @ t


def scene_scale_torch(centres: torch.Tensor) -> float:
    """``geometry.align.scene_scale`` of (N, 3) camera centres in torch (in their dtype: 3DGS computes it in float32)."""
    return float((centres - centres.mean(0)).norm(dim=1).max()) * 1.1
