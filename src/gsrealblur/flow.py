"""Alignment in pixels: dense optical flow between two images on one pixel grid, and the alignment table.

The one flow measure of the project (OpenCV DIS, medium preset, on 8-bit grey): its median magnitude in
pixels over *covered* pixels (render alpha >= ``score.hole_alpha``: no holes of the 3DGS model) that are
*textured* (grey gradient magnitude >= ``min_gradient`` per pixel on [0, 1]: flow is unreliable on flat
colour). Two users:

- ``analysis.alignment`` (scenes with ground truth): the sharp target against the exact ground-truth sharp
  image (:func:`flow_stats`);
- ``curate.score`` (every scene, no ground truth): the indicator ``flow_lowfreq_px``, the same measure
  between the colour-mapped render and the blurry frame after both are area-downsampled by ``factor``
  (:func:`lowfreq_flow`). Motion blur smears the blurry frame around its exposure's mean position; at a
  quarter of the resolution the smear is mostly averaged away in both images, so the flow that remains
  is the render's misalignment against the blurry frame's content. On the demo (blur 4-36 px) it reads the
  true misalignment against the mean-exposure ground truth with a median error under 0.1 px
  (docs/method.md, "Without ground truth").

Layer 0 (numpy and OpenCV, no torch). Images are float32 sRGB (H, W, 3) in [0, 1] on the same grid.
"""

from __future__ import annotations

import cv2
import numpy as np

from .io import to_uint8

MIN_GRADIENT = 0.02  # per pixel, intensities in [0, 1]: flow is measured where the reference has texture
MIN_PIXELS = 200  # fewer measured (full-resolution) pixels: the median is not reported (NaN)
LOWFREQ_FACTOR = 4  # score.flow_downsample's default (as lowfreq_psnr's x4)

REFERENCES = ("mean", "mid")  # the ground-truth pose of a blurry frame a target is compared with (analysis.alignment)
POSES = ("initial", "refined")  # the pose the target is rendered at


def grey8(image: np.ndarray) -> np.ndarray:
    """8-bit grey of a float sRGB (H, W, 3) image in [0, 1]."""
    return cv2.cvtColor(to_uint8(image), cv2.COLOR_RGB2GRAY)


def flow_magnitude(reference: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(H, W) length in pixels of the dense optical flow (DIS, medium preset) from ``reference`` to ``target``:
    where each reference pixel's content is found in the target."""
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    flow = dis.calc(grey8(reference), grey8(target), None)
    return np.hypot(flow[..., 0], flow[..., 1])


def textured(image: np.ndarray, min_gradient: float = MIN_GRADIENT) -> np.ndarray:
    """Pixels whose grey gradient magnitude (Sobel / 8, per pixel, on [0, 1]) reaches ``min_gradient``."""
    grey = grey8(image).astype(np.float32) / 255.0
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    return np.hypot(gx, gy) >= min_gradient


def flow_stats(reference: np.ndarray, target: np.ndarray, covered: np.ndarray, min_gradient: float = MIN_GRADIENT,
               min_pixels: int = MIN_PIXELS) -> dict[str, float]:
    """Flow ``reference`` -> ``target`` over ``covered`` (bool (H, W)) pixels where ``reference`` is textured:
    ``flow_median_px``, ``flow_p90_px`` (NaN under ``min_pixels`` measured pixels) and ``flow_pixels``."""
    magnitude = flow_magnitude(reference, target)
    measured = covered & textured(reference, min_gradient)
    n = int(measured.sum())
    enough = n >= min_pixels
    return {"flow_median_px": float(np.median(magnitude[measured])) if enough else float("nan"),
            "flow_p90_px": float(np.percentile(magnitude[measured], 90)) if enough else float("nan"), "flow_pixels": n}


def area_downsample(image: np.ndarray, factor: int) -> np.ndarray:
    """(H, W[, C]) averaged over ``factor`` x ``factor`` blocks, the trailing rows/columns dropped (the grid of
    ``photometric.lowpass``); bool images give True where the whole block is True."""
    if factor <= 1:
        return image
    h, w = image.shape[0] // factor, image.shape[1] // factor
    blocks = image[: h * factor, : w * factor].reshape(h, factor, w, factor, *image.shape[2:])
    return blocks.all(axis=(1, 3)) if image.dtype == bool else blocks.mean(axis=(1, 3), dtype=np.float64).astype(np.float32)


def lowfreq_flow(render: np.ndarray, blurry: np.ndarray, covered: np.ndarray, factor: int = LOWFREQ_FACTOR, min_gradient: float = MIN_GRADIENT,
                 min_pixels: int = MIN_PIXELS) -> float:
    """Score's ``flow_lowfreq_px``: the median flow magnitude from ``render`` (already mapped by the pair's
    colour model) to ``blurry`` after both are :func:`area_downsample`\\ d by ``factor``, in full-resolution
    pixels (``factor`` x the analysed ones), over blocks entirely ``covered`` (bool (H, W)) where the
    downsampled render is textured (``min_gradient`` per analysed pixel). NaN when the measured blocks cover
    under ``min_pixels`` full-resolution pixels."""
    factor = max(1, int(factor))
    if render.shape != blurry.shape:
        raise ValueError(f"render {render.shape} and blurry frame {blurry.shape} differ in size")
    small = flow_stats(area_downsample(render, factor), area_downsample(blurry, factor), area_downsample(covered.astype(bool), factor),
                       min_gradient, max(1, -(-min_pixels // (factor * factor))))
    return factor * small["flow_median_px"]


def alignment_table(summaries: dict[str, dict], with_scene: bool = True) -> list[str]:
    """The alignment table (Markdown lines, header first) of ``{scene: summary}``, each summary
    ``{reference: {pose: {pairs, flow_median_px, flow_p90_px, psnr, ssim}}}`` (``analysis.alignment.alignment_summary``);
    ``with_scene``: a first column naming the scene. The rule alignment's page and the dataset card print it."""
    head = ["ground truth at", "target rendered at", "pairs", "flow median (px)", "flow p90 (px)", "PSNR (dB)", "SSIM"]
    head = ["scene", *head] if with_scene else head
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for scene, summary in summaries.items():
        for ref in REFERENCES:
            for pose in POSES:
                s = (summary or {}).get(ref, {}).get(pose)
                if s:
                    cells = [f"{ref} exposure pose", f"{pose} pose", str(s["pairs"]), f"{s['flow_median_px']:.3f}", f"{s['flow_p90_px']:.3f}",
                             f"{s['psnr']:.2f}", f"{s['ssim']:.4f}"]
                    lines.append("| " + " | ".join([scene, *cells] if with_scene else cells) + " |")
    return lines
