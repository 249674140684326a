"""A trained NAFNet: its file (``save_model`` / ``load_model``: the state dict, the architecture as JSON and
the training summary; read with ``weights_only``, nothing unpickles) and whole-image inference in
overlapping tiles (``deblur_image``). Images are (H, W, 3) sRGB float32 in [0, 1]."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from ..io import atomic_path
from .cutmix import soft_mask
from .data import to_tensor
from .nafnet import NAFNet, NAFNetConfig


def save_model(path: str | Path, model: torch.nn.Module, config: NAFNetConfig, info: dict) -> None:
    """Write the model file atomically: ``{"model": state dict, "config": JSON of config, "info": JSON of info}``."""
    with atomic_path(path) as tmp:
        torch.save({"model": model.state_dict(), "config": json.dumps(asdict(config)), "info": json.dumps(info)}, tmp)


def load_model(path: str | Path, device: torch.device | str = "cpu") -> NAFNet:
    """The NAFNet of a model file, on ``device``, in eval mode."""
    state = torch.load(path, weights_only=True, map_location=device)
    model = NAFNet(NAFNetConfig(**json.loads(state["config"]))).to(device)
    model.load_state_dict(state["model"])
    model.eval()
    return model


def deblur_image(model: torch.nn.Module, image: np.ndarray, device: torch.device, tile: int = 512, overlap: int = 32) -> np.ndarray:
    """Deblur a full (H, W, 3) image; images larger than ``tile`` run in overlapping tiles blended with
    a linear ramp (no seams), so memory stays bounded at any resolution."""
    x = to_tensor(image)[None].to(device)
    h, w = image.shape[:2]
    if h <= tile and w <= tile:
        return model(x)[0].clamp(0, 1).permute(1, 2, 0).cpu().numpy()
    out = torch.zeros(3, h, w, device=device)
    weight = torch.zeros(1, h, w, device=device)
    step = tile - overlap
    ys = sorted({*range(0, max(h - tile, 0) + 1, step), max(h - tile, 0)})
    xs = sorted({*range(0, max(w - tile, 0) + 1, step), max(w - tile, 0)})
    for y in ys:
        for x0 in xs:
            th, tw = min(tile, h), min(tile, w)
            pred = model(x[..., y : y + th, x0 : x0 + tw])[0]
            m = soft_mask(th, tw, overlap).to(device)[None]
            out[:, y : y + th, x0 : x0 + tw] += pred * m
            weight[:, y : y + th, x0 : x0 + tw] += m
    return (out / weight.clamp(min=1e-8)).clamp(0, 1).permute(1, 2, 0).cpu().numpy()
