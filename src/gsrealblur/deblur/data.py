"""Training and test pairs for the deblurring model, from a packed manifest or a folder of pairs.

Images are float32 CHW sRGB in [0, 1]. Training samples are random aligned crops with random flips and
rot90 (the same transform for input and target), optionally mixed with CutMix(-Dynamic).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from ..io import read_image

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass(frozen=True)
class PairRecord:
    name: str
    blurry: Path
    sharp: Path | None  # None: no ground truth (no-reference evaluation)


def manifest_pairs(dataset_dir: str | Path, split: str) -> list[PairRecord]:
    """Kept full-image pairs of one split of a gs-realblur dataset folder."""
    dataset_dir = Path(dataset_dir)
    path = dataset_dir / "manifest.parquet"
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: build the dataset first (snakemake --cores 2 results/dataset)")
    m = pd.read_parquet(path)
    rows = m[(m.kind == "pair") & m.kept & (m.split == split)].sort_values(["scene", "index"])
    return [PairRecord(f"{r.scene}/{r.frame}", dataset_dir / r.blurry_path, dataset_dir / r.sharp_path) for r in rows.itertuples()]


def folder_pairs(blurry_dir: str | Path, sharp_dir: str | Path | None) -> list[PairRecord]:
    """Pairs matched by file name between two folders (``sharp_dir`` None: blurry images only)."""
    blurry_dir = Path(blurry_dir)
    if not blurry_dir.is_dir():
        raise FileNotFoundError(f"blurry folder {blurry_dir} not found")
    files = sorted(p for p in blurry_dir.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise FileNotFoundError(f"no images in {blurry_dir}")
    if sharp_dir is None:
        return [PairRecord(str(p.relative_to(blurry_dir)), p, None) for p in files]
    sharp_dir = Path(sharp_dir)
    out, missing = [], []
    for p in files:
        q = sharp_dir / p.relative_to(blurry_dir)
        (out.append(PairRecord(str(p.relative_to(blurry_dir)), p, q)) if q.exists() else missing.append(q.name))
    if missing:
        raise FileNotFoundError(f"{len(missing)} blurry images in {blurry_dir} have no sharp counterpart in {sharp_dir} (e.g. {missing[0]})")
    return out


def to_tensor(img: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))


def augment(blurry: torch.Tensor, sharp: torch.Tensor, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Random horizontal/vertical flips and rot90 applied identically to both (CHW)."""
    if rng.random() < 0.5:
        blurry, sharp = blurry.flip(-1), sharp.flip(-1)
    if rng.random() < 0.5:
        blurry, sharp = blurry.flip(-2), sharp.flip(-2)
    k = int(rng.integers(4))
    if k:
        blurry, sharp = torch.rot90(blurry, k, (-2, -1)), torch.rot90(sharp, k, (-2, -1))
    return blurry, sharp


class PairCache:
    """Decoded training pairs kept in memory (the demo and moderate datasets), CHW float32."""

    def __init__(self, pairs: list[PairRecord]):
        if not pairs:
            raise ValueError("no training pairs: the dataset's train split is empty (check the filter gates and pack.test_share)")
        self.records = pairs
        self.images = [(to_tensor(read_image(p.blurry)), to_tensor(read_image(p.sharp))) for p in pairs]

    def random_crop(self, crop: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        blurry, sharp = self.images[int(rng.integers(len(self.images)))]
        h, w = blurry.shape[-2:]
        ch, cw = min(crop, h), min(crop, w)
        y, x = int(rng.integers(h - ch + 1)), int(rng.integers(w - cw + 1))
        return blurry[:, y : y + ch, x : x + cw], sharp[:, y : y + ch, x : x + cw]
