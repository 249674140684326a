"""Rule ``score``: a quality score and weights-free reliability indicators for every (blurry, render) pair.

Indicators (all per pair):
- ``hole_share``: share of render pixels whose coverage alpha is below ``hole_alpha`` (holes in the model);
- ``camera_distance``: distance from the refined blurry camera centre to the nearest 3DGS training camera,
  in mean spacings of consecutive sharp cameras (extrapolation away from what the model saw);
- ``centroid_offset_px``: residual blur-kernel centroid offset after BPR (refine_bpr's final value);
- ``lowfreq_psnr``: PSNR (dB) between the x4 area-downsampled render, mapped by the pair's colour model,
  and blurry frame (low frequencies agree when the pose matches; blur barely changes them), over the blocks
  the render covers entirely (alpha >= ``hole_alpha``): a hole is not compared as black content. NaN when
  no block is covered (``filter.min_lowfreq_psnr``, when set, rejects such a pair; ``max_hole_share`` does);
- ``flow_lowfreq_px``: the render's misalignment against the blurry frame in full-resolution pixels, without
  ground truth: the median magnitude of the dense optical flow (OpenCV DIS, as the rule ``alignment``
  measures against ground truth) from the colour-mapped render to the blurry frame, both area-downsampled
  by ``flow_downsample`` (where motion blur is mostly averaged away), over blocks the render covers
  entirely (alpha >= ``hole_alpha``) and that are textured (``gsrealblur.flow.lowfreq_flow``; NaN with
  too little texture). On the demo it tracks the true misalignment against the mean-exposure ground
  truth (Spearman 0.93 over the refined pairs, median error under 0.1 px; docs/method.md, "Without ground truth");
- ``colour_model`` / ``colour_coefficients``: the colour model render -> blurry frame (gsrealblur.photometric,
  fitted on the pair averaged over ``colour_fit_downsample`` pixels per side; 12 numbers ``[A | b]``): the
  exposure and white-balance difference between the two passes, applied before the two comparisons;
- ``blur_magnitude_px`` / ``blur_minor_px`` / ``blur_orientation_deg``: the project's one blur measure
  (``gsrealblur.bpr.kernel.measure_blur``, config key ``blur_kernel``, also ``blur_stats``') between the
  colour-mapped render and the blurry frame, on ``device`` (auto = CUDA when available; recorded per pair).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from ..bpr.kernel import BlurMeasureSettings, measure_blur
from ..geometry import camera_center, quat_to_rotmat
from ..geometry.align import mean_spacing
from ..flow import LOWFREQ_FACTOR, lowfreq_flow
from ..io import SCORES_SCHEMA, read_image, write_table
from ..metrics import make_scorer
from ..photometric import apply_colour, as_list, check_model, fit_lowpassed, lowfreq_psnr
from ..tensors import describe_device, pick_device, set_torch_threads
from .filter import HOLE_ALPHA

log = logging.getLogger(__name__)



@dataclass(frozen=True)
class ScoreSettings:
    """Config key ``score``."""

    scorer: str = "auto"  # auto | musiq | piqe | another pyiqa metric name
    weights: str | None = None  # local checkpoint for a learned scorer (never downloaded)
    hole_alpha: float = HOLE_ALPHA  # also the patches' hole threshold in filter
    colour_model: str = "gain_offset"  # none | gain_offset | affine (gsrealblur.photometric)
    colour_fit_downsample: int = 16  # full-resolution pixels per side averaged for the colour fit
    flow_downsample: int = LOWFREQ_FACTOR  # flow_lowfreq_px: full-resolution pixels per side averaged before the flow
    device: str = "auto"  # auto | cpu | cuda: where the kernel estimate runs

    def __post_init__(self):
        check_model(self.colour_model, "score.colour_model")
        if self.flow_downsample < 1:
            raise ValueError(f"score.flow_downsample must be at least 1, not {self.flow_downsample}")

    @classmethod
    def from_config(cls, cfg: dict) -> "ScoreSettings":
        from ..config import settings_from_config

        return settings_from_config(cls, cfg, "score")


def pose_centre(row) -> np.ndarray:
    """World-space camera centre of a world-to-camera pose row (qw..qz, tx..tz)."""
    return camera_center(quat_to_rotmat([row["qw"], row["qx"], row["qy"], row["qz"]]), np.array([row["tx"], row["ty"], row["tz"]], np.float64))


def camera_centres(poses: pd.DataFrame) -> np.ndarray:
    """(N, 3) camera centres of a pose table's rows, in row order."""
    return np.array([pose_centre(r) for _, r in poses.iterrows()]).reshape(-1, 3)


def score_scene(scene: str, renders: pd.DataFrame, refined: pd.DataFrame, sharp_poses: pd.DataFrame, settings: ScoreSettings, out_path,
                num_threads: int = 2, kernel: BlurMeasureSettings = BlurMeasureSettings()) -> pd.DataFrame:
    """Score every pair of ``renders``; ``num_threads``: torch's CPU threads (the job's granted threads);
    ``kernel``: the blur measure (config ``blur_kernel``, shared with ``blur_stats``)."""
    set_torch_threads(num_threads)
    device = pick_device(settings.device, "score.device")
    where = describe_device(device)
    log.info("scene %s: scoring on %s, %d torch threads", scene, where, torch.get_num_threads())
    scorer = make_scorer(settings.scorer, settings.weights)
    train = sharp_poses[sharp_poses.registered & ~sharp_poses.held_out].sort_values("index")
    train_centres = camera_centres(train)
    ordered = camera_centres(sharp_poses[sharp_poses.registered].sort_values("index"))
    spacing = mean_spacing(ordered) if len(ordered) > 1 else float("nan")
    ref = refined.set_index("index")
    rows, t0 = [], time.perf_counter()
    for i, pair in enumerate(renders.sort_values("index").itertuples(index=False)):
        r = ref.loc[pair.index]
        render, blurry = read_image(pair.sharp_path), read_image(pair.blurry_path)
        quality = scorer.score(render)  # the render as it will be packed (before any colour mapping)
        alpha = read_image(pair.alpha_path)
        alpha = alpha if alpha.ndim == 2 else alpha[..., 0]
        centre = pose_centre(r)
        dist = float(np.linalg.norm(train_centres - centre, axis=1).min() / spacing) if len(train_centres) and spacing > 0 else float("nan")
        render_t, blurry_t = torch.from_numpy(render).to(device).double(), torch.from_numpy(blurry).to(device).double()
        coeffs = fit_lowpassed(render_t, blurry_t, settings.colour_model, settings.colour_fit_downsample, torch.from_numpy(alpha).to(device).double())
        if settings.colour_model != "none":
            render_t = apply_colour(render_t, coeffs)
            render = render_t.cpu().numpy().astype(np.float32)
        ks = measure_blur(render_t, blurry_t, kernel)
        rows.append({
            "scene": scene, "index": int(pair.index), "name": pair.name, "quality": quality, "quality_scorer": scorer.name,
            "hole_share": float((alpha < settings.hole_alpha).mean()), "camera_distance": dist,
            "centroid_offset_px": float(r["centroid_offset_final_px"]), "lowfreq_psnr": lowfreq_psnr(render, blurry, covered=alpha >= settings.hole_alpha),
            "flow_lowfreq_px": lowfreq_flow(render, blurry, alpha >= settings.hole_alpha, settings.flow_downsample),
            "blur_magnitude_px": ks["magnitude_px"], "blur_minor_px": ks["minor_px"], "blur_orientation_deg": ks["orientation_deg"], "device": where,
            "colour_model": settings.colour_model, "colour_coefficients": as_list(coeffs),
        })
        if (i + 1) % 10 == 0 or i + 1 == len(renders):
            log.info("scene %s: scored %d/%d pairs (%.1f s)", scene, i + 1, len(renders), time.perf_counter() - t0)
    table = write_table(pd.DataFrame(rows, columns=SCORES_SCHEMA.names), out_path, SCORES_SCHEMA)
    if len(table):
        log.info("scene %s: %s median %.1f, holes median %.3f, camera distance median %.2f spacings, blur median %.1f px, "
                 "low-frequency flow median %.2f px", scene, scorer.name, table.quality.median(), table.hole_share.median(),
                 table.camera_distance.median(), table.blur_magnitude_px.median(), table.flow_lowfreq_px.median())
    return table
