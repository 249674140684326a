"""Blur-aware Pose Refinement of one scene's blurry frames inside its frozen 3DGS model.

For each registered blurry frame with initial world-to-camera pose (R0, T0), optimise omega, dT with
``R = exp(omega) R0`` and ``T = T0 + dT`` (the paper's update) to minimise

    L = (1 - alpha) |S_4 - B_4|_1 + alpha |c - c0|_2

S is the render at the pose mapped by a per-frame colour model onto the blurry frame's exposure and white
balance (``colour_model``, gsrealblur.photometric: refitted in closed form on the low-passed pair at every
iteration, no gradient through the fit; also applied before the kernel estimate), B the (undistorted) blurry frame, _4 an area downsampling by 4, c the
intensity centroid of the blur kernel estimated between S and B (``bpr.kernel``) and c0 the kernel
window's centre, in full-resolution pixels. Either term can be switched off (the ablation). Renders are
made once per iteration at full resolution and area-downsampled for each term (x1/4 for the appearance
term, x``kernel_render_scale`` for the kernel). Splatting directly at 1/4 resolution is cheaper but not
equivalent: front-to-back compositing of many sub-pixel Gaussians per coarse pixel (plus the 0.3 px
low-pass) shifts colours towards the front-most Gaussians, so the loss is not zero at the true pose and
the optimum moves (measured: 2.3 px off on a synthetic plane with a sharp target, against 0.2 px for
full-resolution rendering); ``appearance_render_scale: 0.25`` keeps that option for speed. Adam with an exponential learning-rate decay; the best pose seen is kept;
NaN/Inf or a loss that grows past ``divergence_factor`` x the initial one stops the frame and flags it;
frames whose render covers less than ``min_coverage`` of the image are flagged and not refined.

Device: the frozen Gaussians, the blurry frame (read as uint8, made float on the device), the pose
parameters and every render live on ``device`` (auto = CUDA when available); the rasterizer is gsplat on
CUDA when it imports, else the project's (``backend``). The refined table records both per frame.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from ..config import settings_from_config
from ..geometry import camera_center, quat_to_rotmat, rotation_error_deg, rotmat_to_quat
from ..geometry.lie import so3_exp_torch, viewmat
from ..photometric import apply_colour, check_model, fit_lowpassed, gains, lowpass
from ..io import NAN_POSE, POSE_COLUMNS, POSES_REFINED_SCHEMA, atomic_path, read_image_uint8, uint8_to_float, write_table
from ..splat.gaussians import activated
from ..splat.ply import load_ply
from ..splat.rasterize import rasterize, visible_mask
from ..tensors import describe_device, pick_backend, pick_device, set_torch_threads
from .kernel import centroid, estimate_kernel, geometric_centre, kernel_stats

log = logging.getLogger(__name__)



@dataclass(frozen=True)
class BPRSettings:
    """Config key ``refine_bpr``."""

    alpha: float = 0.1  # weight of the centroid term
    # Intensity scale of the appearance L1 (a per-pixel mean): 255 puts it on the 0-255 scale the kernel's
    # lambda = 1e3 assumes. The centroid term is in full-resolution pixels. With 1.0 (intensities in [0, 1])
    # the centroid gradient is 100-2000x the appearance gradient on the demo and "both" behaves as "centroid".
    appearance_intensity_scale: float = 255.0
    appearance: bool = True  # include the appearance term (ablation switch)
    centroid: bool = True  # include the centroid term (ablation switch)
    iterations: int = 30
    lr_rotation: float = 9e-4  # radians
    lr_translation: float = 6e-4  # x scene scale
    lr_final_factor: float = 0.1
    downsample: int = 4
    appearance_render_scale: float = 1.0  # 1: render full, then area-downsample; < 1: splat directly at 1 / downsample (biased, see docs)
    kernel_render_scale: float = 0.5  # rounded to 1 / integer
    kernel_from_full_render: bool = True  # the kernel's S is the full render area-downsampled (not a direct low-res splat)
    kernel_size: int = 41  # at full resolution (odd); scaled with kernel_render_scale
    kernel_lambda: float = 1e3  # for intensities in [0, 255]
    kernel_threshold: float = 0.05
    # Colour model render -> blurry frame (gsrealblur.photometric), refitted every iteration on the
    # appearance images averaged over a further colour_fit_downsample x colour_fit_downsample blocks and
    # applied to the render in both terms: exposure / white-balance differences between the passes.
    colour_model: str = "gain_offset"  # none | gain_offset | affine
    colour_fit_downsample: int = 4
    min_coverage: float = 0.9
    divergence_factor: float = 3.0
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda
    backend: str = "auto"  # auto | torch | gsplat

    def __post_init__(self):
        check_model(self.colour_model, "refine_bpr.colour_model")

    @classmethod
    def from_config(cls, cfg: dict) -> "BPRSettings":
        return settings_from_config(cls, cfg, "refine_bpr")


@dataclass
class Camera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def K(self, scale: float = 1.0, device: torch.device | str = "cpu") -> torch.Tensor:
        return torch.tensor([[self.fx * scale, 0, self.cx * scale], [0, self.fy * scale, self.cy * scale], [0, 0, 1.0]], dtype=torch.float32, device=device)

    def size(self, scale: float = 1.0) -> tuple[int, int]:
        return max(1, int(round(self.width * scale))), max(1, int(round(self.height * scale)))


area_downsample = lowpass  # (H, W, C) -> (H // f, W // f, C) by averaging f x f blocks (gsrealblur.photometric)


class FrozenScene:
    """Trained Gaussians (no gradients) on ``device`` and the PINHOLE camera they were trained with.

    ``backend`` is the rasterizer actually used (``torch`` or ``gsplat``: see ``tensors.pick_backend``)."""

    def __init__(self, ply: str | Path, camera: Camera, backend: str = "torch", device: torch.device | str = "cpu"):
        raw = load_ply(ply)
        self.sh_degree = int(round((raw["shN"].shape[1] + 1) ** 0.5)) - 1
        self.device = torch.device(device)
        self.params = {k: v.to(self.device) for k, v in activated(raw).items()}
        self.camera = camera
        self.backend = backend

    def visible_from(self, viewmat: torch.Tensor, margin: float = 0.25) -> "FrozenScene":
        """A view of this scene restricted to the Gaussians whose splat reaches into the image of pose
        ``viewmat`` enlarged by ``margin`` x its size on each side (``splat.rasterize.visible_mask``: the
        renderer's own footprint, so a large Gaussian near the camera whose centre lies outside the view is
        kept). At ``viewmat`` it renders exactly what the whole scene renders; the margin keeps that true
        for the small moves of a refinement. BPR and the render stage both render through it."""
        cam, p = self.camera, self.params
        keep = visible_mask(p["means"], p["quats"], p["scales"], p["opacities"], viewmat.to(self.device), cam.K(1.0, self.device),
                            cam.width, cam.height, margin)
        sub = object.__new__(FrozenScene)
        sub.sh_degree, sub.camera, sub.backend, sub.device = self.sh_degree, self.camera, self.backend, self.device
        sub.params = {k: val[keep] for k, val in p.items()}
        return sub

    def render(self, viewmat: torch.Tensor, scale: float = 1.0, size: tuple[int, int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """sRGB render (H, W, 3) and coverage alpha (H, W) of the camera with intrinsics scaled by ``scale``.

        ``size`` (w, h) defaults to the scaled image size. Scaling K by s maps full-resolution pixel edges
        onto the scaled grid's edges, which is exactly the grid of an s = 1/n area downsampling."""
        w, h = size if size is not None else self.camera.size(scale)
        p = self.params
        K = self.camera.K(scale, self.device)
        colors, alphas, _ = rasterize(p["means"], p["quats"], p["scales"], p["opacities"], p["colors"], viewmat[None].to(self.device), K[None], w, h,
                                      sh_degree=self.sh_degree, backend=self.backend)
        return colors[0].clamp(0, 1), alphas[0, ..., 0]


class FrameObjective:
    """The BPR loss of one blurry frame as a function of (omega, dT)."""

    def __init__(self, scene: FrozenScene, blurry: torch.Tensor, rot0: torch.Tensor, t0: torch.Tensor, s: BPRSettings):
        self.device = scene.device
        rot0, t0, blurry = rot0.to(self.device), t0.to(self.device), blurry.to(self.device)
        self.s, self.rot0, self.t0 = s, rot0, t0
        self.scene = scene.visible_from(viewmat(rot0, t0))  # the pose moves little: render only what it sees
        # Each term compares the blurry frame area-downsampled by an integer factor n (cropped to a multiple
        # of n) with a render of the camera with K / n on exactly that grid, or a full render downsampled.
        self.blurry_app = area_downsample(blurry, s.downsample)
        self.app_scale = 1.0 / s.downsample if s.appearance_render_scale < 1.0 else 1.0
        k_factor = max(1, int(round(1.0 / s.kernel_render_scale)))
        self.k_scale = 1.0 / k_factor
        self.blurry_k = area_downsample(blurry, k_factor)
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
                render, alpha = area_downsample(render, self.s.downsample), area_downsample(alpha[..., None], self.s.downsample)[..., 0]
            h, w = min(render.shape[0], self.blurry_app.shape[0]), min(render.shape[1], self.blurry_app.shape[1])
            out["colour"] = self.fit_colour(render[:h, :w], alpha[:h, :w], self.blurry_app[:h, :w], self.colour_factor)
            if self.s.colour_model != "none":
                render = apply_colour(render, out["colour"])
            out["appearance"] = (render[:h, :w] - self.blurry_app[:h, :w]).abs().mean() * self.s.appearance_intensity_scale
            out["coverage"] = float((alpha > 0.5).float().mean())
        if self.use_centroid:
            if self.k_scale < 1.0 and (1.0 in renders or self.s.kernel_from_full_render):
                full, alpha_full = render_at(1.0)  # area-downsample the full render: exact, unlike a direct low-res splat
                factor = int(round(1.0 / self.k_scale))
                render_k, alpha_k = area_downsample(full, factor), area_downsample(alpha_full[..., None], factor)[..., 0]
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
            out.setdefault("coverage", float((alpha_k > 0.5).float().mean()))
        if self.use_app and self.use_centroid:
            out["loss"] = (1 - self.s.alpha) * out["appearance"] + self.s.alpha * out["centroid"]
        else:
            out["loss"] = out["appearance"] if self.use_app else out["centroid"]
        return out


def refine_frame(objective: FrameObjective, s: BPRSettings, scene_scale: float) -> dict:
    """Optimise one frame; returns the best pose and its diagnostics."""
    g = torch.Generator().manual_seed(s.seed)
    device = getattr(objective, "device", torch.device("cpu"))  # a wrapped objective (test hook) runs on the CPU
    omega = (torch.randn(3, generator=g) * 1e-6).to(device).requires_grad_()  # not exactly zero (see NOTES: NaNs); same draw on every device
    dt = torch.zeros(3, device=device, requires_grad=True)
    zero = torch.zeros(3, device=device)
    opt = torch.optim.Adam([{"params": [omega], "lr": s.lr_rotation}, {"params": [dt], "lr": s.lr_translation * scene_scale}], eps=1e-15)
    gamma = s.lr_final_factor ** (1.0 / max(1, s.iterations))
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma)
    flags: list[str] = []
    trace: list[float] = []
    with torch.no_grad():
        first = objective(zero, zero)
    init_loss = float(first["loss"])
    result = {"loss_initial": init_loss, "coverage": first["coverage"], "centroid_initial": float(first.get("centroid", float("nan")))}
    best = (init_loss, zero, zero, first)
    if first["coverage"] < s.min_coverage:
        flags.append("low_coverage")
        return {**result, "omega": best[1], "dt": best[2], "loss_final": init_loss, "centroid_final": result["centroid_initial"], "flags": flags, "iterations": 0, "trace": trace, "kernel": first.get("kernel")}
    it = 0
    for it in range(1, s.iterations + 1):
        opt.zero_grad(set_to_none=True)
        out = objective(omega, dt)
        loss = out["loss"]
        if not torch.isfinite(loss):
            flags.append("nan")
            break
        loss.backward()
        if not (torch.isfinite(omega.grad).all() and torch.isfinite(dt.grad).all()):
            flags.append("nan")
            break
        value = loss.item()
        trace.append(value)
        if value < best[0]:
            best = (value, omega.detach().clone(), dt.detach().clone(), out)
        if value > s.divergence_factor * init_loss:
            flags.append("diverged")
            break
        opt.step()
        sched.step()
    # evaluate the best pose once more (the stored one was before its step)
    with torch.no_grad():
        final = objective(best[1], best[2])
    return {**result, "omega": best[1], "dt": best[2], "loss_final": float(final["loss"]), "centroid_final": float(final.get("centroid", float("nan"))),
            "flags": flags, "iterations": it, "trace": trace, "kernel": final.get("kernel"), "colour": final.get("colour")}


def _progress_digest(poses_initial: pd.DataFrame, ply: str | Path, gate: dict, scene_scale: float, settings: BPRSettings, ran_on: str = "") -> str:
    """What the refined rows depend on: settings, scene scale, gate, the initial poses, the model file and
    the device and rasterizer that ran (``ran_on``): a CPU run's progress is not resumed on a GPU."""
    h = hashlib.sha256(json.dumps({"settings": asdict(settings), "scale": scene_scale, "gate": bool(gate.get("passed")), "ran_on": ran_on},
                                  sort_keys=True).encode())
    h.update(pd.util.hash_pandas_object(poses_initial.sort_values("index")[["index", "status", *POSE_COLUMNS]].fillna(0), index=False).values.tobytes())
    if gate.get("passed"):
        h.update(Path(ply).read_bytes())
    return h.hexdigest()[:16]


def _load_progress(path: Path | None, digest: str) -> dict[int, dict]:
    if path is None or not path.exists():
        return {}
    try:
        table = pq.read_table(path)
    except Exception as exc:  # a torn progress file: start over
        log.warning("ignoring unreadable BPR progress file %s (%s)", path, exc)
        return {}
    if (table.schema.metadata or {}).get(b"digest", b"").decode() != digest:
        log.info("BPR progress %s was written for other inputs or settings; starting over", path)
        return {}
    return {int(r["index"]): r for r in table.to_pylist()}


def _save_progress(path: Path, rows: list[dict], digest: str) -> None:
    table = pa.Table.from_pylist(rows, schema=POSES_REFINED_SCHEMA).replace_schema_metadata({"digest": digest})
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)


def refine_scene(scene: str, poses_initial: pd.DataFrame, cameras: pd.DataFrame, ply: str | Path, gate: dict, scene_scale: float, settings: BPRSettings,
                 out_path: str | Path, render_hook=None, progress_path: str | Path | None = None, num_threads: int = 1) -> pd.DataFrame:
    """Refine every registered blurry frame; write poses_refined.parquet (every frame, with status/flags).

    ``progress_path``: refined rows are saved there after every frame (with a digest of the inputs and
    settings); a killed run that is started again skips the frames already done and gives the same table.
    ``render_hook(index, objective)`` may wrap a frame's objective (a test hook to poison renders).
    ``num_threads``: torch's CPU threads (the job's granted threads)."""
    set_torch_threads(num_threads)
    device = pick_device(settings.device, "refine_bpr.device")
    backend = pick_backend(settings.backend, device, "refine_bpr.backend")
    log.info("scene %s: BPR on %s, rasterizer %s, %d torch threads", scene, describe_device(device), backend, torch.get_num_threads())
    progress_path = Path(progress_path) if progress_path is not None else None
    digest = _progress_digest(poses_initial, ply, gate, scene_scale, settings, f"{device.type}-{backend}") if progress_path is not None else ""
    previous = _load_progress(progress_path, digest)
    if previous:
        log.info("scene %s: resuming BPR, %d frames already refined (%s)", scene, len(previous), progress_path)
    cam = cameras.iloc[0]
    camera = Camera(int(cam.width), int(cam.height), float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy))
    frozen = FrozenScene(ply, camera, backend, device) if gate.get("passed") else None
    rows = []
    t_scene = time.perf_counter()
    todo = poses_initial.sort_values("index")
    n_reg = int((todo.status == "registered").sum())
    done = 0
    for _, fr in todo.iterrows():
        q0 = np.array([fr.qw, fr.qx, fr.qy, fr.qz])
        t0 = np.array([fr.tx, fr.ty, fr.tz])
        row = {"scene": scene, "index": int(fr["index"]), "name": fr["name"], **{f"{k}_init": v for k, v in zip(POSE_COLUMNS, [*q0, *t0])},
               "delta_rotation_deg": float("nan"), "delta_translation": float("nan"), "loss_initial": float("nan"), "loss_final": float("nan"),
               "centroid_offset_initial_px": float("nan"), "centroid_offset_final_px": float("nan"), "coverage": float("nan"), "iterations": 0,
               "seconds": 0.0, "kernel_magnitude_px": float("nan"), "kernel_orientation_deg": float("nan"), "loss_trace": [],
               "device": "", "backend": ""}
        if fr.status != "registered":
            rows.append({**row, "status": "skipped", "flags": "not_registered", **NAN_POSE})
            continue
        if frozen is None:
            rows.append({**row, "status": "skipped", "flags": "scene_gate_failed", **dict(zip(POSE_COLUMNS, [*q0, *t0]))})
            continue
        if int(fr["index"]) in previous:
            rows.append(previous[int(fr["index"])])
            done += 1
            continue
        t_frame = time.perf_counter()
        blurry = uint8_to_float(torch.from_numpy(read_image_uint8(fr.undistorted_path)).to(device))
        rot0 = torch.from_numpy(quat_to_rotmat(q0)).float()
        objective = FrameObjective(frozen, blurry, rot0, torch.from_numpy(t0).float(), settings)
        if render_hook is not None:
            objective = render_hook(int(fr["index"]), objective)
        res = refine_frame(objective, settings, scene_scale)
        rot, t = objective.pose(res["omega"], res["dt"])
        rot, t = rot.detach().cpu().double().numpy(), t.detach().cpu().double().numpy()
        stats = kernel_stats(res["kernel"]) if res.get("kernel") is not None else {}
        q = rotmat_to_quat(rot)
        flags = res["flags"]
        row.update(status="flagged" if flags else "refined", flags=" ".join(flags), qw=q[0], qx=q[1], qy=q[2], qz=q[3], tx=t[0], ty=t[1], tz=t[2],
                   delta_rotation_deg=rotation_error_deg(rot, quat_to_rotmat(q0)), delta_translation=float(np.linalg.norm(t - t0)),
                   loss_initial=res["loss_initial"], loss_final=res["loss_final"], centroid_offset_initial_px=res["centroid_initial"],
                   centroid_offset_final_px=res["centroid_final"], coverage=res["coverage"], iterations=res["iterations"],
                   seconds=time.perf_counter() - t_frame, kernel_magnitude_px=stats.get("magnitude_px", float("nan")),
                   kernel_orientation_deg=stats.get("orientation_deg", float("nan")), loss_trace=res["trace"],
                   device=describe_device(device), backend=backend)
        rows.append(row)
        done += 1
        if progress_path is not None:
            _save_progress(progress_path, [r for r in rows if r["status"] != "skipped"], digest)
        colour = "" if res.get("colour") is None or settings.colour_model == "none" else " colour gains " + "/".join(f"{g:.3f}" for g in gains(res["colour"])) + ","
        log.info("frame %s: %s loss %.4f -> %.4f, centroid %.2f -> %.2f px, dR %.3f deg,%s %d it, %.1f s (%d/%d)", fr["name"], row["status"] + (f" [{row['flags']}]" if flags else ""),
                 row["loss_initial"], row["loss_final"], row["centroid_offset_initial_px"], row["centroid_offset_final_px"], row["delta_rotation_deg"], colour, row["iterations"], row["seconds"], done, n_reg)
    table = write_table(pd.DataFrame(rows), out_path, POSES_REFINED_SCHEMA)
    if progress_path is not None:
        progress_path.unlink(missing_ok=True)
    secs = table.loc[table.status != "skipped", "seconds"]
    log.info("scene %s: %d refined, %d flagged, %d skipped in %.0f s (%.1f s per frame)", scene, (table.status == "refined").sum(), (table.status == "flagged").sum(),
             (table.status == "skipped").sum(), time.perf_counter() - t_scene, secs.mean() if len(secs) else 0.0)
    return table


def scene_scale_from_poses(sharp_poses: pd.DataFrame) -> float:
    """1.1 x the largest distance of a registered sharp camera from their mean (the 3DGS scene scale)."""
    ok = sharp_poses[sharp_poses.registered]
    rots = quat_to_rotmat(ok[["qw", "qx", "qy", "qz"]].to_numpy())
    centres = np.stack([camera_center(r, t) for r, t in zip(rots, ok[["tx", "ty", "tz"]].to_numpy())])
    return float(np.linalg.norm(centres - centres.mean(0), axis=1).max() * 1.1)
