"""The dynamic_bank rule's entry: which pairs to search and with which detector."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .cutmix import build_bank
from .detect import make_detector
from .data import folder_pairs, manifest_pairs


@dataclass(frozen=True)
class DynamicBankSettings:
    """Config key ``dynamic_bank``."""

    weights: str | None = None  # local YOLOv8 .pt; None: OpenCV's HOG people detector
    min_score: float = 0.5
    min_size: int = 16
    extra: list[dict] = field(default_factory=list)  # more paired folders: [{blurry, sharp}]

    @classmethod
    def from_config(cls, cfg: dict) -> "DynamicBankSettings":
        from ..config import settings_from_config

        return settings_from_config(cls, cfg, "dynamic_bank")


def run_dynamic_bank(dataset_dir: str | Path, settings: dict, out_dir: str | Path):
    """Search the dataset's train split (never the test split) and any configured extra paired folders."""
    s = DynamicBankSettings.from_config(settings)
    pairs = manifest_pairs(dataset_dir, "train")
    for extra in s.extra or []:
        pairs += folder_pairs(extra["blurry"], extra["sharp"])
    return build_bank(pairs, make_detector(s.weights, s.min_score), out_dir, s.min_size)
