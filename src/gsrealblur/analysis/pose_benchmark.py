"""The pose-error benchmark (the paper's loss-term ablation) on GS-Blur-style synthetic blur.

For held-out sharp views of a reconstructed scene, a blurry frame is synthesised from the scene's own
3DGS: a random Bézier camera path (order 1-4) around the view's pose with GS-Blur's shape, translation
extent ``translation_factor`` (0.5) x the mean spacing of consecutive sharp cameras (in-plane x, y ~ U(-1, 1),
z ~ U(-0.1, 0.1) before scaling), rotation ~ U(-``rotation_range``, ``rotation_range``) (0.003 pi) rad per
axis, ``samples`` renders averaged in linear RGB (plus optional noise).

``size_by: pixels`` (the default) then scales the whole path (rotation and translation alike) so that the
frame's blur length is a draw from ``blur_px`` = [min, max] pixels; ``size_by: spacing`` keeps GS-Blur's
sizes. On a capture whose cameras are far apart, half a spacing of translation blurs a frame far past
registration, while a blur in pixels is what the real handheld frames have (the demo: 4-20 px). Blur
length, as the demo capture's ``blur_px``: the mean image-space path length, over the exposure, of the
scene points the view observes (SfM points, at most one per cell of an 8 x 6 grid of the image).

``blur_source``: ``renders`` (the default) makes the blurry frames from the 3DGS model, which is exactly the
trajectory model's forward model, so that variant's advantage there is partly by construction; ``exact``
(demo scenes only) ray casts the demo's own scene instead, at every path pose carried into the true world by
the similarity of the sharp cameras to their ground truth (``ExactBlur``), encoded like the demo's videos and
resampled onto the pipeline's undistorted grid; ``both`` makes one frame of each from every path. The
errors stay measured against the path in the SfM frame, so an exact frame's truth also carries the SfM
frame's own error (the ``truth`` floor of ``bench/bench_refine_models.py``, ~0.15 px on the demo); every
table says which blur its rows are (``blur`` column).

Ground truth: the path's midpoint pose (t = 0.5), and also the mean pose over the path (what the kernel
centroid measures). The frames are localised like real blurry frames (2D-3D registration into the fixed
model) and refined four ways: none, appearance only, centroid only, both. Errors are in the SfM frame:
rotation (deg), translation in scene units and in mean camera spacings. Every synthetic frame keeps a row
in the frames table (target and actual blur length, registered or why not), and the summary counts the
frames that registered and that each variant scored. Renders and refinement run on ``device`` (auto =
CUDA when available) with the rasterizer ``refine_bpr.backend`` resolves to there.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from math import comb
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pycolmap
import torch

from ..bpr.objective import FrameObjective
from ..bpr.optimise import refine_frame
from ..bpr.scene import Camera, FrozenScene
from ..bpr.settings import BPRSettings
from ..bpr.trajectory import TrajectoryObjective, refine_path
from ..geometry import blur_length_px, camera_center, camera_centers, image_displacement_px, mean_spacing, quat_to_rotmat, rotation_error_deg, so3_exp
from ..geometry import mean_pose as geometry_mean_pose
from ..geometry.lie import viewmat
from ..io import POSE_BENCH_ERRORS_SCHEMA, POSE_BENCH_FRAMES_SCHEMA, linear_to_srgb, read_image, srgb_to_linear, write_image
from ..sfm.matching import ObservationBank, RegisterSettings
from ..sfm.register import register_frames
from ..tensors import describe_device, pick_backend, pick_device

log = logging.getLogger(__name__)

VARIANTS = {
    "none": None,
    "appearance": {"model": "bpr", "appearance": True, "centroid": False, "rolling_shutter_ms": 0.0, "rolling_shutter_range_ms": None},
    "centroid": {"model": "bpr", "appearance": False, "centroid": True, "rolling_shutter_ms": 0.0, "rolling_shutter_range_ms": None},
    "both": {"model": "bpr", "appearance": True, "centroid": True, "rolling_shutter_ms": 0.0, "rolling_shutter_range_ms": None},
    "trajectory": {"model": "trajectory", "rolling_shutter_ms": 0.0, "rolling_shutter_range_ms": None},  # bpr.trajectory: the estimate is the fitted path's mean pose
}  # the synthetic blur has a global shutter: no variant models a read-out


BLUR_SOURCES = ("renders", "exact", "both")
BLUR_LABELS = {"renders": "blur from 3DGS renders (GS-Blur style: the trajectory model's own forward model)",
               "exact": "exact-scene blur (the demo's ray caster along the path carried into the true world)"}


@dataclass(frozen=True)
class BenchmarkSettings:
    """Config key ``pose_benchmark``."""

    views: int = 2  # held-out views used (all if fewer)
    blurs_per_view: int = 2
    samples: int = 121
    translation_factor: float = 0.5  # x mean spacing of consecutive sharp cameras (the path's shape; its size with size_by spacing)
    rotation_range: float = 0.003 * np.pi  # rad per axis (likewise)
    size_by: str = "pixels"  # pixels: scale each path to a blur length drawn from blur_px | spacing: GS-Blur's sizes as they are
    blur_px: tuple[float, float] = (4.0, 20.0)  # [min, max] blur length (px) with size_by pixels
    noise: float = 0.0  # std of Gaussian noise added in linear RGB
    # A second, worse start: each registered pose pushed by this much (random direction) before refining,
    # to measure what each variant recovers from worse initial poses than registration gives on the demo
    # (the paper's starts). With either > 0 every frame is refined from both starts (``start`` column).
    initial_offset_spacing: float = 0.0  # camera-centre offset, x mean camera spacing (config/pose_ablation.yaml: 0.3)
    initial_offset_deg: float = 0.0  # rotation offset (config/pose_ablation.yaml: 0.4)
    # More variants: trajectory@N, the trajectory model fitted by Adam with N iterations (trajectory_solver adam,
    # refine_bpr.trajectory_iterations = N)
    trajectory_iterations: tuple[int, ...] = ()
    # renders: blurry frames from the 3DGS model (GS-Blur) | exact: from the demo's own scene (demo scenes) | both
    blur_source: str = "renders"
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda

    def __post_init__(self):
        if self.blur_source not in BLUR_SOURCES:
            raise ValueError(f"pose_benchmark.blur_source is {self.blur_source!r}; expected renders, exact or both")
        if self.size_by not in ("pixels", "spacing"):
            raise ValueError(f"pose_benchmark.size_by is {self.size_by!r}; expected pixels or spacing")
        if any(int(n) != n or n < 1 for n in self.trajectory_iterations):
            raise ValueError(f"pose_benchmark.trajectory_iterations is {list(self.trajectory_iterations)}; expected whole numbers >= 1")
        low, high = self.blur_px
        if not 0 <= low <= high:
            raise ValueError(f"pose_benchmark.blur_px is {list(self.blur_px)}; expected [min, max] with 0 <= min <= max")
        if self.size_by == "pixels" and self.translation_factor <= 0 and self.rotation_range <= 0:
            raise ValueError("pose_benchmark.size_by pixels scales GS-Blur's path: translation_factor or rotation_range must be > 0")

    @classmethod
    def from_config(cls, cfg: dict) -> "BenchmarkSettings":
        cfg = dict(cfg)
        if "blur_px" in cfg:
            cfg["blur_px"] = tuple(float(v) for v in cfg["blur_px"])
        if "trajectory_iterations" in cfg:
            cfg["trajectory_iterations"] = tuple(cfg["trajectory_iterations"])
        return cls(**cfg)

    def sources(self) -> list[str]:
        """The blur sources this benchmark makes frames with: ``renders``, ``exact`` or both, in that order."""
        return ["renders", "exact"] if self.blur_source == "both" else [self.blur_source]

    def variants(self) -> dict[str, dict | None]:
        """The refinement variants this benchmark runs: ``VARIANTS`` and one ``trajectory@N`` per
        ``trajectory_iterations`` entry (name -> ``BPRSettings`` changes; None: no refinement)."""
        extra = {f"trajectory@{n}": {**VARIANTS["trajectory"], "trajectory_solver": "adam", "trajectory_iterations": int(n)} for n in self.trajectory_iterations}
        return {**VARIANTS, **extra}


class ExactBlur:
    """Blurry frames ray cast from a demo scene's own geometry (``blur_source: exact``): the linear mean of the
    demo's renderer at every pose of a path given in the SfM model's frame, carried into the true world by the
    similarity of the registered sharp cameras to their ground truth (``analysis.pose_accuracy``), encoded as
    the demo encodes its videos (``capture.demo.display``) and resampled onto the pipeline's undistorted grid
    (``analysis.alignment.undistorter``): what the handheld pass would have recorded along that path, without
    noise or compression."""

    def __init__(self, gt: pd.DataFrame, frames: pd.DataFrame, sharp_poses: pd.DataFrame, sfm_dir: str | Path, demo: dict):
        from ..capture.demo import DemoSettings, build_scene, intrinsics
        from .alignment import undistorter
        from .pose_accuracy import model_to_truth

        self.settings = DemoSettings.from_config(demo)
        self.scene = build_scene(self.settings.seed, self.settings.texture_px_per_m)
        blurry = frames[frames.role == "blurry"]
        self.width, self.height = int(blurry.width.iloc[0]), int(blurry.height.iloc[0])
        self.K = intrinsics(self.settings) * np.array([[self.width / self.settings.width], [self.height / self.settings.height], [1.0]])  # extract.downscale
        self.sim = model_to_truth(gt, frames, sharp_poses)
        self.undistort = undistorter(sfm_dir)

    def to_world(self, rot: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A world-to-camera pose of the SfM model's frame in the ground truth's (``Sim3.transform_pose``: the
        camera's rotation R Ra^T, its centre s Ra c + ta)."""
        return self.sim.transform_pose(rot, t)

    def frame(self, poses: list[tuple[np.ndarray, np.ndarray]], rng: np.random.Generator) -> np.ndarray:
        """The sRGB float (H, W, 3) blurry frame of ``poses`` (model frame), on the undistorted grid; each pose's
        rays through a random point of their pixels (``rng``), as the demo's blurry frames, so fine texture is
        averaged rather than aliased."""
        from ..capture.demo import display, render

        acc = torch.zeros(self.height, self.width, 3)
        with torch.no_grad():
            for rot, t in poses:
                acc += render(self.scene, *self.to_world(rot, t), self.K, self.width, self.height, tuple(rng.uniform(0.0, 1.0, 2))).rgb
        return self.undistort(display((acc / len(poses)).numpy(), self.settings))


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


def project(points: np.ndarray, rot: np.ndarray, t: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (P, 2) and depths (P,) of world ``points`` (P, 3) seen from pose (rot, t)."""
    cam = points @ rot.T + t
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([camera.fx * cam[:, 0] / z + camera.cx, camera.fy * cam[:, 1] / z + camera.cy], -1)
    return uv, z


def grid_points(points: np.ndarray, rot: np.ndarray, t: np.ndarray, camera: Camera, nx: int = 8, ny: int = 6) -> np.ndarray:
    """At most one of ``points`` per cell of an nx x ny grid of the image (the one of median depth in its
    cell), among those in front of the camera and inside the image: depth samples spread over the view."""
    uv, z = project(points, rot, t, camera)
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
    points, uv, z = points[inside], uv[inside], z[inside]
    cell = (uv[:, 1] * ny // camera.height).astype(int) * nx + (uv[:, 0] * nx // camera.width).astype(int)
    chosen = []
    for c in np.unique(cell):
        idx = np.flatnonzero(cell == c)
        chosen.append(idx[np.argsort(z[idx])[len(idx) // 2]])
    return points[np.sort(np.array(chosen, dtype=int))]


def size_path(path: np.ndarray, rot0: np.ndarray, t0: np.ndarray, points: np.ndarray, camera: Camera, target_px: float,
              rounds: int = 4) -> tuple[np.ndarray, float]:
    """``path`` (samples, 6) scaled as a whole so that its blur length over ``points`` is ``target_px``;
    returns the scaled path and the factor. The length is close to linear in the factor, so a few
    fixed-point rounds land within a fraction of a pixel."""
    scale = 1.0
    for _ in range(rounds):
        length = blur_length_px(points, [offset_pose(rot0, t0, scale * o) for o in path], camera.fx, camera.fy)
        if not np.isfinite(length) or length <= 0:
            raise ValueError(f"a benchmark path has blur length {length} px: it cannot be scaled to {target_px} px")
        scale *= target_px / length
    return scale * path, scale


def offset_pose(rot0: np.ndarray, t0: np.ndarray, off: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    centre = camera_center(rot0, t0) + rot0.T @ off[3:]
    rot = so3_exp(off[:3]) @ rot0
    return rot, -rot @ centre


def mean_pose(poses: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Chordal mean rotation and mean camera centre (``geometry.mean_pose``)."""
    return geometry_mean_pose([r for r, _ in poses], [t for _, t in poses])


def _errors(rot, t, ref, spacing) -> tuple[float, float, float]:
    d = float(np.linalg.norm(camera_center(rot, t) - camera_center(*ref)))
    return rotation_error_deg(rot, ref[0]), d, d / spacing


def misalignment_px(points: np.ndarray, pose: tuple[np.ndarray, np.ndarray], ref: tuple[np.ndarray, np.ndarray], camera: Camera) -> float:
    """Mean image displacement (px) of world ``points`` between ``pose`` and the reference pose ``ref``: how
    far the target rendered at ``pose`` sits from where it should."""
    return image_displacement_px(points, ref, pose, camera.fx, camera.fy, camera.cx, camera.cy)


def _synthesise_frames(scene: str, held: pd.DataFrame, rec: pycolmap.Reconstruction, camera: Camera, spacing: float, frozen: FrozenScene,
                       exact: ExactBlur | None, settings: BenchmarkSettings, work_dir: Path) -> tuple[list[str], dict[str, dict]]:
    """The benchmark's blurry frames, written to ``work_dir/frames``: for each held-out view ``blurs_per_view``
    random paths (sized to a blur length with ``size_by: pixels``), each made by every blur source. Returns the
    frame names in the order made and each frame's truth (its view, midpoint and mean exposure poses, blur length,
    grid points and the worse start's push). The draws come from ``settings.seed`` in a fixed order."""
    rng = np.random.default_rng(settings.seed)
    truth = {}
    names = []
    noise_rng = np.random.default_rng([settings.seed, 1])  # apart from the paths' draws: a source's noise does not shift the next path
    for k_view, (_, v) in enumerate(held.iterrows()):
        rot0, t0 = quat_to_rotmat([v.qw, v.qx, v.qy, v.qz]), np.array([v.tx, v.ty, v.tz])
        points = grid_points(view_points(rec, v["name"]), rot0, t0, camera)
        if not len(points):
            raise ValueError(f"scene {scene}: benchmark view {v['name']} sees no SfM point; its blur length cannot be measured")
        for b in range(settings.blurs_per_view):
            path = random_path(rng, spacing, settings)
            target, scale = float("nan"), 1.0
            if settings.size_by == "pixels":
                target = float(rng.uniform(*settings.blur_px))
                path, scale = size_path(path, rot0, t0, points, camera, target)
            poses = [offset_pose(rot0, t0, o) for o in path]
            mid = poses[len(poses) // 2]
            offset_draw = None  # the worse start's push, drawn once per path: a path's frames of every blur source start alike
            if settings.initial_offset_spacing > 0 or settings.initial_offset_deg > 0:
                u, w = rng.normal(size=3), rng.normal(size=3)
                offset_draw = np.concatenate([np.deg2rad(settings.initial_offset_deg) * u / np.linalg.norm(u),
                                              settings.initial_offset_spacing * spacing * w / np.linalg.norm(w)])
            blur = blur_length_px(points, poses, camera.fx, camera.fy)
            for source in settings.sources():
                if source == "renders":
                    acc = torch.zeros(camera.height, camera.width, 3)
                    with torch.no_grad():
                        for r, t in poses:
                            img, _ = frozen.render(viewmat(torch.from_numpy(r).float(), torch.from_numpy(t).float()))
                            acc += torch.from_numpy(srgb_to_linear(img.cpu().numpy()).astype(np.float32))
                    lin = (acc / len(poses)).numpy()
                else:
                    lin = srgb_to_linear(exact.frame(poses, np.random.default_rng([settings.seed, 2, k_view, b])))
                if settings.noise > 0:
                    lin = lin + noise_rng.normal(0, settings.noise, lin.shape)
                name = f"{Path(v['name']).stem}_b{b}{'' if source == 'renders' else '_exact'}.png"
                write_image(work_dir / "frames" / name, linear_to_srgb(lin))
                truth[name] = {"view": v["name"], "midpoint": mid, "mean": mean_pose(poses), "blur_px": blur, "target_px": target, "scale": scale, "points": points,
                               "blur": source, "offset": offset_draw}
                log.info("benchmark frame %s: blur %.1f px (target %.1f, path x%.3g of GS-Blur's), %s", name, blur, target, scale,
                         "3DGS renders" if source == "renders" else "exact scene")
                names.append(name)
    return names, truth


def run_pose_benchmark(scene: str, sfm_dir: str | Path, sharp_poses: pd.DataFrame, cameras: pd.DataFrame, ply: str | Path, bpr: BPRSettings,
                       register: RegisterSettings, settings: BenchmarkSettings, work_dir: str | Path, scene_scale: float, num_threads: int = 2,
                       variants: dict[str, dict | None] | None = None, exact: ExactBlur | None = None) -> pd.DataFrame:
    """Synthesise, register and refine the benchmark frames (see the module notes); ``num_threads``: COLMAP's
    threads for the registration (torch's are set by the caller); ``variants``: name -> ``BPRSettings``
    changes (None: no refinement), default ``settings.variants()``; ``exact``: the demo scene's ray caster,
    needed when ``settings.blur_source`` is ``exact`` or ``both``."""
    variants = settings.variants() if variants is None else variants
    if "exact" in settings.sources() and exact is None:
        raise ValueError(f"scene {scene}: pose_benchmark.blur_source is {settings.blur_source!r}, but exact blur needs the scene's ground truth, "
                         "which only demo scenes have; set pose_benchmark.blur_source: renders for this scene")
    work_dir = Path(work_dir)
    (work_dir / "frames").mkdir(parents=True, exist_ok=True)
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
    spacing = mean_spacing(camera_centers(rots, ts))
    held = ok[ok.held_out]
    if held.empty:
        held = ok.iloc[:: max(1, len(ok) // settings.views)]
    held = held.iloc[: settings.views]
    rec = pycolmap.Reconstruction(str(Path(sfm_dir) / "undistorted" / "sparse"))
    names, truth = _synthesise_frames(scene, held, rec, camera, spacing, frozen, exact, settings, work_dir)
    (_, pin_cam), = rec.cameras.items()
    bank = ObservationBank.build(pycolmap.Reconstruction(str(Path(sfm_dir) / "sparse")), Path(sfm_dir) / "database.db")
    reg = register_frames(work_dir / "frames", names, rec, bank, pin_cam, register, work_dir, num_threads)
    rows, frames = [], []
    for res in reg:
        name = res["name"]
        tr = truth[name]
        frames.append({"scene": scene, "view": name, "source_view": tr["view"], "blur": tr["blur"], "size_by": settings.size_by, "target_px": tr["target_px"],
                       "blur_px": tr["blur_px"], "motion_scale": tr["scale"], "registered": res["status"] == "registered",
                       "reason": "" if res["status"] == "registered" else str(res.get("reason") or res["status"])})
        if res["status"] != "registered":
            log.info("benchmark frame %s (blur %.1f px) did not register: %s", name, tr["blur_px"], res["reason"])
            continue
        rot_r, t_r = quat_to_rotmat([res["qw"], res["qx"], res["qy"], res["qz"]]), np.array([res["tx"], res["ty"], res["tz"]])
        starts = {"registered": (rot_r, t_r)}
        if tr["offset"] is not None:
            starts["offset"] = offset_pose(rot_r, t_r, tr["offset"])
        blurry = torch.from_numpy(read_image(work_dir / "frames" / name)).to(device)
        for start, (rot_i, t_i) in starts.items():
            for variant, switch in variants.items():
                t_run = time.perf_counter()
                if switch is None:
                    rot, t = rot_i, t_i
                elif switch.get("model") == "trajectory":
                    s = replace(bpr, **switch)
                    obj = TrajectoryObjective(frozen, blurry, torch.from_numpy(rot_i).float(), torch.from_numpy(t_i).float(), s)
                    rot, t = refine_path(obj, s, scene_scale)["mean_pose"]
                else:
                    s = replace(bpr, **switch)
                    obj = FrameObjective(frozen, blurry, torch.from_numpy(rot_i).float(), torch.from_numpy(t_i).float(), s)
                    out = refine_frame(obj, s, scene_scale)
                    r, tt = obj.pose(out["omega"], out["dt"])
                    rot, t = r.detach().cpu().double().numpy(), tt.detach().cpu().double().numpy()
                seconds = time.perf_counter() - t_run
                for ref in ("midpoint", "mean"):
                    er, et, es = _errors(rot, t, tr[ref], spacing)
                    rows.append({"scene": scene, "view": name, "blur": tr["blur"], "start": start, "variant": variant, "reference": ref, "rotation_error_deg": er, "translation_error": et,
                                 "translation_error_spacing": es, "misalignment_px": misalignment_px(tr["points"], (rot, t), tr[ref], camera), "seconds": seconds,
                                 "blur_px": tr["blur_px"], "device": where, "backend": backend})
        log.info("benchmark frame %s: done", name)
    return _typed(rows, POSE_BENCH_ERRORS_SCHEMA), _typed(frames, POSE_BENCH_FRAMES_SCHEMA)


def _typed(rows: list[dict], schema: pa.Schema) -> pd.DataFrame:
    """Rows as a DataFrame with the schema's columns and types (also when there are none: no frame registered)."""
    return pa.Table.from_pylist(rows, schema=schema).to_pandas()


def view_points(rec: "pycolmap.Reconstruction", name: str) -> np.ndarray:
    """World points (P, 3) the image ``name`` observes in ``rec``; all of the model's points when it has no such image."""
    for image in rec.images.values():
        if image.name == name:
            ids = [p.point3D_id for p in image.points2D if p.has_point3D()]
            if ids:
                return np.array([rec.points3D[i].xyz for i in ids], dtype=np.float64)
    return np.array([p.xyz for p in rec.points3D.values()], dtype=np.float64).reshape(-1, 3)


def summary_table(bench: pd.DataFrame) -> pd.DataFrame:
    """Errors per (blur, start, reference, variant), like for like: over the frames that every variant of that
    blur source, start and reference scored (a finite error), so each row of a table is the same frames; ``frames`` is their count.
    A variant that scored no frame at all is left out of that intersection (and of the table); what each
    variant scored on its own is :func:`frame_counts`' ``per_variant``."""
    scored = bench[np.isfinite(bench.rotation_error_deg) & np.isfinite(bench.translation_error)]
    if len(scored):
        views = scored.groupby(["blur", "start", "reference", "variant"], sort=False).view.agg(frozenset)
        common = {key: frozenset.intersection(*group.tolist()) for key, group in views.groupby(level=["blur", "start", "reference"], sort=False)}
        scored = scored[[view in common[(blur, start, ref)] for blur, start, ref, view in zip(scored.blur, scored.start, scored.reference, scored.view)]]
    g = scored.groupby(["blur", "start", "reference", "variant"], sort=False)
    out = g.agg(frames=("view", "count"), translation_spacing_mean=("translation_error_spacing", "mean"), translation_spacing_median=("translation_error_spacing", "median"),
                translation_mean=("translation_error", "mean"), rotation_deg_mean=("rotation_error_deg", "mean"), rotation_deg_median=("rotation_error_deg", "median"),
                misalignment_px_median=("misalignment_px", "median"), misalignment_px_mean=("misalignment_px", "mean"), seconds_mean=("seconds", "mean")).reset_index()
    return out.astype({"frames": "int64"})


def frame_counts(frames: pd.DataFrame, bench: pd.DataFrame, settings: BenchmarkSettings, variants: dict | None = None) -> dict:
    """How many synthetic frames there were, registered, and each variant scored (``variants``: the ones
    ``run_pose_benchmark`` ran, default ``settings.variants()``), with their blur lengths (the summary JSON)."""
    registered = frames[frames.registered]
    scored = bench[(bench.reference == "midpoint") & (bench.start == "registered") & np.isfinite(bench.rotation_error_deg) & np.isfinite(bench.translation_error)]

    def px(values):
        values = pd.Series(values, dtype="float64")
        return {"min": float(values.min()), "median": float(values.median()), "max": float(values.max())} if len(values) else None

    return {
        "size_by": settings.size_by, "blur_px_range": list(settings.blur_px) if settings.size_by == "pixels" else None,
        "total": int(len(frames)), "registered": int(len(registered)), "blur_source": settings.blur_source,
        "per_blur": {src: {"total": int((frames.blur == src).sum()), "registered": int((registered.blur == src).sum()),
                           "per_variant": {variant: int(((scored.variant == variant) & (scored.blur == src)).sum())
                                           for variant in (settings.variants() if variants is None else variants)}} for src in settings.sources()},
        "per_variant": {variant: int((scored.variant == variant).sum()) for variant in (settings.variants() if variants is None else variants)},
        "blur_px": px(frames.blur_px), "blur_px_registered": px(registered.blur_px), "blur_px_failed": px(frames.blur_px[~frames.registered]),
        "offset_start": ({"spacing": settings.initial_offset_spacing, "deg": settings.initial_offset_deg}
                         if settings.initial_offset_spacing > 0 or settings.initial_offset_deg > 0 else None),
    }


def summary_markdown(scene: str, summary: pd.DataFrame, ran_on: str = "", counts: dict | None = None, frames: pd.DataFrame | None = None) -> str:
    """The summary as Markdown; ``ran_on`` (e.g. "cpu, rasterizer torch") is stated under the title, ``counts``
    (:func:`frame_counts`) and the ``frames`` table below it."""
    lines = [f"# Pose benchmark: {scene}", "", "Errors of the localised synthetic blurry frames (GS-Blur-style paths) after each refinement variant.", ""]
    if counts is not None and counts.get("per_blur"):
        for src, c in counts["per_blur"].items():
            lines += [f"Frames made as {BLUR_LABELS[src]}: {c['registered']} of {c['total']} registered; scored per variant: "
                      + ", ".join(f"{k} {n}" for k, n in c.get("per_variant", {}).items()) + ".", ""]
    if ran_on:
        lines += [f"Ran on {ran_on}.", ""]
    if counts is not None:
        sized = (f"sized to {counts['blur_px_range'][0]:g}-{counts['blur_px_range'][1]:g} px of blur" if counts["size_by"] == "pixels"
                 else "sized in camera spacings (GS-Blur)")
        blur = counts["blur_px"]
        lines += [f"**{counts['registered']} of {counts['total']} synthetic frames registered** (paths {sized}"
                  + (f"; blur {blur['min']:.1f}-{blur['max']:.1f} px, median {blur['median']:.1f}" if blur else "") + "). Frames scored per variant: "
                  + ", ".join(f"{k} {v}" for k, v in counts["per_variant"].items()) + ".", ""]
        if counts.get("offset_start"):
            off = counts["offset_start"]
            lines += [f"The offset start: each registered pose rotated by {off['deg']:g} deg and its centre moved by {off['spacing']:g} mean camera "
                      "spacings, in random directions, then refined like the registered one.", ""]
    if frames is not None and len(frames):
        lines += ["| frame | from view | made by | target blur (px) | blur (px) | registered |", "|---|---|---|---|---|---|"]
        for _, f in frames.iterrows():
            target = "—" if np.isnan(f.target_px) else f"{f.target_px:.1f}"
            lines.append(f"| {f.view} | {f.source_view} | {f.blur} | {target} | {f.blur_px:.1f} | {'yes' if f.registered else 'no: ' + f.reason.replace('|', '/')} |")
        lines.append("")
    order = {**{b: i for i, b in enumerate(BLUR_SOURCES)}, "registered": 0, "offset": 1, "midpoint": 0, "mean": 1}
    keys = sorted(summary[["blur", "start", "reference"]].drop_duplicates().itertuples(index=False), key=lambda k: tuple(order.get(x, 9) for x in k))
    for blur, start, ref in keys:
        part = summary[(summary.blur == blur) & (summary.start == start) & (summary.reference == ref)]
        base = part[part.variant == "none"]
        lines += [f"## {BLUR_LABELS[blur][0].upper() + BLUR_LABELS[blur][1:]}: from the {start} start, against the path's {ref} pose", "",
                  f"Like for like: every row over the same {part.frames.iloc[0]} frames, those every variant scored (each variant's own count "
                  "is above). Reduction: of the mean translation / rotation error against no refinement (none).", "",
                  "| refinement | frames | misalignment median (px) | misalignment mean (px) | translation mean (spacings) | translation median | rotation mean (deg) | rotation median | reduction transl. / rot. | s per frame |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for _, r in part.iterrows():
            red = "—"
            if len(base) and r.variant != "none":
                b = base.iloc[0]
                red = f"{1 - r.translation_spacing_mean / b.translation_spacing_mean:+.0%} / {1 - r.rotation_deg_mean / b.rotation_deg_mean:+.0%}"
            lines.append(f"| {r.variant} | {r.frames} | {r.misalignment_px_median:.3f} | {r.misalignment_px_mean:.3f} | {r.translation_spacing_mean:.3f} | {r.translation_spacing_median:.3f} | "
                         f"{r.rotation_deg_mean:.4f} | {r.rotation_deg_median:.4f} | {red} | {r.seconds_mean:.1f} |")
        lines.append("")
    return "\n".join(lines)
