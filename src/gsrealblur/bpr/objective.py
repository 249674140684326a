"""BPR's loss of one blurry frame as a function of the pose update (omega, dT), ``R = exp(omega) R0``,
``T = T0 + dT``: ``(1 - alpha) |S_4 - B_4|_1 + alpha |c - c0|_2`` (see ``bpr.refine`` for the terms)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from ..geometry import image_displacement_px, so3_exp
from ..geometry.lie import so3_exp_torch, viewmat
from ..photometric import apply_colour, fit_lowpassed, lowpass
from .kernel import centroid, estimate_kernel, geometric_centre
from .scene import FrozenScene
from .settings import BPRSettings


class FrameObjective:
    """The BPR loss of one blurry frame as a function of (omega, dT)."""

    def __init__(self, scene: FrozenScene, blurry: torch.Tensor, rot0: torch.Tensor, t0: torch.Tensor, s: BPRSettings):
        self.device = scene.device
        rot0, t0, blurry = rot0.to(self.device), t0.to(self.device), blurry.to(self.device)
        self.s, self.rot0, self.t0 = s, rot0, t0
        self.scene = scene.visible_from(viewmat(rot0, t0))  # the pose moves little: render only what it sees
        # Each term compares the blurry frame area-downsampled by an integer factor n (cropped to a multiple
        # of n) with a render of the camera with K / n on exactly that grid, or a full render downsampled.
        self.blurry_app = lowpass(blurry, s.downsample)
        self.app_scale = 1.0 / s.downsample if s.appearance_render_scale < 1.0 else 1.0
        k_factor = max(1, int(round(1.0 / s.kernel_render_scale)))
        self.k_scale = 1.0 / k_factor
        self.blurry_k = lowpass(blurry, k_factor)
        self.sizes = {self.app_scale: (self.blurry_app.shape[1], self.blurry_app.shape[0]) if self.app_scale < 1.0 else None,
                      self.k_scale: (self.blurry_k.shape[1], self.blurry_k.shape[0]) if self.k_scale < 1.0 else None}
        size = int(round(s.kernel_size * self.k_scale))
        self.kernel_size = size + 1 - size % 2
        self.use_app = s.appearance and (s.alpha < 1.0 or not s.centroid)
        self.use_centroid = s.centroid and (s.alpha > 0.0 or not s.appearance)
        self.colour_factor = max(1, int(s.colour_fit_downsample))

    def fit_colour(self, render: torch.Tensor, alpha: torch.Tensor, blurry: torch.Tensor, factor: int) -> torch.Tensor:
        """Colour coefficients render -> blurry at one resolution (no gradient through the fit)."""
        return fit_lowpassed(render.detach(), blurry, self.s.colour_model, factor, alpha.detach())

    def pose(self, omega: torch.Tensor, dt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return so3_exp_torch(omega) @ self.rot0, self.t0 + dt

    def pixel_steps(self) -> torch.Tensor:
        """``pixel_steps(scene, rot0, t0)`` of this frame (see there)."""
        return pixel_steps(self.scene, self.rot0, self.t0)

    def __call__(self, omega: torch.Tensor, dt: torch.Tensor) -> dict:
        rot, t = self.pose(omega, dt)
        vm = viewmat(rot, t)
        out = {}
        renders: dict[float, tuple[torch.Tensor, torch.Tensor]] = {}

        def render_at(scale: float):  # one render per distinct resolution
            if scale not in renders:
                renders[scale] = self.scene.render(vm, scale, self.sizes.get(scale))
            return renders[scale]

        if self.use_app:
            render, alpha = render_at(self.app_scale)
            if self.app_scale == 1.0:
                render, alpha = lowpass(render, self.s.downsample), lowpass(alpha[..., None], self.s.downsample)[..., 0]
            h, w = min(render.shape[0], self.blurry_app.shape[0]), min(render.shape[1], self.blurry_app.shape[1])
            out["colour"] = self.fit_colour(render[:h, :w], alpha[:h, :w], self.blurry_app[:h, :w], self.colour_factor)
            if self.s.colour_model != "none":
                render = apply_colour(render, out["colour"])
            out["appearance"] = (render[:h, :w] - self.blurry_app[:h, :w]).abs().mean() * self.s.appearance_intensity_scale
            out["coverage"] = (alpha > 0.5).float().mean()  # a 0-d tensor: no host read per iteration
        if self.use_centroid:
            if self.k_scale < 1.0 and (1.0 in renders or self.s.kernel_from_full_render):
                full, alpha_full = render_at(1.0)  # area-downsample the full render: exact, unlike a direct low-res splat
                factor = int(round(1.0 / self.k_scale))
                render_k, alpha_k = lowpass(full, factor), lowpass(alpha_full[..., None], factor)[..., 0]
            else:
                render_k, alpha_k = render_at(self.k_scale)
            if "colour" not in out:  # centroid term alone: fit at the kernel's resolution (same low-pass extent)
                k_factor = max(1, int(round(self.colour_factor * self.s.downsample * self.k_scale)))
                out["colour"] = self.fit_colour(render_k, alpha_k, self.blurry_k, k_factor)
            if self.s.colour_model != "none":
                render_k = apply_colour(render_k, out["colour"])
            kernel = estimate_kernel(render_k, self.blurry_k, self.kernel_size, self.s.kernel_lambda, self.s.kernel_threshold)
            offset = (centroid(kernel) - geometric_centre(kernel)) / self.k_scale  # full-resolution pixels
            out["centroid"] = offset.norm()
            out["kernel"] = kernel
            out.setdefault("coverage", (alpha_k > 0.5).float().mean())
        if self.use_app and self.use_centroid:
            out["loss"] = (1 - self.s.alpha) * out["appearance"] + self.s.alpha * out["centroid"]
        else:
            out["loss"] = out["appearance"] if self.use_app else out["centroid"]
        return out


def pixel_steps(scene: FrozenScene, rot0: torch.Tensor, t0: torch.Tensor, eps: float = 1e-4) -> torch.Tensor:
    """(6,) change of each pose parameter [omega_x, omega_y, omega_z, dT_x, dT_y, dT_z] (``R = exp(omega) R0``,
    ``T = T0 + dT``, camera axes) that moves the scene's Gaussians in view by 1 px on average: the units in
    which ``refine_bpr.step_px`` sizes the optimiser's steps, so that every direction moves the image alike
    (a rotation of 1e-3 rad and a translation of 1e-3 scene units move it by very different amounts)."""
    cam = scene.camera
    points = scene.params["means"].detach().double().cpu().numpy()
    rot0, t0 = rot0.detach().double().cpu().numpy(), t0.detach().double().cpu().numpy()
    steps = []
    for k in range(6):
        e = np.zeros(6)
        e[k] = eps
        moved = image_displacement_px(points, (rot0, t0), (so3_exp(e[:3]) @ rot0, t0 + e[3:]), cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
        steps.append(eps / moved if moved > 0 else float("nan"))
    return torch.tensor(steps, dtype=torch.float32)


def kernel_at(scene: FrozenScene, blurry: torch.Tensor, rot: torch.Tensor, t: torch.Tensor, settings: BPRSettings) -> dict:
    """BPR's centroid term at one pose, no optimisation: ``{"centroid": offset (full-resolution px), "kernel":
    (k, k) at kernel_render_scale}``, with ``settings``' kernel and colour model (whatever its model and terms)."""
    s = replace(settings, model="bpr", appearance=False, centroid=True, rolling_shutter_ms=0.0, rolling_shutter_range_ms=None)  # one pose: no read-out
    with torch.no_grad():
        zero = torch.zeros(3, device=scene.device)
        out = FrameObjective(scene, blurry, rot, t, s)(zero, zero)
    return {"centroid": float(out["centroid"]), "kernel": out["kernel"]}
