"""Alignment in pixels: how far a pair's sharp target sits from where the blurry frame's content is.

For a scene with ground truth (the demo's captures) every pair's sharp target — the 3DGS render at the
refined pose, and for comparison the render at the initial (registered) pose — is compared with the exact
ground-truth sharp image at two poses of the blurry frame's exposure: its *mean* pose (chordal mean
rotation, mean camera centre: where a blur kernel's centroid points) and its *mid* pose (mid-exposure).
The ground-truth image is ray cast by the demo's renderer with the true camera, converted to sRGB as the
capture is, and resampled to the pair's undistorted PINHOLE grid by the same COLMAP undistortion the
blurry frame went through, so target and truth share one pixel grid.

Per comparison: the dense optical flow (OpenCV DIS, medium preset, on 8-bit grey) from truth to target,
its median magnitude in pixels over *covered* (render alpha >= ``hole_alpha``) and *textured* (truth's
gradient magnitude >= ``min_gradient``, flow is unreliable on flat colour) pixels (``gsrealblur.flow``,
the measure score's real-scene indicator ``flow_lowfreq_px`` uses too), and PSNR / SSIM over covered
pixels. Images are float32 sRGB in [0, 1]; poses world-to-camera, quaternions wxyz.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..flow import MIN_GRADIENT, MIN_PIXELS, POSES, REFERENCES, alignment_table, flow_stats
from ..geometry import quat_to_rotmat
from ..io import ALIGNMENT_SCHEMA, read_image, to_uint8, write_table
from ..metrics import psnr, ssim
from .pose_accuracy import with_mean_exposure_poses

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AlignmentSettings:
    hole_alpha: float = 0.5  # score.hole_alpha: render pixels below it are not compared
    min_gradient: float = MIN_GRADIENT  # per pixel, intensities in [0, 1]: flow is measured where the truth has texture
    min_pixels: int = MIN_PIXELS  # fewer covered, textured pixels: the flow median is not reported (NaN)


def compare(truth: np.ndarray, target: np.ndarray, covered: np.ndarray, settings: AlignmentSettings) -> dict[str, float]:
    """The misalignment of ``target`` against ``truth`` over ``covered`` pixels (bool (H, W)): the flow
    truth -> target (``flow.flow_stats``) and PSNR / SSIM over the covered pixels."""
    cover = covered.astype(np.float32)[..., None]
    return {**flow_stats(truth, target, covered, settings.min_gradient, settings.min_pixels),
            "psnr": psnr(truth, target, cover), "ssim": ssim(truth, target, cover)}


def ground_truth_image(scene, row: pd.Series, K: np.ndarray, width: int, height: int, supersample: int, camera=None) -> np.ndarray:
    """The exact sharp image of ground-truth pose ``row`` (linear ray cast averaged over ``supersample``^2 pixel
    offsets, as the demo's sharp frames, without their noise), encoded as the capture's videos are by ``camera``
    (its ``DemoSettings``: gain, clipping, tone curve; ``capture.demo.display``; default: sRGB), float in [0, 1]."""
    import torch

    from ..capture.demo import DemoSettings, display, render

    rot = quat_to_rotmat(np.array([row.qw, row.qx, row.qy, row.qz]))
    t = np.array([row.tx, row.ty, row.tz])
    ss = max(1, supersample)
    offsets = [((a + 0.5) / ss, (b + 0.5) / ss) for b in range(ss) for a in range(ss)]
    with torch.no_grad():
        linear = torch.stack([render(scene, rot, t, K, width, height, o).rgb for o in offsets]).mean(0).numpy()
    return display(linear, camera if camera is not None else DemoSettings()).astype(np.float32)


def undistorter(sfm_dir: str | Path):
    """A function that resamples an sRGB frame-sized image to the scene's undistorted PINHOLE grid exactly as
    estimate_pose resamples the blurry frames (pycolmap.undistort_image with the SfM camera), through 8 bits as
    the frames are stored (a Bitmap from the array: the same pixels as a PNG round trip)."""
    import pycolmap

    rec = pycolmap.Reconstruction(str(Path(sfm_dir) / "sparse"))
    (_, camera), = rec.cameras.items()
    options = pycolmap.UndistortCameraOptions()

    def undistort(image: np.ndarray) -> np.ndarray:
        und, _ = pycolmap.undistort_image(options, pycolmap.Bitmap.from_array(to_uint8(image)), camera)
        return und.to_array().astype(np.float32) / 255.0

    return undistort


def scene_alignment(scene_name: str, gt: pd.DataFrame, frames: pd.DataFrame, poses_initial: pd.DataFrame, refined: pd.DataFrame,
                    renders: pd.DataFrame, cameras: pd.DataFrame, ply: str | Path, sfm_dir: str | Path, demo: dict,
                    settings: AlignmentSettings, out_path: str | Path, backend: str = "auto", device: str = "cpu") -> pd.DataFrame:
    """Rule ``alignment``: one row per refined pair, reference (mean / mid) and pose (initial / refined)."""
    from ..capture.demo import DemoSettings, build_scene, intrinsics

    demo_settings = DemoSettings.from_config(demo)
    truth_scene = build_scene(demo_settings.seed, demo_settings.texture_px_per_m)
    blurry_frames = frames[frames.role == "blurry"].set_index("index")
    width, height = int(blurry_frames.width.iloc[0]), int(blurry_frames.height.iloc[0])
    K = intrinsics(demo_settings) * np.array([[width / demo_settings.width], [height / demo_settings.height], [1.0]])  # extract.downscale
    references = {"mid": gt[gt.role == "blurry"].set_index("index"), "mean": with_mean_exposure_poses(gt)[lambda g: g.role == "blurry"].set_index("index")}
    undistort = undistorter(sfm_dir)
    frozen = target_scene(cameras, ply, backend, device)
    initial = poses_initial.set_index("index")
    rendered = renders.set_index("index")
    rows = []
    todo = refined[refined.status == "refined"].sort_values("index")
    for k, (_, fr) in enumerate(todo.iterrows()):
        i = int(fr["index"])
        source = int(blurry_frames.loc[i, "source_index"])
        targets = pair_targets(frozen, rendered.loc[i], initial.loc[i])
        for ref in REFERENCES:
            truth = undistort(ground_truth_image(truth_scene, references[ref].loc[source], K, width, height, demo_settings.sharp_supersample, demo_settings))
            for pose in POSES:
                target, alpha = targets[pose]
                if truth.shape != target.shape:
                    raise ValueError(f"scene '{scene_name}': the undistorted truth {truth.shape[:2]} and the render {target.shape[:2]} differ in size")
                rows.append({"scene": scene_name, "index": i, "name": fr["name"], "reference": ref, "pose": pose,
                             **compare(truth, target, alpha >= settings.hole_alpha, settings)})
        if (k + 1) % 10 == 0 or k + 1 == len(todo):
            log.info("scene %s: alignment of %d/%d pairs measured", scene_name, k + 1, len(todo))
    return write_table(pd.DataFrame(rows, columns=ALIGNMENT_SCHEMA.names), out_path, ALIGNMENT_SCHEMA)


def target_scene(cameras: pd.DataFrame, ply: str | Path, backend: str, device: str):
    """The scene's 3DGS model frozen on its undistorted camera (``bpr.scene.FrozenScene``), on the alignment's
    device and rasterizer (keys ``alignment.device`` / ``alignment.backend`` in errors)."""
    from ..bpr.scene import Camera, FrozenScene
    from ..tensors import pick_backend, pick_device

    cam = cameras.iloc[0]
    torch_device = pick_device(device, "alignment.device")
    return FrozenScene(ply, Camera(int(cam.width), int(cam.height), float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy)),
                       pick_backend(backend, torch_device, "alignment.backend"), torch_device)


def pair_targets(frozen, rendered: pd.Series, initial: pd.Series) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """A pair's sharp targets and their alphas: ``refined`` (its render, read back from ``rendered``'s files) and
    ``initial`` (``frozen``, a ``bpr.scene.FrozenScene``, rendered at the ``initial`` pose row)."""
    import torch

    from ..geometry.lie import viewmat

    with torch.no_grad():
        rot = torch.from_numpy(quat_to_rotmat([initial.qw, initial.qx, initial.qy, initial.qz])).float()
        image, alpha = frozen.render(viewmat(rot, torch.tensor([initial.tx, initial.ty, initial.tz], dtype=torch.float32)))
    return {"refined": (read_image(rendered["sharp_path"]), read_image(rendered["alpha_path"])[..., 0]),
            "initial": (np.clip(image.cpu().numpy(), 0, 1), alpha.cpu().numpy())}


def photo_alignment(scene_name: str, photos: dict[int, np.ndarray], poses_initial: pd.DataFrame, refined: pd.DataFrame, renders: pd.DataFrame,
                    cameras: pd.DataFrame, ply: str | Path, sfm_dir: str | Path, settings: AlignmentSettings, out_path: str | Path,
                    backend: str = "auto", device: str = "cpu") -> pd.DataFrame:
    """Alignment against real sharp photographs instead of an exact scene: ``photos`` maps a blurry frame's index to
    the sharp photo of its content (float sRGB in [0, 1], already at the extracted frames' size, e.g. the photo a
    synthetic image-space blur was made from), undistorted here like the blurry frame; compared as
    :func:`scene_alignment` compares (reference ``photo``, poses initial / refined), one row per refined pair."""
    undistort = undistorter(sfm_dir)
    frozen = target_scene(cameras, ply, backend, device)
    initial, rendered = poses_initial.set_index("index"), renders.set_index("index")
    rows = []
    for _, fr in refined[(refined.status == "refined") & refined["index"].isin(list(photos))].sort_values("index").iterrows():
        i = int(fr["index"])
        truth = undistort(photos[i])
        for pose, (target, alpha) in pair_targets(frozen, rendered.loc[i], initial.loc[i]).items():
            if truth.shape != target.shape:
                raise ValueError(f"scene '{scene_name}': the undistorted photo {truth.shape[:2]} and the render {target.shape[:2]} of frame {i} differ in size")
            rows.append({"scene": scene_name, "index": i, "name": fr["name"], "reference": "photo", "pose": pose,
                         **compare(truth, target, alpha >= settings.hole_alpha, settings)})
    return write_table(pd.DataFrame(rows, columns=ALIGNMENT_SCHEMA.names), out_path, ALIGNMENT_SCHEMA)


def alignment_summary(table: pd.DataFrame) -> dict:
    """Medians per reference and pose: {reference: {pose: {flow_median_px, flow_p90_px, psnr, ssim, pairs}}}."""
    out = {}
    for (ref, pose), g in table.groupby(["reference", "pose"]):
        finite = g.psnr.replace(np.inf, np.nan)
        out.setdefault(ref, {})[pose] = {"pairs": int(len(g)), "flow_median_px": float(g.flow_median_px.median()),
                                         "flow_p90_px": float(g.flow_p90_px.median()), "psnr": float(finite.median()), "ssim": float(g.ssim.median())}
    return out


def refinement_outcome(refined: pd.DataFrame) -> dict:
    """How the frames of a refinement table ended: ``refined`` (measured above, initial and refined on the same
    pairs), ``flagged`` (index and flags of each: not measured) and ``skipped``."""
    flagged = refined[refined.status == "flagged"].sort_values("index")
    return {"refined": int((refined.status == "refined").sum()), "skipped": int((refined.status == "skipped").sum()),
            "flagged": [{"index": int(r["index"]), "flags": str(r["flags"])} for _, r in flagged.iterrows()]}


def alignment_markdown(scene: str, summary: dict, outcome: dict | None = None) -> str:
    """The rule's Markdown; ``outcome`` (:func:`refinement_outcome`) adds which frames the table leaves out."""
    lines = [f"# Alignment in pixels: {scene}", "",
             "Median over pairs of the per-pair median optical-flow magnitude (covered, textured pixels) between the sharp target and the "
             "exact ground-truth sharp image, and PSNR / SSIM over covered pixels.", "", *alignment_table({scene: summary}, with_scene=False)]
    if outcome is not None:
        flagged = outcome["flagged"]
        lines += ["", f"Initial and refined targets over the same {outcome['refined']} refined pairs. Left out: {len(flagged)} frame(s) the "
                  "refinement flagged" + (" (" + ", ".join(f"{f['index']}: {f['flags']}" for f in flagged) + ")" if flagged else "")
                  + f" and {outcome['skipped']} skipped."]
    return "\n".join(lines) + "\n"
