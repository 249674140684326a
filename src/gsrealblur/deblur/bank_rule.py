"""The dynamic_bank rule's entry: which paired datasets to search and with which detector."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .bank import BankSource, build_bank, source_pairs
from .data import manifest_pairs
from .detect import make_detector


@dataclass(frozen=True)
class DynamicBankSettings:
    """Config key ``dynamic_bank``."""

    weights: str | None = None  # local YOLOv8 state-dict file (docs/extras.md); None: OpenCV's HOG people detector
    architecture: str = "yolov8n.yaml"  # the YOLOv8 network the weights belong to: ultralytics' bundled yaml or a local one
    min_score: float = 0.5
    min_size: int = 16
    extra: list[dict] = field(default_factory=list)  # paired datasets: [{name, layout: folders, blurry, sharp} | {name, layout: gopro, root}]
    own_dataset: bool = False  # also mine our own train split (its sharp side is a static render: verified detections only)
    own_min_iou: float = 0.5  # own dataset: IoU of the blurry frame's box with the render's same-class box
    own_min_lowfreq_psnr: float = 25.0  # own dataset: dB, x4-downsampled patch pair agreement

    @classmethod
    def from_config(cls, cfg: dict) -> "DynamicBankSettings":
        from ..config import settings_from_config

        return settings_from_config(cls, cfg, "dynamic_bank")


def bank_sources(settings: DynamicBankSettings, dataset_dir: str | Path | None) -> list[BankSource]:
    """The configured paired datasets (``extra``, in order) and, with ``own_dataset``, our train split (never
    the test split), whose detections must be confirmed in the render."""
    sources = [source_pairs(entry, f"dynamic_bank.extra[{i}]") for i, entry in enumerate(settings.extra or [])]
    if settings.own_dataset:
        if dataset_dir is None:
            raise ValueError("dynamic_bank.own_dataset is true but no dataset folder was given")
        sources.append(BankSource("own", manifest_pairs(dataset_dir, "train"), verify=True))
    return sources


def run_dynamic_bank(dataset_dir: str | Path | None, settings: dict, out_dir: str | Path):
    """Rule ``dynamic_bank``: ``dataset_dir`` is read only with ``own_dataset``. No source at all gives an empty
    bank (train_deblur then logs that CutMix-Dynamic pastes nothing)."""
    s = DynamicBankSettings.from_config(settings)
    return build_bank(bank_sources(s, dataset_dir), make_detector(s.weights, s.min_score, s.architecture), out_dir, s.min_size,
                      s.own_min_iou, s.own_min_lowfreq_psnr)
