"""Rule ``pack``: the dataset folder of all scenes — kept pairs and patches as PNG files in train/test
folders, ``manifest.parquet`` (one row per pair, kept or not, and one per kept patch) with an explicit
schema, a Markdown dataset card and the report figures.

Layout (paths in the manifest are relative to the dataset folder)::

    dataset/manifest.parquet  dataset/README.md  dataset/figures/*.png
    dataset/{train,test}/{blurry,sharp}/<scene>/<frame>.png
    dataset/{train,test}/patches/{blurry,sharp}/<scene>/<frame stem>_p<k>.png

Splits are by scene (``test_scenes``); a sheet with a single scene can instead send the last
``test_share`` of each scene's frames to the test split (contiguous, so neighbours of test frames are
not in training except at the boundary).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

from ..io import POSE_COLUMNS, atomic_dir, read_image, write_image, write_table
from .filter import count_reasons

log = logging.getLogger(__name__)

_POSE = [pa.field(c, pa.float64()) for c in POSE_COLUMNS]
_POSE_INIT = [pa.field(c + "_init", pa.float64()) for c in POSE_COLUMNS]

MANIFEST_SCHEMA = pa.schema(
    [
        pa.field("scene", pa.string()),
        pa.field("frame", pa.string()),  # frame file name within the scene
        pa.field("index", pa.int32()),
        pa.field("kind", pa.string()),  # pair | patch
        pa.field("split", pa.string()),  # train | test
        pa.field("kept", pa.bool_()),
        pa.field("reasons", pa.string()),  # why rejected (space-separated; '' when kept on its merits)
        pa.field("review", pa.string()),  # accept | reject | ''
        pa.field("blurry_path", pa.string()),  # relative to the dataset folder; null when not written (rejected)
        pa.field("sharp_path", pa.string()),
        pa.field("image_width", pa.int32()),
        pa.field("image_height", pa.int32()),
        pa.field("patch", pa.int32()),  # patch number within the frame; null for pairs
        pa.field("patch_x", pa.int32()),  # patch box in image pixels (pairs: the whole image)
        pa.field("patch_y", pa.int32()),
        pa.field("patch_width", pa.int32()),
        pa.field("patch_height", pa.int32()),
        *_POSE_INIT,  # estimate_pose's world-to-camera pose (wxyz, t)
        *_POSE,  # BPR-refined world-to-camera pose
        pa.field("delta_rotation_deg", pa.float64()),
        pa.field("delta_translation", pa.float64()),  # scene units
        pa.field("bpr_status", pa.string()),
        pa.field("bpr_flags", pa.string()),
        pa.field("bpr_kernel_magnitude_px", pa.float64()),
        pa.field("bpr_kernel_orientation_deg", pa.float64()),
        pa.field("quality", pa.float64()),
        pa.field("quality_scorer", pa.string()),
        pa.field("hole_share", pa.float64()),  # of the pair; patches: of the patch
        pa.field("camera_distance", pa.float64()),
        pa.field("centroid_offset_px", pa.float64()),
        pa.field("lowfreq_psnr", pa.float64()),
        pa.field("blur_magnitude_px", pa.float64()),
        pa.field("blur_minor_px", pa.float64()),
        pa.field("blur_orientation_deg", pa.float64()),
        pa.field("scene_holdout_psnr", pa.float64()),
        pa.field("scene_gate_passed", pa.bool_()),
    ]
)


@dataclass(frozen=True)
class PackSettings:
    """Config key ``pack``."""

    test_scenes: list[str] = field(default_factory=list)
    test_share: float = 0.0  # used for scenes when no test_scenes are named
    write_patches: bool = True
    contact_sheet_pairs: int = 8

    @classmethod
    def from_config(cls, cfg: dict) -> "PackSettings":
        from ..config import settings_from_config

        return settings_from_config(cls, cfg, "pack")


@dataclass
class SceneInputs:
    """One scene's curated tables (paths as the workflow gives them)."""

    scene: str
    pairs: pd.DataFrame
    patches: pd.DataFrame
    scores: pd.DataFrame
    refined: pd.DataFrame
    renders: pd.DataFrame
    gate: dict


def assign_split(scene: str, indices: pd.Series, s: PackSettings) -> pd.Series:
    if s.test_scenes:
        return pd.Series(np.where(scene in s.test_scenes, "test", "train"), index=indices.index)
    if s.test_share <= 0:
        return pd.Series("train", index=indices.index)
    order = indices.rank(method="first")
    n_test = int(round(len(indices) * s.test_share))
    return pd.Series(np.where(order > len(indices) - n_test, "test", "train"), index=indices.index)


def _place(src: str | Path, dst: Path) -> None:
    """Hard link when possible (same file system, no extra space), else copy."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def pack_dataset(scenes: list[SceneInputs], settings: PackSettings, out_dir: str | Path) -> pd.DataFrame:
    out_dir = Path(out_dir)
    unknown = sorted(set(settings.test_scenes) - {s.scene for s in scenes})
    if unknown:
        raise ValueError(f"pack.test_scenes names scenes not in the sheet: {', '.join(unknown)}")
    rows = []
    with atomic_dir(out_dir) as tmp:
        for sc in scenes:
            pairs = sc.pairs.merge(sc.refined.drop(columns=["scene", "name"]), on="index", how="left")
            pairs = pairs.merge(sc.scores.drop(columns=["scene", "name"]), on="index", how="left")
            pairs = pairs.merge(sc.renders[["index", "blurry_path", "sharp_path"]], on="index", how="left")
            pairs["split"] = assign_split(sc.scene, pairs["index"], settings)
            patches_by_index = {i: g for i, g in sc.patches[sc.patches.kept].groupby("index")} if len(sc.patches) else {}
            for _, p in pairs.sort_values("index").iterrows():
                base = {
                    "scene": sc.scene, "frame": p["name"], "index": int(p["index"]), "split": p["split"], "kept": bool(p["kept"]),
                    "reasons": p["reasons"], "review": p["review"], "bpr_status": p["status"], "bpr_flags": p["flags"],
                    "delta_rotation_deg": p["delta_rotation_deg"], "delta_translation": p["delta_translation"],
                    "bpr_kernel_magnitude_px": p["kernel_magnitude_px"], "bpr_kernel_orientation_deg": p["kernel_orientation_deg"],
                    "scene_holdout_psnr": float(sc.gate.get("mean_holdout_psnr", float("nan"))), "scene_gate_passed": bool(sc.gate.get("passed", False)),
                    **{c: p[c] for c in POSE_COLUMNS}, **{c + "_init": p[c + "_init"] for c in POSE_COLUMNS},
                    **{c: p.get(c) for c in ("quality", "quality_scorer", "hole_share", "camera_distance", "centroid_offset_px", "lowfreq_psnr",
                                             "blur_magnitude_px", "blur_minor_px", "blur_orientation_deg")},
                }
                blurry_rel = sharp_rel = None
                width = height = None
                if isinstance(p.get("sharp_path"), str):
                    blurry_img = read_image(p["blurry_path"])
                    height, width = blurry_img.shape[:2]
                if p["kept"]:
                    stem = Path(p["name"])
                    blurry_rel = f"{p['split']}/blurry/{sc.scene}/{stem}"
                    sharp_rel = f"{p['split']}/sharp/{sc.scene}/{stem}"
                    _place(p["blurry_path"], tmp / blurry_rel)
                    _place(p["sharp_path"], tmp / sharp_rel)
                rows.append({**base, "kind": "pair", "blurry_path": blurry_rel, "sharp_path": sharp_rel, "image_width": width, "image_height": height,
                             "patch": None, "patch_x": 0 if width else None, "patch_y": 0 if width else None, "patch_width": width, "patch_height": height})
                if p["kept"] and settings.write_patches and p["index"] in patches_by_index:
                    sharp_img = read_image(p["sharp_path"])
                    for q in patches_by_index[p["index"]].itertuples(index=False):
                        stem = Path(p["name"]).stem
                        rel = {k: f"{p['split']}/patches/{k}/{sc.scene}/{stem}_p{q.patch:03d}.png" for k in ("blurry", "sharp")}
                        box = (slice(q.y, q.y + q.height), slice(q.x, q.x + q.width))
                        for k, img in (("blurry", blurry_img), ("sharp", sharp_img)):
                            (tmp / rel[k]).parent.mkdir(parents=True, exist_ok=True)
                            write_image(tmp / rel[k], img[box])
                        rows.append({**base, "kind": "patch", "blurry_path": rel["blurry"], "sharp_path": rel["sharp"], "image_width": width,
                                     "image_height": height, "patch": q.patch, "patch_x": q.x, "patch_y": q.y, "patch_width": q.width,
                                     "patch_height": q.height, "hole_share": q.hole_share})
        manifest = pd.DataFrame(rows, columns=MANIFEST_SCHEMA.names)
        write_table(manifest, tmp / "manifest.parquet", MANIFEST_SCHEMA)
        from .figures import write_figures

        figures = write_figures(scenes, manifest, tmp, tmp / "figures", settings.contact_sheet_pairs)
        (tmp / "README.md").write_text(dataset_card(scenes, manifest, figures))
        (tmp / "summary.json").write_text(json.dumps(summary(scenes, manifest), indent=2))
    pairs = manifest[manifest.kind == "pair"]
    log.info("dataset: %d scenes, %d pairs, %d kept (%d train / %d test), %d patches", len(scenes), len(pairs), int(pairs.kept.sum()),
             int((pairs.kept & (pairs.split == "train")).sum()), int((pairs.kept & (pairs.split == "test")).sum()), int((manifest.kind == "patch").sum()))
    return manifest


def summary(scenes: list[SceneInputs], manifest: pd.DataFrame) -> dict:
    pairs = manifest[manifest.kind == "pair"]
    return {
        "scenes": {sc.scene: {"holdout_psnr": sc.gate.get("mean_holdout_psnr"), "gate_passed": bool(sc.gate.get("passed", False)),
                              "pairs": int((pairs.scene == sc.scene).sum()), "kept": int((pairs.kept & (pairs.scene == sc.scene)).sum())} for sc in scenes},
        "pairs": int(len(pairs)), "kept": int(pairs.kept.sum()), "rejected": int((~pairs.kept).sum()),
        "rejected_by_reason": count_reasons(pairs), "patches": int((manifest.kind == "patch").sum()),
        "splits": {s: int((pairs.kept & (pairs.split == s)).sum()) for s in ("train", "test")},
    }


def dataset_card(scenes: list[SceneInputs], manifest: pd.DataFrame, figures: dict[str, str]) -> str:
    info = summary(scenes, manifest)
    pairs = manifest[manifest.kind == "pair"]
    scorer = ", ".join(sorted(pairs.quality_scorer.dropna().unique())) or "none"
    lines = [
        "# gs-realblur dataset", "",
        "Real blurry frames paired with sharp 3D Gaussian Splatting renders at their blur-aware refined camera poses (GS-RealBlur).",
        "Images are 8-bit sRGB PNG. `manifest.parquet` lists every pair (kept or rejected, with reasons) and every kept patch; "
        "poses are world-to-camera, quaternions wxyz.", "",
        f"**{info['kept']} of {info['pairs']} pairs kept** ({info['splits']['train']} train, {info['splits']['test']} test), "
        f"{info['patches']} patches; image quality scorer: {scorer}.", "",
        "## Scenes", "", "| scene | held-out PSNR (dB) | 3DGS gate | pairs | kept |", "|---|---|---|---|---|",
    ]
    for name, s in info["scenes"].items():
        psnr = f"{s['holdout_psnr']:.2f}" if s["holdout_psnr"] is not None else "-"
        lines.append(f"| {name} | {psnr} | {'pass' if s['gate_passed'] else 'FAIL'} | {s['pairs']} | {s['kept']} |")
    lines += ["", "## Rejected pairs by reason", "", "| reason | pairs |", "|---|---|"]
    lines += [f"| {r} | {n} |" for r, n in info["rejected_by_reason"].items()] or ["| (none) | 0 |"]
    lines += ["", "A pair rejected for several reasons counts under each.", "", "## Figures", ""]
    lines += [f"![{name}]({path})" for name, path in figures.items()]
    kept = pairs[pairs.kept]
    if len(kept):
        lines += ["", "## Blur", "", f"Kernel magnitude (2-sigma extent of the major axis) over kept pairs: median {kept.blur_magnitude_px.median():.1f} px, "
                  f"90th percentile {kept.blur_magnitude_px.quantile(0.9):.1f} px."]
    return "\n".join(lines) + "\n"
