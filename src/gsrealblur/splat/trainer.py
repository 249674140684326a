"""3DGS training on the undistorted sharp frames, held-out evaluation and the scene gate.

One config object (:class:`TrainSettings`, config key ``train_3dgs``), one readable loop (after gsplat's
``simple_trainer.py``): random training view per step, render, 0.8 L1 + 0.2 (1 - SSIM), per-parameter
Adam, adaptive density control, SH degree raised on a schedule. Held-out frames (every n-th sharp
frame, see extract) are never trained on; their PSNR/SSIM decide the scene gate. Renders happen in the
SfM frame: no normalisation of the world, so poses and the PLY share COLMAP's coordinates.
Images are sRGB in [0, 1]. A checkpoint is written every ``checkpoint_every`` steps; a rerun with the
same settings resumes from it.

Device and memory: the Gaussians, their optimisers and every per-step tensor live on the stage's device
(``device``: auto = CUDA when available); the rasterizer is gsplat on CUDA when it imports, else the
project's torch rasterizer (``backend``). The training frames stay on the host as uint8 (H, W, 3) and one
frame at a time becomes float32 on the device (on CUDA through one page-locked staging buffer, not by
pinning every frame: torch's pinned allocator rounds each block up to a power of two): host memory grows
by one byte per pixel and channel of each frame, not four.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pycolmap
import torch

from ..config import settings_from_config
from ..geometry.lie import camera_center_torch, scene_scale_torch
from ..io import HOLDOUT_SCHEMA, SPLAT_TRAIN_LOG_SCHEMA, atomic_path, read_image_uint8, uint8_to_float, write_image, write_table
from ..sfm.model import cam_from_world
from ..tensors import describe_device, pick_backend, pick_device, set_torch_threads
from .gaussians import PARAM_NAMES, activated, init_from_points
from .losses import photometric_loss, psnr, ssim
from .ply import save_ply
from .rasterize import rasterize
from .strategy import DensifySettings, DensifyStrategy

log = logging.getLogger(__name__)


class TrainingError(RuntimeError):
    """3DGS cannot be trained on a scene; the message names the scene and the cause."""


@dataclass(frozen=True)
class TrainSettings:
    """Config key ``train_3dgs``."""

    max_steps: int = 1500
    sh_degree: int = 1
    sh_degree_interval: int = 500
    init_opacity: float = 0.1
    init_scale: float = 1.0
    ssim_lambda: float = 0.2
    means_lr: float = 1.6e-4  # x scene scale, decays exponentially to means_lr_final_factor x
    means_lr_final_factor: float = 0.01
    scales_lr: float = 5e-3
    opacities_lr: float = 5e-2
    quats_lr: float = 1e-3
    sh0_lr: float = 2.5e-3
    shN_lr: float = 2.5e-3 / 20
    densify: DensifySettings = field(default_factory=DensifySettings)
    gate_psnr: float = 28.0  # scenes whose mean held-out PSNR is below this are discarded (paper: 36 dB after 30k steps)
    eval_every: int = 500
    checkpoint_every: int = 250
    log_every: int = 50
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda
    backend: str = "auto"  # auto | torch | gsplat
    pin_frames: bool = True  # on CUDA, copy frames to the device through one page-locked staging buffer

    @classmethod
    def from_config(cls, cfg: dict) -> "TrainSettings":
        cfg = dict(cfg)
        dens = settings_from_config(DensifySettings, cfg.pop("densify", {}), "train_3dgs.densify")
        return settings_from_config(cls, cfg, "train_3dgs", densify=dens)

    def digest(self) -> str:
        from ..config import settings_digest

        return settings_digest(self)


@dataclass
class View:
    name: str
    index: int
    image: torch.Tensor  # (H, W, 3) uint8 sRGB, on the host
    viewmat: torch.Tensor  # (4, 4) world-to-camera
    K: torch.Tensor  # (3, 3)

    def target(self, device: torch.device, staging: torch.Tensor | None = None) -> torch.Tensor:
        """The frame as float32 sRGB [0, 1] (H, W, 3) on ``device`` (on the CPU bit-identical to
        ``io.read_image``). ``staging``: a page-locked uint8 buffer of the frame's shape to copy through."""
        image = self.image
        if staging is not None and device.type == "cuda" and staging.shape == image.shape:
            image = staging.copy_(image)
        return uint8_to_float(image.to(device))  # a blocking copy: the staging buffer is free again afterwards


@dataclass
class SceneData:
    train: list[View]
    holdout: list[View]
    points: np.ndarray
    colors: np.ndarray
    width: int
    height: int
    scene_scale: float

    def host_bytes(self) -> int:
        """Bytes of the frames held on the host (uint8)."""
        return sum(v.image.numel() * v.image.element_size() for v in self.train + self.holdout)


def scene_data_digest(data: SceneData) -> str:
    """What a checkpoint was trained on: SfM points and colours, every view's name, pose, intrinsics and pixels.

    A checkpoint of the same settings but other data (the scene was reconstructed again) is not resumed."""
    h = hashlib.sha256()
    for arr in (data.points, data.colors):
        h.update(np.ascontiguousarray(arr).tobytes())
    for split, views in (("train", data.train), ("holdout", data.holdout)):
        for v in views:
            h.update(f"{split}:{v.name}:{v.index}".encode())
            for t in (v.viewmat, v.K, v.image):
                h.update(t.contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def load_scene(sfm_dir: str | Path, sharp_poses: pd.DataFrame, scene: str) -> SceneData:
    """Undistorted PINHOLE model + images; the held-out split from ``sharp_poses``."""
    und = Path(sfm_dir) / "undistorted"
    rec = pycolmap.Reconstruction(str(und / "sparse"))
    held = dict(zip(sharp_poses.name, sharp_poses.held_out))
    index = dict(zip(sharp_poses.name, sharp_poses["index"]))
    train, holdout = [], []
    for image_id in sorted(rec.reg_image_ids(), key=lambda i: rec.images[i].name):  # views in frame-name order, whatever the ids
        img = rec.images[image_id]
        cam = rec.cameras[img.camera_id]
        cfw = cam_from_world(img)
        viewmat = torch.eye(4)
        viewmat[:3] = torch.from_numpy(np.asarray(cfw.matrix())).float()
        K = torch.tensor([[cam.focal_length_x, 0, cam.principal_point_x], [0, cam.focal_length_y, cam.principal_point_y], [0, 0, 1]], dtype=torch.float32)
        view = View(img.name, int(index.get(img.name, -1)), torch.from_numpy(read_image_uint8(und / "images" / img.name)), viewmat, K)
        (holdout if held.get(img.name, False) else train).append(view)
    if not train:
        raise TrainingError(f"scene '{scene}': no registered training frames in {und}")
    if not rec.points3D:
        raise TrainingError(f"scene '{scene}': the SfM model has no 3D points to initialise from")
    pts = np.array([p.xyz for p in rec.points3D.values()])
    cols = np.array([p.color for p in rec.points3D.values()], dtype=np.float32) / 255.0
    scale = scene_scale_torch(torch.stack([camera_center_torch(v.viewmat[:3, :3], v.viewmat[:3, 3]) for v in train]))
    h, w = train[0].image.shape[:2]
    return SceneData(train, holdout, pts, cols, w, h, max(scale, 1e-6))


class Trainer:
    def __init__(self, data: SceneData, settings: TrainSettings, scene: str):
        self.data, self.s, self.scene = data, settings, scene
        self.device = pick_device(settings.device, "train_3dgs.device")
        self.backend = pick_backend(settings.backend, self.device, "train_3dgs.backend")
        self._data_digest: str | None = None
        self.staging = (torch.empty(data.height, data.width, 3, dtype=torch.uint8).pin_memory()
                        if self.device.type == "cuda" and settings.pin_frames else None)
        torch.manual_seed(settings.seed)
        init = init_from_points(data.points, data.colors, settings.sh_degree, settings.init_opacity, settings.init_scale)
        self.params = torch.nn.ParameterDict({k: torch.nn.Parameter(v.detach().to(self.device)) for k, v in init.items()})
        lrs = {"means": settings.means_lr * data.scene_scale, "quats": settings.quats_lr, "scales": settings.scales_lr,
               "opacities": settings.opacities_lr, "sh0": settings.sh0_lr, "shN": settings.shN_lr}
        self.base_lr = lrs
        self.optimizers = {k: torch.optim.Adam([self.params[k]], lr=lrs[k], eps=1e-15) for k in PARAM_NAMES}
        self.strategy = DensifyStrategy(settings.densify, data.scene_scale)
        self.generator = torch.Generator().manual_seed(settings.seed)
        self.order: list[int] = []
        self.step = 0
        self.log_rows: list[dict] = []
        self._pending_losses: list[tuple[dict, torch.Tensor]] = []  # (log row, its loss still on the device)
        self.elapsed = 0.0

    # ------------------------------------------------------------------ checkpoints
    def checkpoint_digest(self) -> str:
        if self._data_digest is None:
            self._data_digest = scene_data_digest(self.data)
        return f"{self.s.digest()}-{self._data_digest}-{self.device.type}-{self.backend}"  # resume where it was trained

    def state_dict(self) -> dict:
        return {
            "digest": self.checkpoint_digest(), "step": self.step, "elapsed": self.elapsed,
            "params": {k: v.detach() for k, v in self.params.items()},
            "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()},
            "strategy": self.strategy.state_dict(), "generator": self.generator.get_state(),
            "torch_rng": torch.get_rng_state(), "device_rng": self._device_rng_state(), "order": torch.tensor(self.order, dtype=torch.long),
            "log": {k: torch.tensor([r[k] if r[k] is not None else float("nan") for r in self.log_rows], dtype=torch.float64) for k in SPLAT_TRAIN_LOG_SCHEMA.names},
        }

    def _device_rng_state(self) -> torch.Tensor:
        """The CUDA generator's state (densification samples on the device); empty on the CPU."""
        return torch.cuda.get_rng_state(self.device) if self.device.type == "cuda" else torch.zeros(0, dtype=torch.uint8)

    def save_checkpoint(self, path: Path) -> None:
        self.read_losses()  # every step's loss in the log (and none that is not finite kept)
        with atomic_path(path) as tmp:
            torch.save(self.state_dict(), tmp)

    def load_checkpoint(self, path: Path) -> bool:
        """Resume from ``path`` when it holds a checkpoint of these settings; False otherwise."""
        if not path.exists():
            return False
        try:
            state = torch.load(path, weights_only=True, map_location=self.device)
        except Exception as exc:  # a truncated checkpoint: start over
            log.warning("ignoring unreadable checkpoint %s (%s)", path, exc)
            return False
        if state.get("digest") != self.checkpoint_digest():
            log.info("checkpoint %s was written with other settings or scene data; starting over", path)
            return False
        for k in PARAM_NAMES:
            self.params[k] = torch.nn.Parameter(state["params"][k].clone())
            self.optimizers[k] = torch.optim.Adam([self.params[k]], lr=self.base_lr[k], eps=1e-15)
            self.optimizers[k].load_state_dict(state["optimizers"][k])
        self.strategy.load_state_dict(state["strategy"])
        self.generator.set_state(state["generator"].cpu())
        torch.set_rng_state(state["torch_rng"].cpu())
        if self.device.type == "cuda" and state.get("device_rng") is not None and state["device_rng"].numel():
            torch.cuda.set_rng_state(state["device_rng"].cpu(), self.device)
        self.order = state["order"].tolist()
        self.step, self.elapsed = int(state["step"]), float(state["elapsed"])
        cols = state["log"]
        self.log_rows = [
            {k: (None if k == "holdout_psnr" and np.isnan(cols[k][i].item()) else (int(cols[k][i]) if k in ("step", "num_gaussians") else float(cols[k][i]))) for k in SPLAT_TRAIN_LOG_SCHEMA.names}
            for i in range(len(cols["step"]))
        ]
        log.info("resumed %s from step %d", self.scene, self.step)
        return True

    # ------------------------------------------------------------------ rendering
    def render(self, view: View, sh_degree: int | None = None) -> tuple[torch.Tensor, torch.Tensor, dict]:
        p = activated(self.params)
        deg = self.s.sh_degree if sh_degree is None else sh_degree
        colors, alphas, meta = rasterize(
            p["means"], p["quats"], p["scales"], p["opacities"], p["colors"], view.viewmat[None].to(self.device), view.K[None].to(self.device),
            self.data.width, self.data.height, sh_degree=deg, backend=self.backend,
        )
        return colors[0], alphas[0], meta

    @torch.no_grad()
    def evaluate(self) -> pd.DataFrame:
        rows = []
        for view in self.data.holdout:
            render, _, _ = self.render(view)
            a = render.clamp(0, 1).permute(2, 0, 1)[None]
            b = view.target(self.device, self.staging).permute(2, 0, 1)[None]
            rows.append({"scene": self.scene, "index": view.index, "name": view.name, "psnr": float(psnr(a, b)), "ssim": float(ssim(a, b))})
        return pd.DataFrame(rows, columns=HOLDOUT_SCHEMA.names)

    # ------------------------------------------------------------------ training
    def next_view(self) -> View:
        if not self.order:
            self.order = torch.randperm(len(self.data.train), generator=self.generator).tolist()
        return self.data.train[self.order.pop()]

    def read_losses(self) -> list[float]:
        """The losses of the steps since the last read, in one device-to-host copy, written into their log rows;
        a :class:`TrainingError` at the first that is not finite."""
        if not self._pending_losses:
            return []
        values = torch.stack([loss for _, loss in self._pending_losses]).tolist()
        rows = [row for row, _ in self._pending_losses]
        self._pending_losses = []
        for row, value in zip(rows, values):
            if not math.isfinite(value):
                raise TrainingError(f"scene '{self.scene}': loss became {value} at step {row['step'] - 1}; lower the learning rates")
            row["loss"] = value
        return values

    def train(self, checkpoint: Path | None = None) -> None:
        """Train to ``max_steps``. The losses stay on the device until the next log line, evaluation, checkpoint
        or the end (one read for all of them, no host sync per step); a non-finite one then stops training with
        a :class:`TrainingError` naming its step, before a checkpoint could keep it."""
        s = self.s
        gamma = s.means_lr_final_factor ** (1.0 / max(1, s.max_steps))
        t_last, window = time.perf_counter(), []
        start_step = self.step
        while self.step < s.max_steps:
            t0 = time.perf_counter()
            step = self.step
            view = self.next_view()
            sh_deg = min(step // max(1, s.sh_degree_interval), s.sh_degree)
            render, _, meta = self.render(view, sh_deg)
            self.strategy.step_pre_backward(meta)
            loss = photometric_loss(render.permute(2, 0, 1)[None], view.target(self.device, self.staging).permute(2, 0, 1)[None], s.ssim_lambda)
            loss.backward()
            for k, opt in self.optimizers.items():
                if k == "means":
                    opt.param_groups[0]["lr"] = self.base_lr["means"] * gamma**step
                opt.step()
                opt.zero_grad(set_to_none=True)
            self.strategy.step_post_backward(self.params, self.optimizers, meta, step + 1)
            self.step += 1
            self.elapsed += time.perf_counter() - t0
            row = {"step": self.step, "elapsed_s": self.elapsed, "loss": None, "num_gaussians": int(self.params["means"].shape[0]), "holdout_psnr": None}
            self.log_rows.append(row)
            self._pending_losses.append((row, loss.detach()))
            evaluate = self.step % s.eval_every == 0 or self.step == s.max_steps
            saving = checkpoint is not None and s.checkpoint_every > 0 and self.step % s.checkpoint_every == 0 and self.step < s.max_steps
            if evaluate or saving or self.step % s.log_every == 0:
                window += self.read_losses()
            if evaluate and self.data.holdout:
                row["holdout_psnr"] = float(self.evaluate().psnr.mean())
            if self.step % s.log_every == 0 or row["holdout_psnr"] is not None:
                rate = len(window) / max(1e-9, time.perf_counter() - t_last)
                extra = f", held-out PSNR {row['holdout_psnr']:.2f} dB" if row["holdout_psnr"] is not None else ""
                log.info("step %d/%d  %.2f steps/s  loss %.4f  %d Gaussians%s", self.step, s.max_steps, rate, sum(window) / len(window), row["num_gaussians"], extra)
                t_last, window = time.perf_counter(), []
            if saving:
                self.save_checkpoint(checkpoint)
        self.read_losses()
        log.info("trained %s: %d steps (%d this run) in %.0f s of training", self.scene, self.step, self.step - start_step, self.elapsed)


def _plot_training(log_table: pd.DataFrame, path: Path, gate: float, scene: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax1 = plt.subplots(figsize=(6, 3.5))
    ax1.plot(log_table.elapsed_s, log_table.loss.rolling(20, min_periods=1).mean(), color="tab:blue", lw=1)
    ax1.set_xlabel("training wall time (s)")
    ax1.set_ylabel("loss", color="tab:blue")
    ev = log_table.dropna(subset=["holdout_psnr"])
    ax2 = ax1.twinx()
    ax2.plot(ev.elapsed_s, ev.holdout_psnr, "o-", color="tab:red")
    ax2.axhline(gate, color="tab:red", ls="--", lw=0.8)
    ax2.set_ylabel("held-out PSNR (dB)", color="tab:red")
    ax1.set_title(f"3DGS training: {scene}")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def train_scene(scene: str, sfm_dir: str | Path, sharp_poses: pd.DataFrame, out_dir: str | Path, checkpoint: str | Path, settings: TrainSettings,
                num_threads: int = 1) -> dict:
    """Train, evaluate and gate one scene. Writes scene.ply, holdout.parquet, gate.json, train_log.parquet,
    training.png and holdout.png into ``out_dir``; returns the gate record. A failed gate is a result, not
    an error: later stages skip the scene and the report says why. ``num_threads``: torch's CPU threads
    (the job's granted threads)."""
    set_torch_threads(num_threads)
    out_dir, checkpoint = Path(out_dir), Path(checkpoint)
    data = load_scene(sfm_dir, sharp_poses, scene)
    log.info("scene %s: %d training / %d held-out views at %dx%d (%.1f MB of uint8 frames on the host), %d SfM points, scene scale %.3f", scene,
             len(data.train), len(data.holdout), data.width, data.height, data.host_bytes() / 1e6, len(data.points), data.scene_scale)
    trainer = Trainer(data, settings, scene)
    log.info("scene %s: device %s, rasterizer %s, %d torch threads", scene, describe_device(trainer.device), trainer.backend, torch.get_num_threads())
    trainer.load_checkpoint(checkpoint)
    trainer.train(checkpoint)
    holdout = trainer.evaluate()
    out_dir.mkdir(parents=True, exist_ok=True)
    save_ply(out_dir / "scene.ply", trainer.params)
    write_table(holdout, out_dir / "holdout.parquet", HOLDOUT_SCHEMA)
    log_table = write_table(pd.DataFrame(trainer.log_rows, columns=SPLAT_TRAIN_LOG_SCHEMA.names), out_dir / "train_log.parquet", SPLAT_TRAIN_LOG_SCHEMA)
    _plot_training(log_table, out_dir / "training.png", settings.gate_psnr, scene)
    with torch.no_grad():
        tiles = []
        for view in data.holdout[:4]:
            render = trainer.render(view)[0].clamp(0, 1)
            tiles.append(torch.cat([view.target(trainer.device), render], dim=1).cpu())
        if tiles:
            write_image(out_dir / "holdout.png", torch.cat(tiles, dim=0).numpy())
    mean_psnr = float(holdout.psnr.mean()) if len(holdout) else float("nan")
    passed = bool(len(holdout) and mean_psnr >= settings.gate_psnr)
    reason = "" if passed else (f"mean held-out PSNR {mean_psnr:.2f} dB < gate {settings.gate_psnr} dB" if len(holdout) else "no registered held-out frames to evaluate")
    gate = {"scene": scene, "passed": passed, "mean_holdout_psnr": mean_psnr, "mean_holdout_ssim": float(holdout.ssim.mean()) if len(holdout) else float("nan"),
            "gate_psnr": settings.gate_psnr, "reason": reason, "num_gaussians": int(trainer.params["means"].shape[0]),
            "steps": trainer.step, "training_s": trainer.elapsed, "train_views": len(data.train), "holdout_views": len(data.holdout),
            "device": describe_device(trainer.device), "backend": trainer.backend}
    with atomic_path(out_dir / "gate.json") as tmp:
        tmp.write_text(json.dumps(gate, indent=2))
    checkpoint.unlink(missing_ok=True)
    log.info("scene %s gate: %s (held-out PSNR %.2f dB, gate %.1f)", scene, "passed" if passed else "FAILED", mean_psnr, settings.gate_psnr)
    return gate
