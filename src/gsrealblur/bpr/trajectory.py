"""The exposure-trajectory model (``refine_bpr.model: trajectory``; beyond the paper, as BAD-Gaussians and
Deblur-GS): the blurry frame is modelled as the mean, in linear RGB, of ``trajectory_samples`` renders along
a short camera path during the exposure, and the path is fitted to the frame.

The path is a Bézier curve of order ``trajectory_order`` (1: start and end pose; 2: also a middle control)
in the same update as BPR's, ``R(tau) = exp(omega(tau)) R0``, ``T(tau) = T0 + dT(tau)``, with
``(omega, dT)(tau) = sum_k b_k(tau) ctrl_k`` (Bernstein basis ``b_k``), sampled at the midpoints
``tau = (i + 0.5) / n``. The loss is ``|A(mean_i lin(S(tau_i)))_d - B_d|_1`` on the 0-255 scale: S the
full-resolution renders, ``lin`` sRGB -> linear RGB, the mean converted back to sRGB, ``A`` the per-frame
colour model (``refine_bpr.colour_model``, refitted every iteration, no gradient through the fit), and
``_d`` an area downsampling by ``trajectory_downsample``. Renders are made at full resolution and
downsampled (a direct low-resolution splat is biased, see ``bpr.refine``).

Start: the path is centred on the initial pose, straight, along the blur kernel estimated between the
render at that pose and the blurry frame (``bpr.objective.kernel_at``, so from the full render when
``kernel_from_full_render``, as BPR's kernel: its major axis and length, as a rotation about the camera's x
and y axes), so the optimiser starts from a path of the right length and direction (a path of zero length
is a saddle: the mean of renders at +/- a small offset does not change to first order).

The pose the sharp target is rendered at is the path's *mean pose* (chordal mean rotation and mean camera
centre of the samples), the pose a blurry frame's content is centred on; its mid pose (tau = 0.5) is also
returned. Cost: ``trajectory_samples`` full renders (forward and backward) per iteration.

Recorded as BPR's rows (``bpr.refine``): ``loss_initial`` / ``loss_final`` are this model's loss of the start
and the fitted path (not comparable with BPR's values); the centroid offsets and kernel statistics are BPR's
kernel (``bpr.objective.kernel_at``) at the initial pose (the one the start path is read from) and at the
mean pose; a frame is ``low_coverage`` when the pixels every sample's render covers fall under ``min_coverage``.
"""

from __future__ import annotations

from math import comb, sqrt

import numpy as np
import torch

from ..geometry import image_displacement_px, mean_pose
from ..geometry.lie import so3_exp_torch, viewmat
from ..photometric import apply_colour, fit_lowpassed, linear_to_srgb_torch, lowpass, srgb_to_linear_torch
from .kernel import kernel_stats
from .objective import kernel_at, pixel_steps
from .optimise import minimise, step_units
from .scene import FrozenScene
from .settings import BPRSettings


def bernstein(order: int, ts: torch.Tensor) -> torch.Tensor:
    """(n, order + 1) Bernstein basis of a Bézier curve at parameters ``ts`` (n,)."""
    return torch.stack([comb(order, k) * ts**k * (1 - ts) ** (order - k) for k in range(order + 1)], -1)


def straight_path(length_px: float, orientation_deg: float, fx: float, fy: float, order: int, t0: torch.Tensor | None = None) -> torch.Tensor:
    """Control points (order + 1, 6) of a straight path through zero whose image motion is ``length_px`` long
    along ``orientation_deg`` (x right, y down), as a rotation about the camera's x and y axes (the image of a
    rotation by omega_y moves by fx omega_y in x, by omega_x by -fy omega_x in y). In the update
    ``R = exp(omega) R0``, ``T = T0 + dT`` a rotation alone turns the camera about the world origin; with the
    pose's ``t0`` each control also gets ``dT = omega x T0`` (first order of ``(exp(omega) - I) T0``), so the
    camera turns about its own centre."""
    theta = np.deg2rad(orientation_deg)
    du, dv = 0.5 * length_px * np.cos(theta), 0.5 * length_px * np.sin(theta)
    omega = torch.tensor([-dv / fy, du / fx, 0.0], dtype=torch.float32)
    dt = torch.linalg.cross(omega, t0.detach().float().cpu()) if t0 is not None else torch.zeros(3)
    half = torch.cat([omega, dt])
    return torch.stack([(-1 + 2 * k / order) * half for k in range(order + 1)])


class TrajectoryObjective:
    """The trajectory model's loss of one blurry frame as a function of the path's control points (K + 1, 6):
    [omega | dT] per control, ``R = exp(omega) R0``, ``T = T0 + dT``."""

    def __init__(self, scene: FrozenScene, blurry: torch.Tensor, rot0: torch.Tensor, t0: torch.Tensor, s: BPRSettings):
        self.device = scene.device
        self.s = s
        self.rot0, self.t0 = rot0.to(self.device), t0.to(self.device)
        self.scene = scene.visible_from(viewmat(self.rot0, self.t0))
        self.blurry = blurry.to(self.device)
        self.factor = max(1, int(s.trajectory_downsample))
        self.blurry_low = lowpass(self.blurry, self.factor)
        n = max(1, int(s.trajectory_samples))
        self.ts = (torch.arange(n, dtype=torch.float32) + 0.5) / n
        self.basis = bernstein(int(s.trajectory_order), self.ts).to(self.device)
        self.colour_factor = max(1, int(s.colour_fit_downsample))

    def start(self) -> tuple[torch.Tensor, dict]:
        """Control points of the straight starting path along BPR's kernel at the initial pose, and that
        kernel (``kernel_at``: ``centroid``, ``kernel``)."""
        cam, s = self.scene.camera, self.s
        initial = kernel_at(self.scene, self.blurry, self.rot0, self.t0, s)
        stats = kernel_stats(initial["kernel"])
        # the kernel is estimated at 1 / factor resolution; a uniform straight motion of length L has a
        # 2-sigma extent (kernel_stats' magnitude) of 4 L / sqrt(12)
        factor = max(1, int(round(1.0 / s.kernel_render_scale)))
        length = stats["magnitude_px"] * factor * sqrt(12.0) / 4.0
        return straight_path(length, stats["orientation_deg"], cam.fx, cam.fy, int(s.trajectory_order), self.t0).to(self.device), initial

    def poses(self, ctrl: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Rotations (n, 3, 3) and translations (n, 3) of the path's samples."""
        offsets = self.basis @ ctrl  # (n, 6)
        rots = torch.stack([so3_exp_torch(o) for o in offsets[:, :3]]) @ self.rot0
        return rots, self.t0 + offsets[:, 3:]

    def mean_pose(self, ctrl: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """The path's mean pose (chordal mean rotation, mean camera centre of the samples), world-to-camera."""
        rots, ts = (x.detach().cpu().double().numpy() for x in self.poses(ctrl))
        return mean_pose(rots, ts)

    def mid_pose(self, ctrl: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """The path's pose at tau = 0.5."""
        order = int(self.s.trajectory_order)
        offset = (bernstein(order, torch.tensor([0.5])).to(ctrl) @ ctrl)[0]
        rot = so3_exp_torch(offset[:3]) @ self.rot0
        return rot.detach().cpu().double().numpy(), (self.t0 + offset[3:]).detach().cpu().double().numpy()

    def length_px(self, ctrl: torch.Tensor) -> float:
        """Blur length (px) of the path: the mean image displacement of the Gaussians in view between
        consecutive samples, summed (scaled from the samples' span to the whole exposure)."""
        rots, ts = (x.detach().cpu().double().numpy() for x in self.poses(ctrl))
        cam, points = self.scene.camera, self.scene.params["means"].detach().double().cpu().numpy()
        steps = [image_displacement_px(points, (rots[k], ts[k]), (rots[k + 1], ts[k + 1]), cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
                 for k in range(len(rots) - 1)]
        return float(np.nansum(steps) * len(rots) / max(1, len(rots) - 1))

    def __call__(self, ctrl: torch.Tensor) -> dict:
        rots, ts = self.poses(ctrl)
        vms = torch.stack([viewmat(r, t) for r, t in zip(rots, ts)])
        renders, alphas = self.scene.render_many(vms)
        blurred = linear_to_srgb_torch(srgb_to_linear_torch(renders).mean(0))
        alpha = alphas.min(0).values
        low, alpha_low = lowpass(blurred, self.factor), lowpass(alpha[..., None], self.factor)[..., 0]
        h, w = min(low.shape[0], self.blurry_low.shape[0]), min(low.shape[1], self.blurry_low.shape[1])
        low, alpha_low, target = low[:h, :w], alpha_low[:h, :w], self.blurry_low[:h, :w]
        colour = fit_lowpassed(low.detach(), target, self.s.colour_model, max(1, self.colour_factor * self.s.downsample // self.factor), alpha_low.detach())
        if self.s.colour_model != "none":
            low = apply_colour(low, colour)
        loss = (low - target).abs().mean() * self.s.appearance_intensity_scale
        return {"loss": loss, "colour": colour, "coverage": (alpha_low > 0.5).float().mean()}  # a 0-d tensor: no host read per iteration


def refine_path(objective: TrajectoryObjective, s: BPRSettings, scene_scale: float) -> dict:
    """Fit one frame's path from its start (``TrajectoryObjective.start``) with BPR's loop
    (``bpr.optimise.minimise``: Adam, best path kept, NaN / divergence / low coverage flagged); returns the
    control points, the start and its kernel, the mean and mid poses and diagnostics."""
    start, kernel_initial = objective.start()
    # every control point's column moves by BPR's step of that pose parameter (step_px or the two learning
    # rates) x trajectory_lr_factor per Adam step
    units = step_units(lambda: pixel_steps(objective.scene, objective.rot0, objective.t0), s, scene_scale, start.device) * s.trajectory_lr_factor
    out = minimise(objective, start, units, s.trajectory_iterations, s)
    ctrl, first, final = out["x"], out["first"], out["final"]
    return {"ctrl": ctrl, "start": start, "kernel_initial": kernel_initial, "loss_initial": float(first["loss"]), "loss_final": float(final["loss"]),
            "coverage": float(first["coverage"]), "flags": out["flags"], "iterations": out["iterations"], "trace": out["trace"], "colour": final.get("colour"),
            "mean_pose": objective.mean_pose(ctrl), "mid_pose": objective.mid_pose(ctrl), "length_px": objective.length_px(ctrl)}
