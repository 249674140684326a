"""The dynamic_bank rule's entry: which pairs to search and with which detector."""

from __future__ import annotations

from pathlib import Path

from .cutmix import build_bank, make_detector
from .data import folder_pairs, manifest_pairs


def run_dynamic_bank(dataset_dir: str | Path, settings: dict, out_dir: str | Path):
    """Search the dataset's train split (never the test split) and any configured extra paired folders."""
    unknown = set(settings) - {"weights", "min_score", "min_size", "extra"}
    if unknown:
        raise KeyError(f"unknown dynamic_bank settings {sorted(unknown)}")
    pairs = manifest_pairs(dataset_dir, "train")
    for extra in settings.get("extra") or []:
        pairs += folder_pairs(extra["blurry"], extra["sharp"])
    detector = make_detector(settings.get("weights"), float(settings.get("min_score", 0.5)))
    return build_bank(pairs, detector, out_dir, int(settings.get("min_size", 16)))
