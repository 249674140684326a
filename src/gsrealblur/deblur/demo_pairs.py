"""Rule ``demo_dynamic``: the demo's paired dynamic set, so that ``make demo`` shows CutMix-Dynamic at work.

The demo capture is a static room: nothing in it moves, so the Dynamic Objects Bank has nothing to bank unless a
paired dataset of moving objects is configured (``dynamic_bank.extra``). This rule makes a small one from real
photos of people that the clone ships (the Lund street photos, BSD-2, ``tests/data/lund/SOURCE.md``): every
person the weights-free detector (:class:`gsrealblur.deblur.detect.HogPeopleDetector`) finds in a photo is
smeared along a straight line — ``blur_px`` long at ``angles_deg`` from the x axis, in linear light — inside a
box around them that blends into the untouched photo over ``feather_px``, as when a person walks past a camera
that holds still. Each (length, angle) gives one pair, written in the bank's ``folders`` layout: ``blurry/`` and
``sharp/`` with the same file names (``<photo>_l<length>_a<angle>.png``), plus ``pairs.json`` (the boxes used).

It is demo data, not a benchmark: real dynamic pairs (GoPro, REDS, HIDE) have the whole exposure's motion, the
camera's as well as the object's.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..io import atomic_dir, linear_to_srgb, read_image, srgb_to_linear, write_image
from .detect import HogPeopleDetector

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoDynamicSettings:
    """Config key ``demo_dynamic`` (the photos themselves are the rule's input files, ``demo_dynamic.photos``)."""

    photos: list[str] = field(default_factory=list)  # photos of people (8-bit sRGB files); empty: no pairs
    blur_px: list[float] = field(default_factory=lambda: [5.0, 9.0])  # lengths of the object's motion (px)
    angles_deg: list[float] = field(default_factory=lambda: [0.0, 60.0])  # directions of the motion (degrees from x)
    min_score: float = 0.5  # HOG detections below this are not blurred
    margin: float = 0.15  # the blurred box extends the detection by this share of its size on each side
    feather_px: int = 8  # the blurred box fades into the sharp photo over this many pixels

    @classmethod
    def from_config(cls, cfg: dict) -> "DemoDynamicSettings":
        from ..config import settings_from_config

        return settings_from_config(cls, cfg, "demo_dynamic")


def line_kernel(length: float, angle_deg: float, supersample: int = 8) -> np.ndarray:
    """A normalised straight-line blur kernel of ``length`` px at ``angle_deg`` from the x axis (y down: a
    positive angle rises), odd square size, drawn anti-aliased on a ``supersample`` x finer grid, area-downsampled
    and made point-symmetric."""
    size = int(np.ceil(length)) | 1
    big = np.zeros((size * supersample, size * supersample), np.float32)
    c = (size * supersample - 1) / 2.0
    dx, dy = np.cos(np.radians(angle_deg)) * (length - 1) * supersample / 2.0, -np.sin(np.radians(angle_deg)) * (length - 1) * supersample / 2.0
    shift = 4  # sub-pixel end points (cv2.line's fixed point)
    pt = lambda x, y: (int(round((c + x) * 2**shift)), int(round((c + y) * 2**shift)))  # noqa: E731
    cv2.line(big, pt(-dx, -dy), pt(dx, dy), 1.0, thickness=supersample, lineType=cv2.LINE_AA, shift=shift)
    kernel = cv2.resize(big, (size, size), interpolation=cv2.INTER_AREA)
    kernel = kernel + kernel[::-1, ::-1]  # a line through the centre is point-symmetric: no sub-pixel shift of the image
    return kernel / kernel.sum()


def _box_mask(shape: tuple[int, int], boxes: list[tuple[int, int, int, int]], margin: float, feather: int) -> np.ndarray:
    """1 inside the (widened) boxes, fading to 0 over ``feather`` px outside them."""
    h, w = shape
    mask = np.zeros((h, w), np.float32)
    for x, y, bw, bh in boxes:
        mx, my = int(round(bw * margin)), int(round(bh * margin))
        mask[max(0, y - my) : min(h, y + bh + my), max(0, x - mx) : min(w, x + bw + mx)] = 1.0
    if feather > 0:
        mask = cv2.GaussianBlur(mask, (0, 0), feather / 2.0)
        mask = np.clip(mask * 2.0, 0.0, 1.0)  # the box itself stays fully blurred
    return mask


def object_motion_blur(sharp: np.ndarray, boxes: list[tuple[int, int, int, int]], length: float, angle_deg: float,
                       margin: float = 0.15, feather: int = 8) -> np.ndarray:
    """``sharp`` (float32 sRGB in [0, 1], (H, W, 3)) with the regions of ``boxes`` (x, y, w, h) motion-blurred in
    linear light, blended into the untouched photo by a feathered mask."""
    linear = srgb_to_linear(sharp).astype(np.float32)
    moved = cv2.filter2D(linear, -1, line_kernel(length, angle_deg), borderType=cv2.BORDER_REFLECT)
    mask = _box_mask(sharp.shape[:2], boxes, margin, feather)[..., None]
    return np.clip(linear_to_srgb(mask * moved + (1.0 - mask) * linear), 0.0, 1.0).astype(np.float32)


def make_demo_pairs(photos: list[str | Path], settings: DemoDynamicSettings, out_dir: str | Path) -> dict:
    """Rule ``demo_dynamic``: ``out_dir/{blurry,sharp}/<photo>_l<length>_a<angle>.png`` for every photo with a
    person in it, and ``out_dir/pairs.json``; returns that summary. A photo without a detection gives no pair
    (and is listed in the summary)."""
    detector = HogPeopleDetector(settings.min_score)
    summary: dict = {"pairs": [], "photos_without_people": [], "settings": {k: v for k, v in settings.__dict__.items() if k != "photos"}}
    with atomic_dir(Path(out_dir)) as tmp:
        (tmp / "blurry").mkdir()
        (tmp / "sharp").mkdir()
        for photo in photos:
            photo = Path(photo)
            sharp = read_image(photo)
            boxes = [d.box for d in detector(sharp)]
            if not boxes:
                log.warning("demo_dynamic: no person found in %s; it gives no pair", photo)
                summary["photos_without_people"].append(photo.name)
                continue
            for length in settings.blur_px:
                for angle in settings.angles_deg:
                    name = f"{photo.stem}_l{length:g}_a{angle:g}.png"
                    write_image(tmp / "sharp" / name, sharp)
                    write_image(tmp / "blurry" / name, object_motion_blur(sharp, boxes, length, angle, settings.margin, settings.feather_px))
                    summary["pairs"].append({"name": name, "photo": photo.name, "blur_px": length, "angle_deg": angle,
                                             "boxes": [list(map(int, b)) for b in boxes]})
        (tmp / "pairs.json").write_text(json.dumps(summary, indent=2) + "\n")
    log.info("demo_dynamic: %d pairs from %d photos (%d without a person)", len(summary["pairs"]), len(photos), len(summary["photos_without_people"]))
    return summary
