"""The Dynamic Objects Bank of CutMix-Dynamic: aligned (blurry, sharp) patches of moving objects.

The bank is built from paired datasets whose *sharp* frames contain the moving objects too (GoPro, REDS,
HIDE-style captures: a high-speed camera's frames averaged into the blurry one). Our own pairs are a poor
source: their sharp side is a render of a static 3DGS scene, so a person walking through the blurry frame is
absent or ghosted in the render, and a banked pair would teach the model to erase it. Mining our own
dataset is therefore an explicit option (:class:`BankSource` ``verify=True``) that keeps a detection only
if the same class is found at the same place in the render (box IoU >= ``min_iou``) and the two patches
agree at low frequency (PSNR of their x4 area-downsampled versions >= ``min_lowfreq_psnr``).

Accepted layouts of a paired folder (:func:`source_pairs`):

- ``folders``: two folders with the same relative file names (``blurry``/``sharp``): REDS's
  ``train_blur``/``train_sharp`` (per-sequence subfolders), HIDE's ``train``/``GT``, any flat pair of folders;
- ``gopro``: a ``root`` whose sequence folders each hold ``blur/`` and ``sharp/`` (GoPro_Large's
  ``train/GOPR0372_07_00/{blur,sharp}``; ``blur_folder: blur_gamma`` takes GoPro's gamma-averaged blur).

Images are 8-bit sRGB files read as float32 RGB in [0, 1]; boxes are (x, y, w, h) in pixels.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..io import BANK_SCHEMA, atomic_dir, read_image, write_image, write_table
from ..photometric import lowfreq_psnr as blockwise_lowfreq_psnr
from .data import PairRecord, folder_pairs, read_coverage
from .detect import DYNAMIC_CLASSES, Detection

log = logging.getLogger(__name__)

LAYOUTS = ("folders", "gopro")
LOWFREQ_FACTOR = 4  # the low-frequency check compares x4 area-downsampled patches


@dataclass(frozen=True)
class BankSource:
    """One paired dataset the bank searches. ``verify``: the sharp side may lack the object (our renders):
    keep a detection only when the sharp image confirms it."""

    name: str
    pairs: list[PairRecord]
    verify: bool = False


def source_pairs(entry: dict, key: str = "dynamic_bank.extra") -> BankSource:
    """The pairs of one ``dynamic_bank.extra`` entry ({name?, layout?, blurry, sharp} or {name?, layout: gopro,
    root, blur_folder?}); ``key`` names the entry in error messages."""
    layout = entry.get("layout", "folders")
    if layout not in LAYOUTS:
        raise ValueError(f"{key}: layout must be one of {', '.join(LAYOUTS)}, not {layout!r}")
    if layout == "folders":
        for role in ("blurry", "sharp"):
            if not entry.get(role):
                raise ValueError(f"{key}: layout 'folders' needs '{role}' (a folder)")
        pairs = folder_pairs(entry["blurry"], entry["sharp"])
        name = entry.get("name") or Path(entry["blurry"]).parent.name or Path(entry["blurry"]).name
        return BankSource(name, pairs)
    root = Path(entry.get("root") or "")
    if not entry.get("root") or not root.is_dir():
        raise FileNotFoundError(f"{key}: layout 'gopro' needs 'root', a folder of sequence folders (got {entry.get('root')!r})")
    blur = entry.get("blur_folder", "blur")
    sequences = sorted(d for d in root.iterdir() if (d / blur).is_dir())
    if not sequences:
        raise FileNotFoundError(f"{key}: no sequence folder in {root} has a '{blur}/' folder (GoPro layout: {root}/<sequence>/{blur}/ and sharp/)")
    pairs = []
    for seq in sequences:
        pairs += [PairRecord(f"{seq.name}/{p.name}", p.blurry, p.sharp) for p in folder_pairs(seq / blur, seq / "sharp")]
    return BankSource(entry.get("name") or root.name, pairs)


def clip_box(box: tuple[int, int, int, int], width: int, height: int) -> tuple[int, int, int, int]:
    """``box`` (x, y, w, h) cut to the image."""
    x, y, w, h = box
    x0, y0 = max(x, 0), max(y, 0)
    x1, y1 = min(x + w, width), min(y + h, height)
    return x0, y0, max(x1 - x0, 0), max(y1 - y0, 0)


def box_iou(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> float:
    """Intersection over union of two (x, y, w, h) boxes."""
    ix = max(0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


def lowfreq_psnr(a: np.ndarray, b: np.ndarray, factor: int = LOWFREQ_FACTOR) -> float:
    """PSNR (dB) of two patches after ``factor`` x ``factor`` block means (:func:`gsrealblur.photometric.lowfreq_psnr`,
    the measure of score's ``lowfreq_psnr``): their agreement at low frequency, where the blur of one of them
    hardly matters. Patches under 2 ``factor`` px a side use a smaller factor."""
    return blockwise_lowfreq_psnr(a, b, max(1, min(factor, min(a.shape[:2]) // 2)))


def best_match(det: Detection, candidates: list[Detection]) -> tuple[Detection | None, float]:
    """The same-class detection overlapping ``det`` most, and its IoU (None, 0 when none overlaps)."""
    same = [(box_iou(det.box, c.box), c) for c in candidates if c.class_id == det.class_id]
    if not same:
        return None, 0.0
    iou, match = max(same, key=lambda t: t[0])
    return (match, iou) if iou > 0 else (None, 0.0)


def build_bank(sources: list[BankSource], detector, out_dir: str | Path, min_size: int = 16, min_iou: float = 0.5,
               min_lowfreq_psnr: float = 25.0) -> pd.DataFrame:
    """Detect dynamic objects in every blurry frame of ``sources`` and bank the aligned (blurry, sharp) crops
    of their boxes: ``out_dir/{blurry,sharp}/<patch>.png``, ``bank.parquet`` (:data:`BANK_SCHEMA`: source
    dataset, file, box, class, score, detector, low-frequency agreement and, for verified sources, the
    render's matching detection) and ``summary.json`` (counts by dataset, class and outcome)."""
    rows, rejected = [], {"no_match_in_sharp": 0, "lowfreq_mismatch": 0, "holes": 0, "too_small": 0}
    classes = tuple(getattr(detector, "classes", tuple(DYNAMIC_CLASSES)))
    searched = 0
    total = sum(len(s.pairs) for s in sources)
    with atomic_dir(Path(out_dir)) as tmp:
        (tmp / "blurry").mkdir()
        (tmp / "sharp").mkdir()
        for source in sources:
            for pair in source.pairs:
                blurry, sharp = read_image(pair.blurry), read_image(pair.sharp)
                if blurry.shape != sharp.shape:
                    raise ValueError(f"{pair.blurry} {blurry.shape[:2]} and {pair.sharp} {sharp.shape[:2]} differ in size: not an aligned pair")
                height, width = blurry.shape[:2]
                covered = read_coverage(pair.mask) if pair.mask is not None else None  # our renders: their holes
                in_sharp = detector(sharp) if source.verify else []
                for det in detector(blurry):
                    if det.class_id not in DYNAMIC_CLASSES:
                        continue
                    x, y, w, h = clip_box(det.box, width, height)
                    if w < min_size or h < min_size:
                        rejected["too_small"] += 1
                        continue
                    if covered is not None and not covered[y : y + h, x : x + w].all():
                        rejected["holes"] += 1  # a bank patch is pasted as wholly covered target
                        continue
                    patch_b, patch_s = blurry[y : y + h, x : x + w], sharp[y : y + h, x : x + w]
                    agreement = lowfreq_psnr(patch_b, patch_s)
                    match, iou = best_match(det, in_sharp) if source.verify else (None, float("nan"))
                    if source.verify:
                        if match is None or iou < min_iou:
                            rejected["no_match_in_sharp"] += 1
                            continue
                        if not agreement >= min_lowfreq_psnr:
                            rejected["lowfreq_mismatch"] += 1
                            continue
                    k = len(rows)
                    rel = {key: f"{key}/{k:06d}.png" for key in ("blurry", "sharp")}
                    write_image(tmp / rel["blurry"], patch_b)
                    write_image(tmp / rel["sharp"], patch_s)
                    rows.append({"patch": k, "dataset": source.name, "source": pair.name, "class_id": det.class_id,
                                 "class_name": DYNAMIC_CLASSES[det.class_id], "score": det.score, "detector": detector.name,
                                 "verified": source.verify, "sharp_score": match.score if match is not None else float("nan"),
                                 "match_iou": iou, "lowfreq_psnr": agreement, "x": x, "y": y, "width": w, "height": h,
                                 "blurry_path": rel["blurry"], "sharp_path": rel["sharp"]})
                searched += 1
                if searched % 20 == 0 or searched == total:
                    log.info("dynamic bank: %d/%d frames searched, %d patches", searched, total, len(rows))
        table = write_table(pd.DataFrame(rows, columns=BANK_SCHEMA.names), tmp / "bank.parquet", BANK_SCHEMA)
        summary = {"detector": detector.name, "detector_classes": [DYNAMIC_CLASSES[c] for c in classes if c in DYNAMIC_CLASSES],
                   "frames": {s.name: len(s.pairs) for s in sources}, "patches": len(table),
                   "by_dataset": table.dataset.value_counts().to_dict() if len(table) else {},
                   "by_class": table.class_name.value_counts().to_dict() if len(table) else {},
                   "rejected": rejected, "min_iou": min_iou, "min_lowfreq_psnr": min_lowfreq_psnr}
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    log.info("dynamic bank: %d patches from %d frames of %d source(s) (%s) with %s; rejected %s", len(table), total, len(sources),
             summary["by_class"] or "none found", detector.name, rejected)
    return table
