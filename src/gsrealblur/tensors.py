"""Reproducible CPU torch: the intra-op thread count, set after MKL's vector math is initialised.

One build must give the same numbers in every process: frame shards, resumed jobs and reruns are merged
with or compared against what other processes computed. On CPU, torch's float unary ops that call MKL's
vector math (``exp``, ``log``, ``sqrt``, ... in ATen/cpu/vml.h) split arrays of more than 2,048 elements
over its threads, and the *first* such call of a process raced through MKL's lazy choice of
implementation: ``torch.exp`` of the same 3,297 values gave other last bits in 7 of 200 fresh processes
after ``torch.set_num_threads(2)``, only in its first call, never with one thread or after a warm-up
(0 of 240). A 3DGS scene's activated scales then differed in the last bit, its render by one 8-bit
level in a few pixels, and BPR's Adam steps and best-iterate choice made that a pose 4e-3 off between
two builds of the same scene.

:func:`warm_up_vector_math` calls each of those functions once on a few elements (torch runs them on
one thread); :func:`set_torch_threads`, the one place stages set their thread count, does it before
raising the thread count, so every stage starts its torch work with MKL already initialised.
"""

from __future__ import annotations

import torch

# torch's float unary ops that may call MKL's vector math (ATen/cpu/vml.h); warmed up in float32 and float64
_VECTOR_MATH = ("exp", "expm1", "log", "log1p", "log2", "log10", "sqrt", "rsqrt", "sin", "cos", "tan", "tanh",
                "asin", "acos", "atan", "erf", "erfc", "erfinv", "lgamma", "trunc", "sigmoid", "reciprocal")


def warm_up_vector_math() -> None:
    """Call each vector-math op once on 64 elements, which torch computes on the calling thread."""
    for dtype in (torch.float32, torch.float64):
        x = torch.linspace(0.1, 0.9, 64, dtype=dtype)
        for name in _VECTOR_MATH:
            getattr(torch, name)(x)


def set_torch_threads(n: int) -> None:
    """``torch.set_num_threads(n)`` once MKL's vector math is initialised (see the module notes)."""
    warm_up_vector_math()
    torch.set_num_threads(n)
