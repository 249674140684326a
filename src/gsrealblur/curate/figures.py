"""Dataset figures (PNG) for the dataset card and ``snakemake --report``: held-out PSNR per scene, BPR
pose corrections, the blur distribution, kept/rejected reasons and a contact sheet of kept pairs."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ..io import read_image  # noqa: E402
from .filter import count_reasons  # noqa: E402

FIGURES = ("holdout_psnr", "pose_corrections", "blur_distribution", "reasons", "contact_sheet")


def _save(fig, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(scenes, manifest: pd.DataFrame, dataset_dir: Path, fig_dir: Path, contact_pairs: int = 8) -> dict[str, str]:
    """Write the figures into ``fig_dir``; returns {name: path relative to ``dataset_dir``}."""
    fig_dir.mkdir(parents=True, exist_ok=True)
    pairs = manifest[manifest.kind == "pair"]
    kept = pairs[pairs.kept]

    fig, ax = plt.subplots(figsize=(max(4, 0.6 * len(scenes) + 2), 3))
    names = [s.scene for s in scenes]
    psnr = [float(s.gate.get("mean_holdout_psnr", np.nan)) for s in scenes]
    ax.bar(names, psnr, color=["tab:green" if s.gate.get("passed") else "tab:red" for s in scenes])
    gates = {float(s.gate["gate_psnr"]) for s in scenes if "gate_psnr" in s.gate}
    for g in gates:
        ax.axhline(g, color="k", ls="--", lw=1, label=f"gate {g:g} dB")
    ax.set_ylabel("held-out PSNR (dB)")
    ax.set_title("3DGS reconstruction per scene")
    if gates:
        ax.legend()
    _save(fig, fig_dir / "holdout_psnr.png")

    fig, axes = plt.subplots(1, 2, figsize=(8, 3))
    refined = pairs[pairs.bpr_status == "refined"]
    axes[0].hist(refined.delta_rotation_deg.dropna(), bins=20, color="tab:blue")
    axes[0].set_xlabel("BPR rotation correction (deg)")
    axes[1].hist(refined.delta_translation.dropna(), bins=20, color="tab:orange")
    axes[1].set_xlabel("BPR translation correction (scene units)")
    for a in axes:
        a.set_ylabel("frames")
    _save(fig, fig_dir / "pose_corrections.png")

    fig = plt.figure(figsize=(8, 3))
    ax = fig.add_subplot(1, 2, 1)
    ax.hist(kept.blur_magnitude_px.dropna(), bins=20, color="tab:purple")
    ax.set_xlabel("blur magnitude (px)")
    ax.set_ylabel("kept pairs")
    ax = fig.add_subplot(1, 2, 2, projection="polar")
    theta = np.deg2rad(kept.blur_orientation_deg.dropna().to_numpy())
    theta = np.concatenate([theta, theta + np.pi])  # orientation is axial: show both ends
    ax.hist(theta, bins=36, color="tab:purple")
    ax.set_title("blur orientation", fontsize=9)
    _save(fig, fig_dir / "blur_distribution.png")

    fig, ax = plt.subplots(figsize=(6, 3))
    counts = {"kept": int(pairs.kept.sum()), **count_reasons(pairs)}
    ax.barh(list(counts)[::-1], list(counts.values())[::-1], color=["tab:red"] * (len(counts) - 1) + ["tab:green"])
    ax.set_xlabel("pairs")
    ax.set_title("kept pairs and rejection reasons")
    _save(fig, fig_dir / "reasons.png")

    sample = kept.iloc[np.linspace(0, len(kept) - 1, min(contact_pairs, len(kept))).astype(int)] if len(kept) else kept
    rows = max(1, len(sample))
    fig, axes = plt.subplots(rows, 2, figsize=(6, 2.2 * rows), squeeze=False)
    for r, (_, p) in enumerate(sample.iterrows()):
        for c, key in enumerate(("blurry_path", "sharp_path")):
            axes[r, c].imshow(read_image(dataset_dir / p[key]))
            axes[r, c].set_title(f"{p.scene}/{p.frame} {'blurry' if c == 0 else 'render'}", fontsize=8)
    for a in axes.ravel():
        a.axis("off")
    _save(fig, fig_dir / "contact_sheet.png")
    return {name: f"figures/{name}.png" for name in FIGURES}
