"""BPR's settings (config key ``refine_bpr``): the objective's terms and weights, the optimiser, the kernel
estimate, the colour model and where it runs."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import settings_from_config
from ..colour_models import check_model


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
    # Per-direction steps (None: lr_rotation / lr_translation): each of the six pose parameters moves by
    # step_px image pixels per Adam step (bpr.objective.pixel_steps), decaying like the learning rates.
    step_px: float | None = None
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
    # The refinement model: trajectory (the default: the blurry frame as the mean of renders along a fitted exposure
    # path, bpr.trajectory; the target at the path's mean pose) | bpr (the paper's two terms at one pose).
    model: str = "trajectory"
    trajectory_samples: int = 4  # renders along the path per loss evaluation (full resolution)
    trajectory_order: int = 2  # Bézier order of the path: 1 start/end, 2 also a middle control (a curved shake; rows read out beyond the exposure)
    trajectory_iterations: int = 12
    trajectory_downsample: int = 4  # the mean render and the blurry frame are compared area-downsampled by this
    trajectory_lr_factor: float = 4.0  # x lr_rotation / lr_translation for the path's control points
    # The path's fit (bpr.levenberg): lm (Levenberg-Marquardt on the residual image, forward renders only) | adam
    # (bpr.optimise.minimise with trajectory_iterations and trajectory_lr_factor).
    trajectory_solver: str = "lm"
    trajectory_evaluations: int = 10  # lm: at most this many loss evaluations after the start's (each trajectory_samples forward renders)
    trajectory_min_step_px: float = 0.01  # lm: stop when a kept step moves no sample's image by more than this (RMS px)
    # Rolling shutter (model trajectory): the rows are read out top to bottom over rolling_shutter_ms, each row seen at
    # its own time along the path, which spans exposure_ms (0: global shutter); by default the read-out is estimated
    # per frame within rolling_shutter_range_ms (a global shutter comes out near 0).
    rolling_shutter_ms: float = 0.0
    exposure_ms: float = 16.0
    rolling_shutter_bands: int = 8
    # How the read-out is rendered: warp (each sample rendered once, every row then moved by its own pose offset along
    # the path through the render's depth: first order in that offset, no extra renders) | bands (each band of rows
    # rendered at its own pose: rolling_shutter_bands renders per sample).
    rolling_shutter_model: str = "warp"
    # [min, max] ms: the trajectory model's Levenberg-Marquardt fit estimates the read-out within this range (one more
    # parameter, started at rolling_shutter_ms clamped into the range); None, model bpr or solver adam: fixed at
    # rolling_shutter_ms.
    rolling_shutter_range_ms: tuple[float, float] | None = (0.0, 40.0)
    min_coverage: float = 0.9
    divergence_factor: float = 3.0
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda
    backend: str = "auto"  # auto | torch | gsplat

    def __post_init__(self):
        check_model(self.colour_model, "refine_bpr.colour_model")
        if self.model not in ("bpr", "trajectory"):
            raise ValueError(f"refine_bpr.model is {self.model!r}; use bpr or trajectory")
        if self.rolling_shutter_ms > 0 and self.model != "trajectory":
            raise ValueError(f"refine_bpr.rolling_shutter_ms is {self.rolling_shutter_ms} but model is {self.model!r}: the read-out is modelled "
                             "along the exposure path only; set model: trajectory or rolling_shutter_ms: 0")
        if self.rolling_shutter_model not in ("warp", "bands"):
            raise ValueError(f"refine_bpr.rolling_shutter_model is {self.rolling_shutter_model!r}; use warp or bands")
        if self.trajectory_solver not in ("lm", "adam"):
            raise ValueError(f"refine_bpr.trajectory_solver is {self.trajectory_solver!r}; use lm or adam")
        for key in ("trajectory_evaluations", "trajectory_iterations", "trajectory_samples", "rolling_shutter_bands"):
            if int(getattr(self, key)) < 1:
                raise ValueError(f"refine_bpr.{key} is {getattr(self, key)}; it must be at least 1")
        if self.rolling_shutter_range_ms is not None:
            bounds = list(self.rolling_shutter_range_ms)
            if len(bounds) != 2 or not 0 <= float(bounds[0]) <= float(bounds[1]):
                raise ValueError(f"refine_bpr.rolling_shutter_range_ms is {self.rolling_shutter_range_ms}; give [min, max] ms with 0 <= min <= max, or null")
            object.__setattr__(self, "rolling_shutter_range_ms", (float(bounds[0]), float(bounds[1])))
        if self.rolling_shutter_ms < 0 or self.exposure_ms <= 0:
            raise ValueError(f"refine_bpr.rolling_shutter_ms ({self.rolling_shutter_ms}) must be >= 0 and exposure_ms ({self.exposure_ms}) > 0")

    @classmethod
    def from_config(cls, cfg: dict) -> "BPRSettings":
        return settings_from_config(cls, cfg, "refine_bpr")
