"""The pose-error benchmark (the paper's loss-term ablation) on GS-Blur-style synthetic blur.

For held-out sharp views of a reconstructed scene, a blurry frame is synthesised from the scene's own
3DGS: a random Bézier camera path (order 1-4) around the view's pose, translation extent 0.5 x the mean
spacing of consecutive sharp cameras (in-plane x, y ~ U(-1, 1), z ~ U(-0.1, 0.1) before scaling), rotation
~ U(-0.003 pi, 0.003 pi) rad per axis, ``samples`` renders averaged in linear RGB (plus optional noise).
Ground truth: the path's midpoint pose (t = 0.5), and also the mean pose over the path (what the kernel
centroid measures). The frames are localised like real blurry frames (2D-3D registration into the fixed
model) and refined four ways: none, appearance only, centroid only, both. Errors are in the SfM frame:
rotation (deg), translation in scene units and in mean camera spacings. Renders and refinement run on
``device`` (auto = CUDA when available) with the rasterizer ``refine_bpr.backend`` resolves to there.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from math import comb
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pycolmap
import torch

from ..bpr.refine import BPRSettings, Camera, FrameObjective, FrozenScene, _viewmat, refine_frame
from ..geometry import camera_center, mean_rotation, mean_spacing, quat_to_rotmat, rotation_error_deg, so3_exp
from ..io import linear_to_srgb, read_image, srgb_to_linear, write_image
from ..sfm.register import ObservationBank, RegisterSettings, register_frames
from ..tensors import describe_device, pick_backend, pick_device

log = logging.getLogger(__name__)

VARIANTS = {
    "none": None,
    "appearance": {"appearance": True, "centroid": False},
    "centroid": {"appearance": False, "centroid": True},
    "both": {"appearance": True, "centroid": True},
}

BENCH_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("view", pa.string()),
        pa.field("variant", pa.string()),
        pa.field("reference", pa.string()),  # midpoint | mean
        pa.field("rotation_error_deg", pa.float64()),
        pa.field("translation_error", pa.float64()),
        pa.field("translation_error_spacing", pa.float64()),
        pa.field("blur_px", pa.float64()),
        pa.field("device", pa.string()),  # where renders and refinement ran
        pa.field("backend", pa.string()),  # rasterizer: torch | gsplat
    ]
)


@dataclass(frozen=True)
class BenchmarkSettings:
    """Config key ``pose_benchmark``."""

    views: int = 8  # held-out views used (all if fewer)
    blurs_per_view: int = 2
    samples: int = 121
    translation_factor: float = 0.5  # x mean spacing of consecutive sharp cameras
    rotation_range: float = 0.003 * np.pi  # rad per axis
    noise: float = 0.0  # std of Gaussian noise added in linear RGB
    # Diagnostic: push each registered pose by this much (random direction) before refining, to measure
    # what BPR recovers from worse initial poses than registration gives on the demo.
    initial_offset_spacing: float = 0.0  # camera-centre offset, x mean camera spacing
    initial_offset_deg: float = 0.0  # rotation offset
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda

    @classmethod
    def from_config(cls, cfg: dict) -> "BenchmarkSettings":
        return cls(**cfg)


def bezier(ctrl: np.ndarray, ts: np.ndarray) -> np.ndarray:
    k = len(ctrl) - 1
    return np.stack([comb(k, i) * ts**i * (1 - ts) ** (k - i) for i in range(k + 1)], -1) @ ctrl


def random_path(rng: np.random.Generator, spacing: float, s: BenchmarkSettings) -> np.ndarray:
    """(samples, 6) camera offsets [rotation vector | centre shift in camera axes] along a Bézier path."""
    order = int(rng.integers(1, 5))
    trans = np.stack([rng.uniform(-1, 1, order + 1), rng.uniform(-1, 1, order + 1), rng.uniform(-0.1, 0.1, order + 1)], -1)
    trans = trans - trans.mean(0)
    trans *= s.translation_factor * spacing / max(np.linalg.norm(trans, axis=1).max(), 1e-12)
    rot = rng.uniform(-s.rotation_range, s.rotation_range, (order + 1, 3))
    ts = np.linspace(0.0, 1.0, s.samples)
    return np.concatenate([bezier(rot, ts), bezier(trans, ts)], -1)


def offset_pose(rot0: np.ndarray, t0: np.ndarray, off: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    centre = camera_center(rot0, t0) + rot0.T @ off[3:]
    rot = so3_exp(off[:3]) @ rot0
    return rot, -rot @ centre


def mean_pose(poses: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Chordal mean rotation and mean camera centre."""
    rot = mean_rotation(r for r, _ in poses)
    centre = np.mean([camera_center(r, t) for r, t in poses], axis=0)
    return rot, -rot @ centre


def _errors(rot, t, ref, spacing) -> tuple[float, float, float]:
    d = float(np.linalg.norm(camera_center(rot, t) - camera_center(*ref)))
    return rotation_error_deg(rot, ref[0]), d, d / spacing


def run_pose_benchmark(scene: str, sfm_dir: str | Path, sharp_poses: pd.DataFrame, cameras: pd.DataFrame, ply: str | Path, bpr: BPRSettings,
                       register: RegisterSettings, settings: BenchmarkSettings, work_dir: str | Path, scene_scale: float, num_threads: int = 2) -> pd.DataFrame:
    """Synthesise, register and refine the benchmark frames (see the module notes); ``num_threads``: COLMAP's
    threads for the registration (torch's are set by the caller)."""
    work_dir = Path(work_dir)
    (work_dir / "frames").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(settings.seed)
    cam = cameras.iloc[0]
    camera = Camera(int(cam.width), int(cam.height), float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy))
    device = pick_device(settings.device, "pose_benchmark.device")
    backend = pick_backend(bpr.backend, device, "refine_bpr.backend")
    where = describe_device(device)
    log.info("scene %s: pose benchmark on %s, rasterizer %s, %d torch threads", scene, where, backend, torch.get_num_threads())
    frozen = FrozenScene(ply, camera, backend, device)
    ok = sharp_poses[sharp_poses.registered].sort_values("index")
    rots = quat_to_rotmat(ok[["qw", "qx", "qy", "qz"]].to_numpy())
    ts = ok[["tx", "ty", "tz"]].to_numpy()
    spacing = mean_spacing(np.stack([camera_center(r, t) for r, t in zip(rots, ts)]))
    held = ok[ok.held_out]
    if held.empty:
        held = ok.iloc[:: max(1, len(ok) // settings.views)]
    held = held.iloc[: settings.views]
    truth = {}
    names = []
    for _, v in held.iterrows():
        rot0, t0 = quat_to_rotmat([v.qw, v.qx, v.qy, v.qz]), np.array([v.tx, v.ty, v.tz])
        for b in range(settings.blurs_per_view):
            path = random_path(rng, spacing, settings)
            poses = [offset_pose(rot0, t0, o) for o in path]
            acc = torch.zeros(camera.height, camera.width, 3)
            with torch.no_grad():
                for r, t in poses:
                    img, _ = frozen.render(_viewmat(torch.from_numpy(r).float(), torch.from_numpy(t).float()))
                    acc += torch.from_numpy(srgb_to_linear(img.cpu().numpy()).astype(np.float32))
            lin = (acc / len(poses)).numpy()
            if settings.noise > 0:
                lin = lin + rng.normal(0, settings.noise, lin.shape)
            name = f"{Path(v['name']).stem}_b{b}.png"
            write_image(work_dir / "frames" / name, linear_to_srgb(lin))
            mid = poses[len(poses) // 2]
            # blur length: image path of the view centre's point at the scene's median depth
            truth[name] = {"view": v["name"], "midpoint": mid, "mean": mean_pose(poses), "blur_px": _path_px(poses, camera)}
            names.append(name)
    rec = pycolmap.Reconstruction(str(Path(sfm_dir) / "undistorted" / "sparse"))
    (_, pin_cam), = rec.cameras.items()
    bank = ObservationBank.build(pycolmap.Reconstruction(str(Path(sfm_dir) / "sparse")), Path(sfm_dir) / "database.db")
    reg = register_frames(work_dir / "frames", names, rec, bank, pin_cam, register, work_dir, num_threads)
    rows = []
    for res in reg:
        name = res["name"]
        tr = truth[name]
        if res["status"] != "registered":
            log.info("benchmark frame %s did not register: %s", name, res["reason"])
            continue
        rot_i, t_i = quat_to_rotmat([res["qw"], res["qx"], res["qy"], res["qz"]]), np.array([res["tx"], res["ty"], res["tz"]])
        if settings.initial_offset_spacing > 0 or settings.initial_offset_deg > 0:
            u, v = rng.normal(size=3), rng.normal(size=3)
            off = np.concatenate([np.deg2rad(settings.initial_offset_deg) * u / np.linalg.norm(u), settings.initial_offset_spacing * spacing * v / np.linalg.norm(v)])
            rot_i, t_i = offset_pose(rot_i, t_i, off)
        blurry = torch.from_numpy(read_image(work_dir / "frames" / name)).to(device)
        for variant, switch in VARIANTS.items():
            if switch is None:
                rot, t = rot_i, t_i
            else:
                s = replace(bpr, **switch)
                obj = FrameObjective(frozen, blurry, torch.from_numpy(rot_i).float(), torch.from_numpy(t_i).float(), s)
                out = refine_frame(obj, s, scene_scale)
                r, tt = obj.pose(out["omega"], out["dt"])
                rot, t = r.detach().cpu().double().numpy(), tt.detach().cpu().double().numpy()
            for ref in ("midpoint", "mean"):
                er, et, es = _errors(rot, t, tr[ref], spacing)
                rows.append({"scene": scene, "view": name, "variant": variant, "reference": ref, "rotation_error_deg": er, "translation_error": et,
                             "translation_error_spacing": es, "blur_px": tr["blur_px"], "device": where, "backend": backend})
        log.info("benchmark frame %s: done", name)
    return pd.DataFrame(rows, columns=BENCH_SCHEMA.names)


def _path_px(poses, camera: Camera, depth: float = 3.0) -> float:
    """Image-space path length (px) of the point on the mid pose's optical axis at ``depth``."""
    r0, t0 = poses[len(poses) // 2]
    x = camera_center(r0, t0) + r0.T @ np.array([0, 0, depth])
    uv = []
    for r, t in poses:
        c = r @ x + t
        uv.append([camera.fx * c[0] / c[2], camera.fy * c[1] / c[2]])
    return float(np.linalg.norm(np.diff(np.array(uv), axis=0), axis=1).sum())


def summary_table(bench: pd.DataFrame) -> pd.DataFrame:
    g = bench.groupby(["reference", "variant"], sort=False)
    out = g.agg(frames=("view", "count"), translation_spacing_mean=("translation_error_spacing", "mean"), translation_spacing_median=("translation_error_spacing", "median"),
                translation_mean=("translation_error", "mean"), rotation_deg_mean=("rotation_error_deg", "mean"), rotation_deg_median=("rotation_error_deg", "median")).reset_index()
    return out


def summary_markdown(scene: str, summary: pd.DataFrame, ran_on: str = "") -> str:
    """The summary as Markdown; ``ran_on`` (e.g. "cpu, rasterizer torch") is stated under the title."""
    lines = [f"# Pose benchmark: {scene}", "", "Errors of the localised synthetic blurry frames (GS-Blur-style paths) after each refinement variant.", ""]
    if ran_on:
        lines += [f"Ran on {ran_on}.", ""]
    for ref in summary.reference.unique():
        lines += [f"## Against the path's {ref} pose", "", "| refinement | frames | translation mean (spacings) | translation median | rotation mean (deg) | rotation median |", "|---|---|---|---|---|---|"]
        for _, r in summary[summary.reference == ref].iterrows():
            lines.append(f"| {r.variant} | {r.frames} | {r.translation_spacing_mean:.3f} | {r.translation_spacing_median:.3f} | {r.rotation_deg_mean:.4f} | {r.rotation_deg_median:.4f} |")
        lines.append("")
    return "\n".join(lines)
