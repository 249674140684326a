"""Host memory a job will hold, from what it holds: the ``mem_mb`` the rules declare (a SLURM job asks
for what it needs, not a constant).

The constants were measured by ``bench/bench_memory.py`` on the project's 2-core CPU machine
(results/bench/memory.json): peak RSS of 3DGS training steps against frame count, frame size and Gaussian
count, and of the NAFNet loader against pair count. ``SAFETY`` covers allocator slack and what the
measurement did not vary (SfM points, SH degree schedule, evaluation renders).
"""

from __future__ import annotations

import math

BASE_MB = 1200  # an imported stage (torch, pycolmap, numpy) before any frame: measured 554 MB (fit) to ~900 MB
WORKING_MB_PER_MEGAPIXEL = 700  # one CPU training step's renders, losses and gradients: measured 629 MB per megapixel
GAUSSIAN_HOST_BYTES = 3500  # per Gaussian on the host when training on the CPU (params, grads, Adam, activations,
# projection; SH degree 3): measured 3,072 bytes
FRAME_BYTES_PER_PIXEL = 3  # uint8 RGB
SAFETY = 1.25
MIN_MB = 2000


def _mb(value_mb: float) -> int:
    return int(max(MIN_MB, math.ceil(value_mb * SAFETY / 100.0) * 100))


def frame_mb(width: int, height: int) -> float:
    """MiB of one uint8 RGB frame."""
    return width * height * FRAME_BYTES_PER_PIXEL / 2**20


def train_3dgs_mem_mb(frames: int, width: int, height: int, max_gaussians: int, device: str) -> int:
    """Host MB of ``train_3dgs``: every training frame as uint8, plus (on the CPU) one step's working memory
    and the Gaussians up to the densification cap. With ``device: cuda`` the step and the Gaussians are
    on the GPU; ``auto`` is sized for the CPU (the job may land on a node without one)."""
    host = BASE_MB + frames * frame_mb(width, height)
    if device != "cuda":
        host += WORKING_MB_PER_MEGAPIXEL * width * height / 1e6 + max_gaussians * GAUSSIAN_HOST_BYTES / 2**20
    return _mb(host)


def frame_stage_mem_mb(width: int, height: int, gaussians: int, device: str) -> int:
    """Host MB of a per-frame stage (refine_bpr, render, pose_benchmark, score): one frame at a time, the
    frozen Gaussians and one render's working memory (both on the GPU with ``device: cuda``)."""
    host = BASE_MB + 4 * frame_mb(width, height)
    if device != "cuda":
        host += WORKING_MB_PER_MEGAPIXEL * width * height / 1e6 + gaussians * GAUSSIAN_HOST_BYTES / 2 / 2**20
    return _mb(host)


def train_deblur_mem_mb(pairs: int, width: int, height: int, cache: str, processes: int = 1) -> int:
    """Host MB of ``train_deblur``: the train split's pairs as uint8 in memory (``cache: memory``, one copy
    per process) or memory-mapped from a uint8 disk cache (``disk``: pages the kernel can drop, counted as
    a few pairs, shared by all processes). With ``processes`` > 1 the launcher is one more process."""
    held = 2 * frame_mb(width, height) * (pairs if cache == "memory" else min(pairs, 8))
    procs = processes + (1 if processes > 1 else 0)
    return _mb(procs * BASE_MB + held * (processes if cache == "memory" else 1))
