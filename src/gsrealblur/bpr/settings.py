"""BPR's settings (config key ``refine_bpr``): the objective's terms and weights, the optimiser, the kernel
estimate, the colour model and where it runs."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import settings_from_config
from ..photometric import check_model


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
    # The refinement model: bpr (the paper's two terms at one pose) | trajectory (the blurry frame as the mean
    # of renders along a fitted exposure path, bpr.trajectory; the target at the path's mean pose).
    model: str = "bpr"
    # Demo setting: 4 samples x 12 iterations, ~7.7 s per 320x240 frame on 2 cores (BPR ~5.2 s; docs/method.md, BPR).
    trajectory_samples: int = 4  # renders along the path per iteration (full resolution, forward and backward)
    trajectory_order: int = 1  # Bézier order of the path: 1 start/end, 2 also a middle control
    trajectory_iterations: int = 12
    trajectory_downsample: int = 4  # the mean render and the blurry frame are compared area-downsampled by this
    trajectory_lr_factor: float = 4.0  # x lr_rotation / lr_translation for the path's control points
    min_coverage: float = 0.9
    divergence_factor: float = 3.0
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda
    backend: str = "auto"  # auto | torch | gsplat

    def __post_init__(self):
        check_model(self.colour_model, "refine_bpr.colour_model")
        if self.model not in ("bpr", "trajectory"):
            raise ValueError(f"refine_bpr.model is {self.model!r}; use bpr or trajectory")

    @classmethod
    def from_config(cls, cfg: dict) -> "BPRSettings":
        return settings_from_config(cls, cfg, "refine_bpr")
