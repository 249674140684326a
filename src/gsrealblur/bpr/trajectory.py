"""The exposure-trajectory model (``refine_bpr.model: trajectory``; beyond the paper, as BAD-Gaussians and
Deblur-GS): the blurry frame is modelled as the mean, in linear RGB, of ``trajectory_samples`` renders along
a short camera path during the exposure, and the path is fitted to the frame.

The path is a Bézier curve of order ``trajectory_order`` (1: start and end pose; 2: also a middle control)
in the same update as BPR's, ``R(tau) = exp(omega(tau)) R0``, ``T(tau) = T0 + dT(tau)``, with
``(omega, dT)(tau) = sum_k b_k(tau) ctrl_k`` (Bernstein basis ``b_k``), sampled at the midpoints
``tau = (i + 0.5) / n``. The loss is ``|A(mean_i lin(S(tau_i)))_d - B_d|_1`` on the 0-255 scale: S the
full-resolution renders, ``lin`` sRGB -> linear RGB, the mean converted back to sRGB, ``A`` the per-frame
colour model (``refine_bpr.colour_model``, refitted at every loss evaluation, no gradient through the fit), and
``_d`` an area downsampling by ``trajectory_downsample``. Renders are made at full resolution and
downsampled (a direct low-resolution splat is biased, see ``bpr.refine``).

Start: the path is centred on the initial pose, straight, along the blur kernel estimated between the
render at that pose and the blurry frame (``bpr.objective.kernel_at``, so from the full render when
``kernel_from_full_render``, as BPR's kernel: its major axis and length, as a rotation about the camera's x
and y axes), so the optimiser starts from a path of the right length and direction (a path of zero length
is a saddle: the mean of renders at +/- a small offset does not change to first order).

The pose the sharp target is rendered at is the path's *mean pose* (chordal mean rotation and mean camera
centre of the samples), the pose a blurry frame's content is centred on; its mid pose (tau = 0.5) is also
returned.

The fit (``trajectory_solver``): ``lm`` (the default, ``bpr.levenberg``) takes Levenberg-Marquardt steps on the
residual image with a Jacobian from the renders themselves (:meth:`TrajectoryObjective.jacobian`: image-space
linearisation through each sample's expected depth), so one loss evaluation is ``trajectory_samples`` forward
renders and no backward pass; ``adam`` takes ``trajectory_iterations`` Adam steps of BPR's loop
(``bpr.optimise.minimise``), each ``trajectory_samples`` renders forward and backward.

Rolling shutter (``rolling_shutter_ms`` > 0, or the read-out estimated: ``rolling_shutter_range_ms``, the default):
the rows are read out top to bottom over that time while the path spans ``exposure_ms``; each row is seen at its
own path parameter ``tau_i + (row / H - 0.5) * rolling_shutter_ms / exposure_ms`` (the Bézier curve extends beyond
[0, 1]). ``rolling_shutter_model: warp`` (the default) renders each sample once and moves every row there to first
order through the render's depth (:meth:`TrajectoryObjective._warp_rows`); ``bands`` renders each of
``rolling_shutter_bands`` bands of rows at its centre row's parameter. Either way the centre row sees the path
itself and the target, at the path's mean pose, is the centre row's (as the demo's ground truth records it). With ``rolling_shutter_range_ms`` the read-out is a
parameter of the fit (solver lm), its size kept inside that range: the parameter vector is then the flattened
control points and the read-out's share of the exposure (:meth:`TrajectoryObjective.unpack`; signed, a negative
share being the read-out along the reversed path, since the start path's direction comes from a kernel that has
none), its Jacobian column the image change of every row moving along the path by its own share of the read-out.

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
from .levenberg import levenberg_marquardt
from .objective import kernel_at, pixel_steps
from .optimise import minimise, step_units
from .scene import FrozenScene
from .settings import BPRSettings


def bernstein(order: int, ts: torch.Tensor) -> torch.Tensor:
    """(n, order + 1) Bernstein basis of a Bézier curve at parameters ``ts`` (n,)."""
    return torch.stack([comb(order, k) * ts**k * (1 - ts) ** (order - k) for k in range(order + 1)], -1)


def bernstein_derivative(order: int, ts: torch.Tensor) -> torch.Tensor:
    """(n, order + 1) d/dtau of :func:`bernstein` at ``ts`` (n,): ``order (b_{k-1, order-1} - b_{k, order-1})``."""
    if order == 0:
        return torch.zeros(len(ts), 1, dtype=ts.dtype)
    lower = bernstein(order - 1, ts)
    zero = torch.zeros(len(ts), 1, dtype=ts.dtype)
    return order * (torch.cat([zero, lower], -1) - torch.cat([lower, zero], -1))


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
        # rolling shutter: the rows are rendered in bands, band b at the path's parameter tau_i + offset_b * readout
        # (readout: the read-out's share of the exposure, fixed or, with rolling_shutter_range_ms, fitted)
        cam = self.scene.camera
        self.readout_range = None
        if s.rolling_shutter_range_ms is not None and s.trajectory_solver == "lm":  # Adam fits with the read-out fixed
            self.readout_range = (s.rolling_shutter_range_ms[0] / s.exposure_ms, s.rolling_shutter_range_ms[1] / s.exposure_ms)
        readout = s.rolling_shutter_ms / s.exposure_ms if s.rolling_shutter_ms > 0 else 0.0
        if self.readout_range is not None:
            readout = min(max(readout, self.readout_range[0]), self.readout_range[1])
        self.readout = readout
        rolled = readout > 0 or self.readout_range is not None
        # warp: every row its own "band" (its own read-out time), all rows moved from the sample's one render
        self.warps = rolled and s.rolling_shutter_model == "warp"
        bands = (cam.height if self.warps else max(1, int(s.rolling_shutter_bands))) if rolled else 1
        self.band_height = -(-cam.height // bands)
        starts = list(range(0, cam.height, self.band_height))
        self.band_offsets = torch.tensor([(r0 + min(r0 + self.band_height, cam.height)) / 2.0 / cam.height - 0.5 for r0 in starts])  # (bands,)
        self.band_starts = starts
        self.band_basis, self.band_basis_d = self._band_bases(readout)
        rows = torch.arange(cam.height)
        self.row_band = (rows // self.band_height).to(self.device)  # (H,) the band of each row
        self.band_K = None  # (bands, 3, 3): each band a camera with cy moved; the warp renders no bands
        if not self.warps:
            band_K = [cam.K(1.0, self.device).clone() for _ in starts]
            for K, r0 in zip(band_K, starts):
                K[1, 2] -= r0
            self.band_K = torch.stack(band_K)

    def _band_bases(self, readout: float) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The Bernstein weights (n, bands, K + 1) of each sample's row bands for the read-out share ``readout``, and
        their derivatives along the path (the read-out's Jacobian column; None when the read-out is not estimated)."""
        n, order = len(self.ts), int(self.s.trajectory_order)
        taus = (self.ts[:, None] + self.band_offsets[None, :] * readout).reshape(-1)  # (n bands,)
        shape = (n, len(self.band_offsets), order + 1)
        derivative = bernstein_derivative(order, taus).reshape(shape).to(self.device) if self.estimates_readout else None
        return bernstein(order, taus).reshape(shape).to(self.device), derivative

    @property
    def estimates_readout(self) -> bool:
        return self.readout_range is not None

    def unpack(self, x: torch.Tensor) -> tuple[torch.Tensor, float]:
        """The control points (K + 1, 6) and the read-out share of a parameter vector: ``x`` itself and the fixed
        read-out, or, when the read-out is estimated, the flattened controls followed by the read-out share."""
        if not self.estimates_readout:
            return x, self.readout
        return x[:-1].reshape(-1, 6), float(x[-1])

    def project(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` with the size of its read-out share clamped into ``rolling_shutter_range_ms`` (unchanged without
        one). The share keeps its sign: a negative one is the same read-out along the reversed path (a blur kernel
        does not tell a path's direction, so the start path may run backwards; ``refine_path`` reports the size)."""
        if not self.estimates_readout:
            return x
        x = x.clone()
        sign = 1.0 if float(x[-1]) >= 0 else -1.0
        x[-1] = sign * x[-1].abs().clamp(*self.readout_range)
        return x

    def start(self) -> tuple[torch.Tensor, dict]:
        """Control points of the straight starting path along BPR's kernel at the initial pose (with the read-out
        share appended when it is estimated: :meth:`unpack`), and that kernel (``kernel_at``: ``centroid``, ``kernel``)."""
        cam, s = self.scene.camera, self.s
        initial = kernel_at(self.scene, self.blurry, self.rot0, self.t0, s)
        stats = kernel_stats(initial["kernel"])
        # the kernel is estimated at 1 / factor resolution; a uniform straight motion of length L has a
        # 2-sigma extent (kernel_stats' magnitude) of 4 L / sqrt(12)
        factor = max(1, int(round(1.0 / s.kernel_render_scale)))
        length = stats["magnitude_px"] * factor * sqrt(12.0) / 4.0
        ctrl = straight_path(length, stats["orientation_deg"], cam.fx, cam.fy, int(s.trajectory_order), self.t0).to(self.device)
        if self.estimates_readout:
            ctrl = torch.cat([ctrl.reshape(-1), torch.tensor([self.readout], dtype=ctrl.dtype, device=ctrl.device)])
        return ctrl, initial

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

    def band_poses(self, ctrl: torch.Tensor, band_basis: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Rotations (n, bands, 3, 3) and translations (n, bands, 3) each sample's row bands are rendered at
        (one band, the sample's pose, with a global shutter); ``band_basis`` (default: the fixed read-out's) from
        :meth:`_band_bases`."""
        offsets = (self.band_basis if band_basis is None else band_basis) @ ctrl  # (n, bands, 6)
        n, b = offsets.shape[:2]
        rots = torch.stack([so3_exp_torch(o) for o in offsets.reshape(-1, 6)[:, :3]]).reshape(n, b, 3, 3) @ self.rot0
        return rots, self.t0 + offsets[..., 3:]

    def render_samples(self, ctrl: torch.Tensor, depth: bool = False, band_basis: torch.Tensor | None = None):
        """The sample renders (n, H, W, 3), alphas (n, H, W) and, with ``depth``, expected depths (n, H, W) and the
        translation each row was rendered with (n, H, 3): each sample's row bands at their own read-out time
        (``rolling_shutter_model: warp``: each row moved there from the sample's render, :meth:`_warp_rows`)."""
        if self.warps:
            return self._warp_rows(ctrl, depth, self.band_basis if band_basis is None else band_basis)
        cam = self.scene.camera
        rots, ts = self.band_poses(ctrl, band_basis)
        n, b = rots.shape[:2]
        vms = torch.stack([viewmat(r, t) for r, t in zip(rots.reshape(-1, 3, 3), ts.reshape(-1, 3))])
        if b == 1:
            size = None
        else:
            size = (cam.width, self.band_height)
        if depth:
            colours, alphas, depths = self.scene.render_many_with_depth(vms, 1.0, size, self.band_K.repeat(n, 1, 1) if b > 1 else None)
        else:
            colours, alphas = self.scene.render_many(vms, 1.0, size, self.band_K.repeat(n, 1, 1) if b > 1 else None)
            depths = None

        def assemble(x):  # (n b, band_height, W, ...) -> (n, H, W, ...)
            x = x.reshape(n, b * self.band_height, *x.shape[2:]) if b > 1 else x
            return x[:, : cam.height]
        out = (assemble(colours), assemble(alphas))
        if depth:
            return (*out, assemble(depths), ts[:, self.row_band])
        return out

    def _warp_rows(self, ctrl: torch.Tensor, depth: bool, row_basis: torch.Tensor):
        """:meth:`render_samples` to first order in each row's pose offset: every sample rendered once at its own
        pose (tau_i), and each row r moved to its read-out pose, offset from the sample's by
        ``delta_r = (b(tau_i + offset_r readout) - b(tau_i)) . ctrl``: the scene point a pixel sees moves by
        ``du = M(u) delta_r`` (``pixel_motion_jacobian`` from the render's expected depth), so the row's image is the
        render sampled at ``u - du`` (bilinear; beyond the render's border its edge pixel, so rows moved in from outside
        the render count as covered). Where the render covers nothing the
        flow is taken at the covered pixels' mean depth, so that an edge moving into empty pixels is fetched there. Colour,
        coverage and depth are moved alike; the translations are the rows' own, as the band renders'."""
        cam = self.scene.camera
        rots, ts = self.poses(ctrl)
        vms = torch.stack([viewmat(r, t) for r, t in zip(rots, ts)])
        colours, alphas, depths = self.scene.render_many_with_depth(vms, 1.0)
        offsets = row_basis @ ctrl - (self.basis @ ctrl)[:, None, :]  # (n, H, 6): each row's pose offset from its sample's
        h, w = cam.height, cam.width
        ys, xs = torch.meshgrid(torch.arange(h, dtype=colours.dtype, device=colours.device) + 0.5,
                                torch.arange(w, dtype=colours.dtype, device=colours.device) + 0.5, indexing="ij")
        grids = []
        for i in range(len(vms)):
            # where nothing was splatted the flow takes the covered pixels' mean depth (a rotation's flow hardly depends
            # on depth), so that an edge moving into empty pixels is fetched there
            covered = alphas[i] > 0.5
            count = covered.sum()
            fill = torch.where(count > 0, (depths[i] * covered).sum() / count.clamp(min=1), 1.0)  # no host sync
            motion = pixel_motion_jacobian(torch.where(covered, depths[i], fill), ts[i], cam.fx, cam.fy, cam.cx, cam.cy)
            flow = torch.einsum("hwdp,hp->hwd", motion, offsets[i].to(colours))
            grids.append(torch.stack([(xs - flow[..., 0]) / w * 2 - 1, (ys - flow[..., 1]) / h * 2 - 1], -1))
        # depth moved alpha-weighted (then divided by the moved alpha): at a silhouette the empty side's 0 does not
        # pull an edge pixel's depth towards the camera
        stack = torch.cat([colours, alphas[..., None], (depths * alphas)[..., None]], -1).permute(0, 3, 1, 2)
        moved = torch.nn.functional.grid_sample(stack, torch.stack(grids), mode="bilinear", padding_mode="border", align_corners=False).permute(0, 2, 3, 1)
        out = (moved[..., :3], moved[..., 3])
        if depth:
            return (*out, moved[..., 4] / moved[..., 3].clamp(min=1e-6), self.t0 + (row_basis @ ctrl)[..., 3:])
        return out

    def _compare(self, renders: torch.Tensor, alphas: torch.Tensor) -> dict:
        """The samples' mean in linear RGB (H, W, 3), and on the loss's grid the mean back in sRGB through the
        colour model fitted to the frame (``mapped``, no gradient through the fit), the frame (``target``), the
        coverage (``alpha_low``) and the colour coefficients."""
        mean = srgb_to_linear_torch(renders).mean(0)
        blurred = linear_to_srgb_torch(mean)
        alpha = alphas.min(0).values
        low, alpha_low = lowpass(blurred, self.factor), lowpass(alpha[..., None], self.factor)[..., 0]
        h, w = min(low.shape[0], self.blurry_low.shape[0]), min(low.shape[1], self.blurry_low.shape[1])
        low, alpha_low, target = low[:h, :w], alpha_low[:h, :w], self.blurry_low[:h, :w]
        colour = fit_lowpassed(low.detach(), target, self.s.colour_model, max(1, self.colour_factor * self.s.downsample // self.factor), alpha_low.detach())
        mapped = apply_colour(low, colour) if self.s.colour_model != "none" else low
        return {"mean": mean, "mapped": mapped, "target": target, "alpha_low": alpha_low, "colour": colour}

    def __call__(self, ctrl: torch.Tensor) -> dict:
        if self.estimates_readout:
            raise ValueError("refine_bpr.rolling_shutter_range_ms: the read-out is estimated by the lm solver only (TrajectoryObjective.evaluate)")
        c = self._compare(*self.render_samples(ctrl))
        loss = (c["mapped"] - c["target"]).abs().mean() * self.s.appearance_intensity_scale
        return {"loss": loss, "colour": c["colour"], "coverage": (c["alpha_low"] > 0.5).float().mean()}  # a 0-d tensor: no host read per iteration

    @torch.no_grad()
    def evaluate(self, x: torch.Tensor) -> dict:
        """The loss at parameters ``x`` (:meth:`unpack`; as :meth:`__call__`, no gradient) with what :meth:`jacobian`
        needs kept: ``loss``, ``coverage``, ``colour``, ``residual`` (h, w, 3) on the loss's scale, and the renders."""
        ctrl, readout = self.unpack(x)
        bases = self._band_bases(readout) if self.estimates_readout else (self.band_basis, self.band_basis_d)
        renders, alphas, depths, ts = self.render_samples(ctrl, depth=True, band_basis=bases[0])
        c = self._compare(renders, alphas)
        residual = (c["mapped"] - c["target"]) * self.s.appearance_intensity_scale
        return {"loss": residual.abs().mean(), "colour": c["colour"], "coverage": (c["alpha_low"] > 0.5).float().mean(), "residual": residual,
                "alpha_low": c["alpha_low"], "renders": renders, "alphas": alphas, "depths": depths, "mean": c["mean"], "translations": ts,
                "mapped": c["mapped"], "ctrl": ctrl, "readout": readout, "band_basis": bases[0], "band_basis_d": bases[1]}

    @torch.no_grad()
    def jacobian(self, state: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """The Jacobian (h, w, 3, P) of :meth:`evaluate`'s residual with respect to the flattened control points
        (P = 6 (order + 1)), and the Jacobian (n, h, w, 2, P) of each sample's pixel motion, both on the loss's
        low-resolution grid. Each sample render is linearised in image space (``S(u - du) ~ S - grad S . du``,
        its pixel motion ``du`` from its expected depth: ``pixel_motion_jacobian``), carried through the mean
        in linear RGB, the sRGB curve, the area downsampling and the colour model (held fixed, as in the loss).
        With the read-out estimated, one more column (P + 1): each row moves along the path by its band's offset
        times the change of the read-out share, ``offset_b * sum_k b_k'(tau) ctrl_k`` per unit."""
        cam, f = self.scene.camera, self.factor
        n, k1 = self.basis.shape
        h, w = state["residual"].shape[:2]
        srgb_slope = linear_to_srgb_slope(state["mean"])  # (H, W, 3): d sRGB / d mean, at the mean
        j_low = torch.zeros(h, w, 3, k1, 6, dtype=state["residual"].dtype, device=state["residual"].device)
        estimate = self.estimates_readout
        j_readout = torch.zeros(h, w, 3, 1, dtype=j_low.dtype, device=j_low.device) if estimate else None
        motions = []
        for i in range(n):
            render = state["renders"][i]
            rows = state["band_basis"][i][self.row_band]  # (H, K + 1): each row's Bernstein weights (its read-out time)
            alpha = state["alphas"][i]
            # the expected depth means something wherever anything was splatted (an edge's faint pixels carry its
            # gradient); the motion of the stop test is the covered pixels' (alpha > 0.5, as the coverage)
            motion = pixel_motion_jacobian(state["depths"][i], state["translations"][i], cam.fx, cam.fy, cam.cx, cam.cy) * (alpha > 1e-3)[..., None, None]
            covered = (alpha > 0.5).to(render)
            slope = srgb_to_linear_slope(render) * ((render > 0) & (render < 1))
            j_render = -torch.einsum("hwcd,hwdp->hwcp", image_gradient(render) * slope[..., None], motion)  # (H, W, 3, 6): d lin(S_i) / d pose_i
            j_render = j_render * (srgb_slope / n)[..., None]  # through the mean and the sRGB curve
            mask_low = lowpass(covered[..., None], f)[:h, :w]  # (h, w, 1) covered share of each block
            per_sample = torch.zeros(h, w, 2, k1, 6, dtype=j_low.dtype, device=j_low.device)
            for k in range(k1):  # area-downsampled at once per control point: nothing (H, W, 3, P) is kept
                weight = rows[:, k, None, None, None]
                j_low[..., k, :] += lowpass((j_render * weight).reshape(*render.shape[:2], 18), f)[:h, :w].reshape(h, w, 3, 6)
                moved = lowpass((motion * weight * covered[..., None, None]).reshape(*render.shape[:2], 12), f)[:h, :w]
                per_sample[..., k, :] = (moved / mask_low.clamp(min=1e-6)).reshape(h, w, 2, 6)  # the mean over the covered pixels
            per_sample = per_sample.reshape(h, w, 2, k1 * 6)
            if estimate:  # each row's pose velocity along the path times its band's read-out offset: (H, 6) per unit of read-out share
                velocity = (state["band_basis_d"][i][self.row_band] @ state["ctrl"]) * self.band_offsets.to(render)[self.row_band][:, None]
                j_readout += lowpass(torch.einsum("hwcp,hp->hwc", j_render, velocity), f)[:h, :w, :, None]
                moved = lowpass((torch.einsum("hwdp,hp->hwd", motion, velocity) * covered[..., None]), f)[:h, :w]
                per_sample = torch.cat([per_sample, (moved / mask_low.clamp(min=1e-6))[..., None]], -1)
            motions.append(per_sample)
        j_low = j_low.reshape(h, w, 3, k1 * 6)
        if estimate:
            j_low = torch.cat([j_low, j_readout], -1)
        if self.s.colour_model != "none":
            a = state["colour"][:, :3].to(j_low)
            j_low = torch.einsum("cd,hwdp->hwcp", a, j_low)
            inside = ((state["mapped"] > 0) & (state["mapped"] < 1)).to(j_low)
            j_low = j_low * inside[..., None]
        return j_low * self.s.appearance_intensity_scale, torch.stack(motions)


def srgb_to_linear_slope(x: torch.Tensor) -> torch.Tensor:
    """d srgb_to_linear / dx at sRGB values ``x`` in [0, 1]."""
    return torch.where(x <= 0.04045, torch.full_like(x, 1 / 12.92), (2.4 / 1.055) * ((x.clamp(min=0.04045) + 0.055) / 1.055) ** 1.4)


def linear_to_srgb_slope(x: torch.Tensor) -> torch.Tensor:
    """d linear_to_srgb / dx at linear values ``x`` in [0, 1]."""
    return torch.where(x <= 0.0031308, torch.full_like(x, 12.92), (1.055 / 2.4) * x.clamp(min=0.0031308) ** (1 / 2.4 - 1))


def image_gradient(img: torch.Tensor) -> torch.Tensor:
    """(H, W, C, 2) central differences d img / d(x, y) of an (H, W, C) image (zero on the border)."""
    g = torch.zeros(*img.shape, 2, dtype=img.dtype, device=img.device)
    g[:, 1:-1, :, 0] = 0.5 * (img[:, 2:] - img[:, :-2])
    g[1:-1, :, :, 1] = 0.5 * (img[2:] - img[:-2])
    return g


def pixel_motion_jacobian(depth: torch.Tensor, t: torch.Tensor, fx: float, fy: float, cx: float, cy: float) -> torch.Tensor:
    """(H, W, 2, 6) d(u, v) / d[omega | dT] of the scene point each pixel sees (at ``depth``, camera z) when a
    camera with translation ``t`` ((3,), or (H, 3): one per row) is updated by ``R <- exp(omega) R``,
    ``T <- T + dT`` at omega = dT = 0: the point moves by ``omega x (p - t) + dT`` in camera coordinates.
    Pixel centres at (j + 0.5, i + 0.5)."""
    h, w = depth.shape
    ys, xs = torch.meshgrid(torch.arange(h, dtype=depth.dtype, device=depth.device) + 0.5,
                            torch.arange(w, dtype=depth.dtype, device=depth.device) + 0.5, indexing="ij")
    xn, yn, z = (xs - cx) / fx, (ys - cy) / fy, depth.clamp(min=1e-6)
    p = torch.stack([xn * z, yn * z, z], -1)
    q = p - (t.to(depth)[:, None, :] if t.dim() == 2 else t.to(depth))
    zero = torch.zeros_like(z)
    a = torch.stack([fx / z, zero, -fx * xn / z], -1)  # du / dp
    b = torch.stack([zero, fy / z, -fy * yn / z], -1)  # dv / dp
    du = torch.cat([torch.linalg.cross(q, a), a], -1)
    dv = torch.cat([torch.linalg.cross(q, b), b], -1)
    return torch.stack([du, dv], -2)


def refine_path(objective: TrajectoryObjective, s: BPRSettings, scene_scale: float) -> dict:
    """Fit one frame's path from its start (``TrajectoryObjective.start``) with ``trajectory_solver``: ``lm``
    (``bpr.levenberg``) or ``adam`` (BPR's loop, ``bpr.optimise.minimise``); either keeps the best path and flags
    NaN / low coverage (Adam also divergence). Returns the control points, the start and its kernel, the mean
    and mid poses and diagnostics (``stop``: why the fit ended)."""
    start, kernel_initial = objective.start()
    if s.trajectory_solver == "lm":
        out = levenberg_marquardt(objective, start, s.trajectory_evaluations, s, s.trajectory_min_step_px)
    else:
        # every control point's column moves by BPR's step of that pose parameter (step_px or the two learning
        # rates) x trajectory_lr_factor per Adam step
        units = step_units(lambda: pixel_steps(objective.scene, objective.rot0, objective.t0), s, scene_scale, start.device) * s.trajectory_lr_factor
        out = minimise(objective, start, units, s.trajectory_iterations, s)
    (ctrl, readout), first, final = objective.unpack(out["x"]), out["first"], out["final"]
    start = objective.unpack(start)[0]
    return {"ctrl": ctrl, "readout_ms": float(abs(readout)) * s.exposure_ms, "start": start, "kernel_initial": kernel_initial, "loss_initial": float(first["loss"]), "loss_final": float(final["loss"]),
            "coverage": float(first["coverage"]), "flags": out["flags"], "iterations": out["iterations"], "trace": out["trace"], "colour": final.get("colour"),
            "stop": out.get("stop", "flagged" if out["flags"] else "iterations"),
            "mean_pose": objective.mean_pose(ctrl), "mid_pose": objective.mid_pose(ctrl), "length_px": objective.length_px(ctrl)}
