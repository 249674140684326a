"""Adaptive density control (the 3DGS / gsplat default strategy): clone, split, prune, opacity reset.

Statistics: for every Gaussian seen in a step, the norm of the gradient of its projected 2D mean,
scaled to normalised device coordinates (x W/2, x H/2), accumulated and averaged over the steps it was
seen. Every ``refine_every`` steps between ``refine_start`` and ``refine_stop``: Gaussians whose mean
gradient exceeds ``grow_grad2d`` are cloned if small (max scale <= grow_scale3d x scene scale) or split
in two (scales / 1.6, positions sampled from the Gaussian) if large; then Gaussians with opacity below
``prune_opacity`` (or, after the first reset, larger than ``prune_scale3d`` x scene scale) are removed.
Every ``reset_every`` steps opacities are clamped to 2 x prune_opacity.

Works on the device of the parameters (CPU or CUDA): statistics and new Gaussians are made there, and
``meta`` may come from this project's rasterizer or from gsplat's (``radii`` (C, N, 2) or (C, N)).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .gaussians import PARAM_NAMES
from .rasterize import quat_to_rotmat


@dataclass(frozen=True)
class DensifySettings:
    prune_opacity: float = 0.005
    grow_grad2d: float = 0.0002
    grow_scale3d: float = 0.01
    prune_scale3d: float = 0.1
    refine_start: int = 100
    refine_stop: int = 1000
    refine_every: int = 100
    reset_every: int = 0
    max_gaussians: int = 200_000


class DensifyStrategy:
    def __init__(self, settings: DensifySettings, scene_scale: float):
        self.s = settings
        self.scene_scale = scene_scale
        self.grad2d: torch.Tensor | None = None
        self.count: torch.Tensor | None = None

    def state_dict(self) -> dict:
        return {"grad2d": self.grad2d, "count": self.count}

    def load_state_dict(self, state: dict) -> None:
        self.grad2d, self.count = state["grad2d"], state["count"]

    def step_pre_backward(self, meta: dict) -> None:
        meta["means2d"].retain_grad()

    @torch.no_grad()
    def step_post_backward(self, params, optimizers, meta: dict, step: int) -> dict:
        """Accumulate statistics, then refine / reset when due. Returns counts of what changed."""
        n = params["means"].shape[0]
        device = params["means"].device
        if self.grad2d is None or len(self.grad2d) != n:
            self.grad2d = torch.zeros(n, device=device)
            self.count = torch.zeros(n, device=device)
        if step < self.s.refine_stop and meta["means2d"].grad is not None:
            grads = meta["means2d"].grad.clone()  # (C, N, 2)
            grads[..., 0] *= meta["width"] / 2.0 * meta["n_cameras"]
            grads[..., 1] *= meta["height"] / 2.0 * meta["n_cameras"]
            radii = meta["radii"]  # (C, N, 2) here and in gsplat >= 1.5, (C, N) in older gsplat
            seen = (radii > 0).all(dim=-1) if radii.dim() == 3 else radii > 0  # (C, N)
            norms = grads.norm(dim=-1)
            self.grad2d += (norms * seen).sum(0)
            self.count += seen.sum(0).float()
        report = {}
        if self.s.refine_start < step < self.s.refine_stop and step % self.s.refine_every == 0:
            report.update(self._grow(params, optimizers))
            report.update(self._prune(params, optimizers, step))
            self.grad2d = torch.zeros(params["means"].shape[0], device=device)
            self.count = torch.zeros(params["means"].shape[0], device=device)
        if self.s.reset_every > 0 and step % self.s.reset_every == 0 and 0 < step < self.s.refine_stop:
            limit = torch.logit(torch.tensor(self.s.prune_opacity * 2.0))
            new = params["opacities"].clamp(max=limit.item())
            _replace(params, optimizers, {"opacities": new}, reset_state=True)
            report["reset"] = True
        return report

    def _grow(self, params, optimizers) -> dict:
        grads = self.grad2d / self.count.clamp(min=1)
        high = grads > self.s.grow_grad2d
        small = torch.exp(params["scales"]).max(dim=-1).values <= self.s.grow_scale3d * self.scene_scale
        clone, split = high & small, high & ~small
        room = self.s.max_gaussians - params["means"].shape[0]
        if room <= 0:
            return {"cloned": 0, "split": 0}
        if int(clone.sum()) + int(split.sum()) > room:  # keep the largest gradients
            order = torch.argsort(torch.where(high, grads, torch.full_like(grads, -1.0)), descending=True)
            keep = torch.zeros_like(high)
            keep[order[: room]] = True
            clone, split = clone & keep, split & keep
        n_clone, n_split = int(clone.sum()), int(split.sum())
        if n_clone:
            _append(params, optimizers, {k: params[k][clone] for k in PARAM_NAMES})
            split = torch.cat([split, torch.zeros(n_clone, dtype=torch.bool, device=split.device)])
        if n_split:
            scales = torch.exp(params["scales"][split])
            rots = quat_to_rotmat(params["quats"][split])  # samples R diag(s) z ~ N(0, R diag(s)^2 R^T), no factorisation
            noise = torch.randn(2, n_split, 3, device=scales.device)  # the device's generator (the CPU's on the CPU)
            samples = torch.einsum("nij,bnj->bni", rots, scales[None] * noise)
            new = {k: params[k][split].repeat(2, *[1] * (params[k].dim() - 1)) for k in PARAM_NAMES}
            new["means"] = (params["means"][split][None] + samples).reshape(-1, 3)
            new["scales"] = torch.log(scales / 1.6).repeat(2, 1)
            _remove(params, optimizers, split)
            _append(params, optimizers, new)
        return {"cloned": n_clone, "split": n_split}

    def _prune(self, params, optimizers, step: int) -> dict:
        prune = torch.sigmoid(params["opacities"]) < self.s.prune_opacity
        if self.s.reset_every > 0 and step > self.s.reset_every:
            prune |= torch.exp(params["scales"]).max(dim=-1).values > self.s.prune_scale3d * self.scene_scale
        if prune.all():  # never remove everything
            prune[torch.argmax(params["opacities"])] = False
        n = int(prune.sum())
        if n:
            _remove(params, optimizers, prune)
        return {"pruned": n}


def _swap(params, optimizers, name: str, value: torch.Tensor, state_fn) -> None:
    old = params[name]
    new = torch.nn.Parameter(value.detach().clone())
    opt = optimizers[name]
    state = opt.state.pop(old, None)
    if state is not None:
        for key in ("exp_avg", "exp_avg_sq"):
            if key in state:
                state[key] = state_fn(state[key])
        opt.state[new] = state
    opt.param_groups[0]["params"] = [new]
    params[name] = new


def _append(params, optimizers, new: dict) -> None:
    for k in PARAM_NAMES:
        _swap(params, optimizers, k, torch.cat([params[k].data, new[k].detach()]), lambda s, k=k: torch.cat([s, s.new_zeros(len(new[k]), *s.shape[1:])]))


def _remove(params, optimizers, mask: torch.Tensor) -> None:
    keep = ~mask
    for k in PARAM_NAMES:
        _swap(params, optimizers, k, params[k].data[keep], lambda s: s[keep])


def _replace(params, optimizers, values: dict, reset_state: bool) -> None:
    for k, v in values.items():
        _swap(params, optimizers, k, v, (lambda s: torch.zeros_like(s)) if reset_state else (lambda s: s))
