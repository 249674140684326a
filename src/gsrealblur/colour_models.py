"""The colour models' names and their recorded coefficients, without torch (:mod:`gsrealblur.photometric` fits
and applies them): tables and settings read these in jobs that never render (``pack``, the workflow's start-up).

Coefficients are a (3, 4) array ``[A | b]`` (a render pixel ``S``, sRGB in [0, 1], maps to ``A S + b``), recorded
row-major as 12 numbers ``[a11 a12 a13 b1 a21 ... b3]``.
"""

from __future__ import annotations

import numpy as np

COLOUR_MODELS = ("none", "gain_offset", "affine")


def check_model(model: str, key: str = "colour_model") -> str:
    if model not in COLOUR_MODELS:
        raise ValueError(f"{key} is {model!r}; use one of {', '.join(COLOUR_MODELS)}")
    return model


def from_list(values) -> np.ndarray:
    """(3, 4) coefficients from their 12 row-major numbers."""
    arr = np.asarray(list(values), dtype=np.float64)
    if arr.shape != (12,):
        raise ValueError(f"colour coefficients need 12 numbers, got {arr.shape}")
    return arr.reshape(3, 4)
