"""Rule ``blur_stats``: blur-kernel magnitude and orientation of every pair of a paired dataset (ours, or
another given as blurry/sharp folders) -> a table and histograms like the paper's blur distribution.

The kernel is the project's one blur measure (``gsrealblur.bpr.kernel.measure_blur``, config key
``blur_kernel``, the same as ``score``'s): the closed-form kernel between the sharp image and the blurry one,
optionally both area-downscaled first; magnitudes are reported in full-resolution pixels.
Magnitude = 2-sigma extent of the kernel's major axis, minor = the same along the minor axis,
orientation = angle of the major axis in [0, 180) degrees (x right, y down).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from ..bpr.kernel import BlurMeasureSettings, measure_blur
from ..io import BLUR_STATS_SCHEMA, read_image, write_table
from ..tensors import describe_device, pick_device, set_torch_threads
from .data import PairRecord

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BlurStatsSettings:
    """Config key ``blur_stats``."""

    datasets: list = field(default_factory=list)  # extra {name, blurry, sharp} folders besides our dataset
    device: str = "auto"  # auto | cpu | cuda: where the kernels are estimated

    @classmethod
    def from_config(cls, cfg: dict) -> "BlurStatsSettings":
        from ..config import settings_from_config

        return settings_from_config(cls, cfg, "blur_stats")


def pair_kernel_stats(pair: PairRecord, kernel: BlurMeasureSettings, device: torch.device | str = "cpu") -> dict:
    """Blur of one pair (``measure_blur``, in float64 on ``device``)."""
    sharp, blurry = read_image(pair.sharp), read_image(pair.blurry)
    if sharp.shape != blurry.shape:
        raise ValueError(f"{pair.blurry} and {pair.sharp} differ in size")
    t = lambda x: torch.from_numpy(x).to(device).double()  # noqa: E731
    return measure_blur(t(sharp), t(blurry), kernel)


def blur_stats(datasets: dict[str, list[PairRecord]], s: BlurStatsSettings, out_table: str | Path, out_plot: str | Path, out_markdown: str | Path,
               *, kernel: BlurMeasureSettings = BlurMeasureSettings(), num_threads: int = 1) -> pd.DataFrame:
    """Rule ``blur_stats``; ``num_threads``: torch's CPU threads (the job's). Table and summary record the device."""
    set_torch_threads(num_threads)
    device = pick_device(s.device, "blur_stats.device")
    where = describe_device(device)
    log.info("blur stats on %s, %d torch threads", where, torch.get_num_threads())
    rows = []
    for name, pairs in datasets.items():
        for i, p in enumerate(pairs):
            rows.append({"dataset": name, "image": p.name, **pair_kernel_stats(p, kernel, device), "device": where})
            if (i + 1) % 25 == 0 or i + 1 == len(pairs):
                log.info("blur stats %s: %d/%d pairs", name, i + 1, len(pairs))
    table = write_table(pd.DataFrame(rows, columns=BLUR_STATS_SCHEMA.names), out_table, BLUR_STATS_SCHEMA)
    plot(table, Path(out_plot))
    lines = ["# Blur statistics", "", "| dataset | pairs | magnitude median (px) | 90th pct (px) | minor median (px) | dominant orientation (deg) |",
             "|---|---|---|---|---|---|"]
    for name, g in table.groupby("dataset", sort=False):
        hist, edges = np.histogram(g.orientation_deg, bins=12, range=(0, 180))
        lines.append(f"| {name} | {len(g)} | {g.magnitude_px.median():.1f} | {g.magnitude_px.quantile(0.9):.1f} | {g.minor_px.median():.1f} | "
                     f"{edges[hist.argmax()]:.0f}-{edges[hist.argmax() + 1]:.0f} |")
    lines += ["", f"Kernels estimated on {where}."]
    Path(out_markdown).write_text("\n".join(lines) + "\n")
    return table


def plot(table: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(9, 3.5))
    ax = fig.add_subplot(1, 2, 1)
    top = float(table.magnitude_px.quantile(0.99)) if len(table) else 1.0
    for name, g in table.groupby("dataset", sort=False):
        ax.hist(g.magnitude_px, bins=30, range=(0, max(top, 1.0)), alpha=0.6, density=True, label=f"{name} ({len(g)})")
    ax.set_xlabel("blur magnitude (px)")
    ax.set_ylabel("density")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(1, 2, 2, projection="polar")
    for name, g in table.groupby("dataset", sort=False):
        theta = np.deg2rad(g.orientation_deg.to_numpy())
        ax.hist(np.concatenate([theta, theta + np.pi]), bins=36, alpha=0.6, density=True)
    ax.set_title("blur orientation", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
