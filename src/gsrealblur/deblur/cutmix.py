"""CutMix-Dynamic: a bank of aligned (blurry, sharp) patches of dynamic objects, pasted into training pairs.

:class:`PatchBank` reads a bank folder (:mod:`gsrealblur.deblur.bank` builds it). ``paste`` puts a patch pair at the same place into the input
and the target, with an optional linear soft border; ``plain CutMix`` (the ablation baseline) pastes a
random box of another training pair instead.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from ..io import file_sha256, read_image
from .data import to_tensor

log = logging.getLogger(__name__)


def bank_digest(bank_dir: str | Path | None) -> str:
    """SHA-256 of a bank folder's table and every patch file it names ("none" without a bank)."""
    if bank_dir is None or not (Path(bank_dir) / "bank.parquet").exists():
        return "none"
    bank_dir = Path(bank_dir)
    h = hashlib.sha256((bank_dir / "bank.parquet").read_bytes())
    for r in pd.read_parquet(bank_dir / "bank.parquet").itertuples():
        h.update(file_sha256(bank_dir / r.blurry_path).encode() + file_sha256(bank_dir / r.sharp_path).encode())
    return h.hexdigest()


class PatchBank:
    """Patch pairs of a bank folder, decoded once (CHW float32)."""

    def __init__(self, bank_dir: str | Path):
        bank_dir = Path(bank_dir)
        table = pd.read_parquet(bank_dir / "bank.parquet")
        self.table = table
        self.patches = [(to_tensor(read_image(bank_dir / r.blurry_path)), to_tensor(read_image(bank_dir / r.sharp_path))) for r in table.itertuples()]

    def __len__(self) -> int:
        return len(self.patches)


def soft_mask(h: int, w: int, border: int) -> torch.Tensor:
    """(h, w) weights: 1 inside, a linear ramp to 0 over ``border`` px at the edges (0: a hard box)."""
    if border <= 0:
        return torch.ones(h, w)
    ys = torch.minimum(torch.arange(h) + 1, h - torch.arange(h)).float() / (border + 1)
    xs = torch.minimum(torch.arange(w) + 1, w - torch.arange(w)).float() / (border + 1)
    return torch.minimum(ys[:, None], xs[None, :]).clamp(max=1.0)


def paste(blurry: torch.Tensor, sharp: torch.Tensor, patch_blurry: torch.Tensor, patch_sharp: torch.Tensor, rng: np.random.Generator,
          border: int = 0) -> tuple[torch.Tensor, torch.Tensor, tuple[int, int, int, int]]:
    """Paste an aligned patch pair at one random place into input and target (CHW); a patch larger than
    the crop is randomly cropped to fit. Returns the new pair and the box (x, y, w, h)."""
    _, H, W = blurry.shape
    _, ph, pw = patch_blurry.shape
    h, w = min(ph, H), min(pw, W)
    oy, ox = int(rng.integers(ph - h + 1)), int(rng.integers(pw - w + 1))
    pb, ps = patch_blurry[:, oy : oy + h, ox : ox + w], patch_sharp[:, oy : oy + h, ox : ox + w]
    y, x = int(rng.integers(H - h + 1)), int(rng.integers(W - w + 1))
    m = soft_mask(h, w, border)[None]
    blurry, sharp = blurry.clone(), sharp.clone()
    blurry[:, y : y + h, x : x + w] = m * pb + (1 - m) * blurry[:, y : y + h, x : x + w]
    sharp[:, y : y + h, x : x + w] = m * ps + (1 - m) * sharp[:, y : y + h, x : x + w]
    return blurry, sharp, (x, y, w, h)


def plain_cutmix_box(height: int, width: int, crop: int, rng: np.random.Generator) -> tuple[int, int, int, int]:
    """A random box (y, x, h, w) of an image of ``height`` x ``width`` with area share ~ U(0.1, 0.5) of the
    crop: plain CutMix's patch, chosen before any pixel is read (the trainer cuts it from uint8 storage)."""
    share = rng.uniform(0.1, 0.5)
    side = max(8, int(crop * np.sqrt(share)))
    h, w = min(side, height), min(side, width)
    y, x = int(rng.integers(height - h + 1)), int(rng.integers(width - w + 1))
    return y, x, h, w


def plain_cutmix_patch(other_blurry: torch.Tensor, other_sharp: torch.Tensor, crop: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """A random aligned box of another training pair (CHW; :func:`plain_cutmix_box`): plain CutMix."""
    _, H, W = other_blurry.shape
    y, x, h, w = plain_cutmix_box(H, W, crop, rng)
    return other_blurry[:, y : y + h, x : x + w], other_sharp[:, y : y + h, x : x + w]
