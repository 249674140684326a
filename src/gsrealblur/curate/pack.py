"""Rule ``pack``: the dataset folder of all scenes — kept pairs and patches as PNG files in train/val/test
folders, ``manifest.parquet`` (one row per pair, kept or not, and one per kept patch, each with its
lineage) with an explicit schema, each scene's frame and camera tables, a Markdown dataset card and the
report figures.

Layout (paths in the manifest are relative to the dataset folder)::

    dataset/manifest.parquet  dataset/README.md  dataset/summary.json  dataset/figures/*.png
    dataset/{train,val,test}/{blurry,sharp,mask}/<scene>/<frame>.png
    dataset/{train,val,test}/patches/{blurry,sharp,mask}/<scene>/<frame stem>_p<k>.png

``mask`` is the sharp render's coverage (8-bit, 255 where its alpha reaches ``score.hole_alpha``, 0 in a hole).
    dataset/scenes/<scene>/{frames.parquet,cameras.parquet,scene.json}

Splits: :mod:`gsrealblur.curate.splits`.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..flow import alignment_table
from ..io import MANIFEST_SCHEMA, POSE_COLUMNS, atomic_dir, read_image, write_image, write_table
from ..colour_models import from_list
from .filter import HOLE_ALPHA, count_reasons
from .splits import SPLITS, PackSettings, frame_splits, scene_splits, split_problems

log = logging.getLogger(__name__)



@dataclass
class SceneInputs:
    """One scene's curated tables (paths as the workflow gives them) and what its lineage comes from.

    ``frames``/``cameras``: the scene's frames.parquet and cameras.parquet (None: lineage columns null);
    ``sfm``: SfM's summary.json; ``sheet``: the scene sheet's row (``sharp``, ``blurry``, ``notes``);
    ``files``: tables copied as they are into ``scenes/<scene>/`` (name -> path); ``alignment``: the scene's
    alignment summary against ground truth (rule alignment; empty for a scene without ground truth)."""

    scene: str
    pairs: pd.DataFrame
    patches: pd.DataFrame
    scores: pd.DataFrame
    refined: pd.DataFrame
    renders: pd.DataFrame
    gate: dict
    frames: pd.DataFrame | None = None
    cameras: pd.DataFrame | None = None
    sfm: dict = field(default_factory=dict)
    sheet: dict = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    alignment: dict = field(default_factory=dict)


def alignment_section(scenes: list[SceneInputs]) -> list[str]:
    """The card's "Alignment in pixels" lines for the scenes with ground truth (none: no section)."""
    measured = [sc for sc in scenes if sc.alignment]
    if not measured:
        return []
    lines = ["", "## Alignment in pixels (scenes with ground truth)", "",
             "Each refined pair's sharp target against the exact ground-truth sharp image at the blurry frame's mean and mid exposure pose: "
             "median over pairs of the per-pair median optical-flow magnitude (OpenCV DIS) over covered, textured pixels, and PSNR / SSIM "
             "over covered pixels; the render at the frame's initial (registered) pose for comparison. "
             "Per pair: `scenes/<scene>/alignment.parquet` in the build (`results/scenes/<scene>/`). Every scene, ground truth or not, "
             "has the ground-truth-free estimate of the same quantity per pair: the manifest's `flow_lowfreq_px`.", "",
             *alignment_table({sc.scene: sc.alignment for sc in measured})]
    return lines


def _num(value, kind=float):
    """``value`` as ``kind``, or None when missing/NaN (a JSON summary without the key)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    return kind(value)


def scene_lineage(sc: SceneInputs) -> tuple[dict, pd.DataFrame]:
    """The manifest columns one scene gives every pair (sheet, camera, SfM and 3DGS summaries) and a table
    of per-frame lineage keyed by the blurry frame's ``index``."""
    cam = sc.cameras.iloc[0] if sc.cameras is not None and len(sc.cameras) else None
    gate, sfm = sc.gate, sc.sfm
    per_scene = {
        "sharp_source_path": sc.sheet.get("sharp"), "scene_notes": sc.sheet.get("notes", ""),
        "camera_model": cam["model"] if cam is not None else None,
        "camera_width": _num(cam["width"], int) if cam is not None else None, "camera_height": _num(cam["height"], int) if cam is not None else None,
        **{k: _num(cam[k]) if cam is not None else None for k in ("fx", "fy", "cx", "cy")},
        "source_camera_model": cam["source_model"] if cam is not None else None,
        "source_camera_params": [float(v) for v in cam["source_params"]] if cam is not None else None,
        "scene_sfm_mapper": sfm.get("mapper"), "scene_sfm_frames": _num(sfm.get("frames"), int), "scene_sfm_registered": _num(sfm.get("registered"), int),
        "scene_sfm_points3d": _num(sfm.get("points3D"), int), "scene_sfm_reprojection_error_px": _num(sfm.get("mean_reprojection_error_px")),
        "scene_sfm_track_length": _num(sfm.get("mean_track_length")),
        "scene_holdout_ssim": _num(gate.get("mean_holdout_ssim")), "scene_gate_psnr": _num(gate.get("gate_psnr")),
        "scene_3dgs_steps": _num(gate.get("steps"), int), "scene_3dgs_gaussians": _num(gate.get("num_gaussians"), int),
    }
    cols = ["index", "source_path", "source_name", "source_index", "source_time", "frame_width", "frame_height"]
    if sc.frames is None or not len(sc.frames):
        return per_scene, pd.DataFrame(columns=cols)
    f = sc.frames[sc.frames.role == "blurry"]
    video = f.time.notna()
    if "source_name" in f.columns:  # the original file name (image folders) or the video's
        name = f.source_name.astype(object).where(f.source_name.notna(), None)
    else:  # older frames.parquet: a video's name is its file's; an image folder's renumbered frames have lost theirs
        name = pd.Series([Path(src).name if v else None for src, v in zip(f.source, video)], index=f.index, dtype=object)
    table = pd.DataFrame({"index": f["index"].astype(int), "source_path": f.source.astype(object), "source_name": name,
                          "source_index": f.source_index.astype(int), "source_time": f.time.astype(float),
                          "frame_width": f.width.astype(int), "frame_height": f.height.astype(int)})
    return per_scene, table[cols]


def _place(src: str | Path, dst: Path) -> None:
    """Hard link when possible (same file system, no extra space), else copy."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def _coefficients(value) -> np.ndarray | None:
    """A pair's (3, 4) colour coefficients from the merged scores, or None where the pair has none."""
    if value is None or (np.isscalar(value) and pd.isna(value)) or len(value) != 12:
        return None
    return from_list(value)


def match_colour(image: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """``A image + b`` per pixel of a float sRGB (H, W, 3) image in [0, 1], clipped to [0, 1]."""
    return np.clip(image @ coeffs[:, :3].T + coeffs[:, 3], 0.0, 1.0).astype(np.float32)


def coverage_mask(alpha_path: str | Path, hole_alpha: float) -> np.ndarray:
    """The render's coverage as an 8-bit mask (H, W): 255 where its alpha reaches ``hole_alpha``, 0 in holes."""
    alpha = read_image(alpha_path)[..., 0]
    return np.where(alpha >= hole_alpha, 255, 0).astype(np.uint8)


def pack_dataset(scenes: list[SceneInputs], settings: PackSettings, out_dir: str | Path, hole_alpha: float = HOLE_ALPHA,
                 build_config: dict | None = None) -> pd.DataFrame:
    """Write the dataset folder. ``hole_alpha``: ``score.hole_alpha``, the coverage threshold of the masks
    (``mask_path``) packed beside every kept sharp image and patch. ``build_config``: the resolved config of
    the build, whose digest the summary and the card record (``curate.fingerprint``)."""
    from .fingerprint import config_digest, dataset_digest, hash_files

    out_dir = Path(out_dir)
    names = [sc.scene for sc in scenes]
    problems = split_problems(names, settings)
    if problems:
        raise ValueError("; ".join(problems))
    by_scene = scene_splits(names, settings)
    rows = []
    with atomic_dir(out_dir) as tmp:
        for sc in scenes:
            pairs = sc.pairs.merge(sc.refined.drop(columns=["scene", "name"]), on="index", how="left")
            pairs = pairs.merge(sc.scores.drop(columns=["scene", "name"]), on="index", how="left")
            pairs = pairs.merge(sc.renders[["index", "blurry_path", "sharp_path", "alpha_path"]], on="index", how="left")
            per_scene, lineage = scene_lineage(sc)
            pairs = pairs.merge(lineage, on="index", how="left")
            pairs["split"] = by_scene[sc.scene] if by_scene is not None else frame_splits(pairs["index"], settings)
            patches_by_index = {i: g for i, g in sc.patches[sc.patches.kept].groupby("index")} if len(sc.patches) else {}
            for _, p in pairs.sort_values("index").iterrows():
                coeffs = _coefficients(p.get("colour_coefficients"))
                base = {
                    "scene": sc.scene, "frame": p["name"], "index": int(p["index"]), "split": p["split"], "kept": bool(p["kept"]),
                    "reasons": p["reasons"], "review": p["review"], "bpr_status": p["status"], "bpr_flags": p["flags"],
                    "delta_rotation_deg": p["delta_rotation_deg"], "delta_translation": p["delta_translation"],
                    "scene_holdout_psnr": float(sc.gate.get("mean_holdout_psnr", float("nan"))), "scene_gate_passed": bool(sc.gate.get("passed", False)),
                    **{c: p[c] for c in POSE_COLUMNS}, **{c + "_init": p[c + "_init"] for c in POSE_COLUMNS},
                    **{c: p.get(c) for c in ("quality", "quality_scorer", "hole_share", "camera_distance", "centroid_offset_px", "lowfreq_psnr",
                                             "flow_lowfreq_px", "blur_magnitude_px", "blur_minor_px", "blur_orientation_deg", "colour_model")},
                    "colour_coefficients": None if coeffs is None else [float(v) for v in coeffs.reshape(-1)],
                    "sharp_colour_matched": bool(settings.match_colour and coeffs is not None and p["kept"]),
                    **per_scene,
                    **{c: (None if pd.isna(p[c]) else p[c]) for c in lineage.columns if c != "index"},
                }
                blurry_rel = sharp_rel = mask_rel = None
                width = height = None
                if isinstance(p.get("sharp_path"), str):
                    blurry_img = read_image(p["blurry_path"])
                    height, width = blurry_img.shape[:2]
                if p["kept"]:
                    stem = Path(p["name"])
                    blurry_rel = f"{p['split']}/blurry/{sc.scene}/{stem}"
                    sharp_rel = f"{p['split']}/sharp/{sc.scene}/{stem}"
                    mask_rel = f"{p['split']}/mask/{sc.scene}/{stem.with_suffix('.png')}"
                    mask = coverage_mask(p["alpha_path"], hole_alpha)
                    write_image(tmp / mask_rel, mask)
                    _place(p["blurry_path"], tmp / blurry_rel)
                    if base["sharp_colour_matched"]:
                        (tmp / sharp_rel).parent.mkdir(parents=True, exist_ok=True)
                        write_image(tmp / sharp_rel, match_colour(read_image(p["sharp_path"]), coeffs))
                    else:
                        _place(p["sharp_path"], tmp / sharp_rel)
                rows.append({**base, "kind": "pair", "blurry_path": blurry_rel, "sharp_path": sharp_rel, "mask_path": mask_rel,
                             "image_width": width, "image_height": height,
                             "patch": None, "patch_x": 0 if width else None, "patch_y": 0 if width else None, "patch_width": width, "patch_height": height})
                if p["kept"] and settings.write_patches and p["index"] in patches_by_index:
                    sharp_img = read_image(p["sharp_path"])
                    if base["sharp_colour_matched"]:
                        sharp_img = match_colour(sharp_img, coeffs)
                    for q in patches_by_index[p["index"]].itertuples(index=False):
                        stem = Path(p["name"]).stem
                        rel = {k: f"{p['split']}/patches/{k}/{sc.scene}/{stem}_p{q.patch:03d}.png" for k in ("blurry", "sharp", "mask")}
                        box = (slice(q.y, q.y + q.height), slice(q.x, q.x + q.width))
                        for k, img in (("blurry", blurry_img), ("sharp", sharp_img), ("mask", mask)):
                            (tmp / rel[k]).parent.mkdir(parents=True, exist_ok=True)
                            write_image(tmp / rel[k], img[box])
                        rows.append({**base, "kind": "patch", "blurry_path": rel["blurry"], "sharp_path": rel["sharp"], "mask_path": rel["mask"], "image_width": width,
                                     "image_height": height, "patch": q.patch, "patch_x": q.x, "patch_y": q.y, "patch_width": q.width,
                                     "patch_height": q.height, "hole_share": q.hole_share})
            write_scene_tables(sc, tmp / "scenes" / sc.scene)
        manifest = write_table(hash_files(pd.DataFrame(rows, columns=MANIFEST_SCHEMA.names), tmp), tmp / "manifest.parquet", MANIFEST_SCHEMA)
        from ..provenance import provenance
        from .figures import write_figures

        fingerprint = {"dataset_digest": dataset_digest(manifest), "config_digest": None if build_config is None else config_digest(build_config),
                       "code": provenance()}
        figures = write_figures(scenes, manifest, tmp, tmp / "figures", settings.contact_sheet_pairs)
        (tmp / "README.md").write_text(dataset_card(scenes, manifest, figures, settings, hole_alpha, fingerprint))
        (tmp / "summary.json").write_text(json.dumps({**summary(scenes, manifest), **fingerprint}, indent=2))
    pairs = manifest[manifest.kind == "pair"]
    kept = {split: int((pairs.kept & (pairs.split == split)).sum()) for split in SPLITS}
    log.info("dataset: %d scenes, %d pairs, %d kept (%d train / %d val / %d test), %d patches; digest %s", len(scenes), len(pairs), int(pairs.kept.sum()),
             kept["train"], kept["val"], kept["test"], int((manifest.kind == "patch").sum()), fingerprint["dataset_digest"])
    for split in ("test", "val"):
        if not kept[split]:
            assigned = int((pairs.split == split).sum())
            log.warning("the %s split holds no kept pair (%s)%s", split, f"its {assigned} pairs were all rejected" if assigned else "no pairs assigned to it",
                        ": evaluate will mark it 'no images'" if split == "test" else ": NAFNet will train without validation")
    return manifest


def write_scene_tables(sc: SceneInputs, folder: Path) -> None:
    """``scenes/<scene>/``: the scene's tables as the build wrote them (``files``) and ``scene.json`` (the sheet's
    row, SfM's summary and the 3DGS gate)."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, path in sc.files.items():
        shutil.copyfile(path, folder / name)
    info = {"scene": sc.scene, "sheet": sc.sheet, "sfm": sc.sfm, "3dgs": sc.gate}
    (folder / "scene.json").write_text(json.dumps(info, indent=2, sort_keys=True, default=str))


def summary(scenes: list[SceneInputs], manifest: pd.DataFrame) -> dict:
    pairs = manifest[manifest.kind == "pair"]
    return {
        "scenes": {sc.scene: {"holdout_psnr": sc.gate.get("mean_holdout_psnr"), "gate_passed": bool(sc.gate.get("passed", False)),
                              "pairs": int((pairs.scene == sc.scene).sum()), "kept": int((pairs.kept & (pairs.scene == sc.scene)).sum())} for sc in scenes},
        "pairs": int(len(pairs)), "kept": int(pairs.kept.sum()), "rejected": int((~pairs.kept).sum()),
        "rejected_by_reason": count_reasons(pairs), "patches": int((manifest.kind == "patch").sum()),
        "splits": {s: int((pairs.kept & (pairs.split == s)).sum()) for s in SPLITS},
        "split_scenes": {s: sorted(pairs.loc[pairs.split == s, "scene"].unique().tolist()) for s in SPLITS},
    }


def split_rule(scenes: list[str], s: PackSettings) -> str:
    """One sentence for the card: how this dataset's splits were chosen."""
    if len(scenes) < 2:
        return (f"One scene, split by frames: the last {s.test_share:g} of its blurry frames (by index, kept or rejected) are `test`, "
                f"the block of {s.val_share:g} before them `val`, the rest `train` (`pack.test_share`, `pack.val_share`).")
    test = "named in `pack.test_scenes`" if s.test_scenes else f"a seeded choice of {s.test_share:g} of the scenes, at least one (`pack.test_share`)"
    val = "named in `pack.val_scenes`" if s.val_scenes else f"a seeded choice of {s.val_share:g} of the other scenes (`pack.val_share`)"
    seeded = f" Seeded choices rank the scenes by SHA-256 of `seed:scene` (`pack.seed` = {s.seed})." if not (s.test_scenes and s.val_scenes) else ""
    return f"Split by whole scenes (no scene is in two splits): test scenes {test}, validation scenes {val}, the rest train.{seeded}"


INDICATOR_COLUMNS = [
    "## Per-pair scores and indicators (manifest columns)", "",
    "- `quality`, `quality_scorer`: the render's no-reference quality (MUSIQ 0-100 higher is better, or PIQE 0-100 lower is better).",
    "- `hole_share`: share of the render (patches: of the patch) its 3DGS model left uncovered.",
    "- `camera_distance`: distance from the pair's camera to the nearest 3DGS training camera, in mean sharp-camera spacings.",
    "- `centroid_offset_px`: residual blur-kernel centroid offset after pose refinement (px).",
    "- `lowfreq_psnr`: PSNR (dB) of the x4 area-downsampled sharp render, mapped by the pair's colour model, against the blurry frame, "
    "over the blocks the render covers entirely (NaN when none is).",
    "- `flow_lowfreq_px`: the sharp target's misalignment against the blurry frame's content in pixels, measured without ground "
    "truth: median magnitude of the dense optical flow (OpenCV DIS) from the colour-mapped render to the blurry frame, both area-"
    "downsampled (`score.flow_downsample`, x4) so that motion blur is mostly averaged away, over covered, textured pixels; in "
    "full-resolution pixels (null/NaN: too little texture). A few tenths of a pixel is its floor under heavy blur.",
    "- `blur_magnitude_px`, `blur_minor_px`, `blur_orientation_deg`: the blur kernel between sharp and blurry image (2-sigma extents "
    "of its axes, major axis orientation).",
    "- `colour_model`, `colour_coefficients`: exposure / white-balance model blurry ~ A sharp + b, 12 numbers `[A | b]` row-major.",
]


LOADING_RECIPE = """```python
import os
from datasets import Image, load_dataset

root = "results/dataset"  # this folder
rows = load_dataset("parquet", data_files=os.path.join(root, "manifest.parquet"), split="train")  # "train": all rows of the file
pairs = rows.filter(lambda r: r["kind"] == "pair" and r["kept"] and r["split"] == "test")  # our split: train | val | test
pairs = pairs.map(lambda r: {"blurry": os.path.join(root, r["blurry_path"]), "sharp": os.path.join(root, r["sharp_path"])})
pairs = pairs.cast_column("blurry", Image()).cast_column("sharp", Image())  # PIL images, decoded when read
```

In DuckDB: `SELECT split, count(*) FROM 'manifest.parquet' WHERE kind = 'pair' AND kept GROUP BY split`."""


def dataset_card(scenes: list[SceneInputs], manifest: pd.DataFrame, figures: dict[str, str], settings: PackSettings | None = None,
                 hole_alpha: float = HOLE_ALPHA, fingerprint: dict | None = None) -> str:
    settings = settings or PackSettings()
    info = summary(scenes, manifest)
    pairs = manifest[manifest.kind == "pair"]
    scorer = ", ".join(sorted(pairs.quality_scorer.dropna().unique())) or "none"
    splits = info["splits"]
    lines = [
        "# gs-realblur dataset", "",
        "Real blurry frames paired with sharp 3D Gaussian Splatting renders at their blur-aware refined camera poses (GS-RealBlur).",
        "Images are 8-bit sRGB PNG. `manifest.parquet` lists every pair (kept or rejected, with reasons) and every kept patch; "
        "poses are world-to-camera, quaternions wxyz. `mask_path` is each kept sharp image's (and patch's) coverage: 8-bit, 255 where "
        f"the render's alpha reaches {hole_alpha:g} (`score.hole_alpha`), 0 where the 3DGS model left a hole; train and score only where it is 255 "
        "(gs-realblur's trainer and `evaluate` do).", "",
        f"**{info['kept']} of {info['pairs']} pairs kept** ({splits['train']} train, {splits['val']} val, {splits['test']} test), "
        f"{info['patches']} patches; image quality scorer: {scorer}.", "",
        "## Splits", "", split_rule([sc.scene for sc in scenes], settings), "",
        "| split | scenes | kept pairs |", "|---|---|---|",
    ]
    lines += [f"| {s} | {', '.join(info['split_scenes'][s]) or '-'} | {splits[s]} |" for s in SPLITS]
    lines += ["", "## Scenes", "", "| scene | held-out PSNR (dB) | 3DGS gate | pairs | kept | notes |", "|---|---|---|---|---|---|"]
    for sc in scenes:
        s = info["scenes"][sc.scene]
        psnr = f"{s['holdout_psnr']:.2f}" if s["holdout_psnr"] is not None else "-"
        lines.append(f"| {sc.scene} | {psnr} | {'pass' if s['gate_passed'] else 'FAIL'} | {s['pairs']} | {s['kept']} | {sc.sheet.get('notes', '') or ''} |")
    lines += ["", "## Rejected pairs by reason", "", "| reason | pairs |", "|---|---|"]
    lines += [f"| {r} | {n} |" for r, n in info["rejected_by_reason"].items()] or ["| (none) | 0 |"]
    lines += ["", "A pair rejected for several reasons counts under each.", "", *INDICATOR_COLUMNS, "",
              "## Lineage: from a pair back to the original frame", "",
              "The blurry images are **not** the original frames: each is the extracted frame (the capture decoded, scaled by "
              "`extract.downscale`) resampled to the undistorted PINHOLE camera of its scene, the camera the sharp render uses, so the two "
              "align pixel for pixel. To map a pair back:", "",
              "- `source_path` is the blurry capture (video or image folder), `source_index` the frame's position in it (decoded order, "
              "or the sorted folder), `source_time` its video timestamp in seconds, `source_name` the original file name (image folders) "
              "or the video's name; `sharp_source_path` is the capture the 3DGS scene was built from, `scene_notes` the sheet's notes.",
              "- `camera_model`, `fx fy cx cy`, `camera_width camera_height`: the undistorted camera of the pair (patches: the full "
              "image's, shifted by `patch_x patch_y`). `source_camera_model` and `source_camera_params` (COLMAP's parameter order) are the "
              "camera SfM estimated for the extracted frames of `frame_width` x `frame_height`: a pixel (u, v) of the pair is at "
              "`cam.img_from_cam([[(u - cx) / fx, (v - cy) / fy, 1]])` in the extracted frame, with `cam = pycolmap.Camera(model=source_camera_model, "
              "width=frame_width, height=frame_height, params=source_camera_params)`; the extracted frame is frame `source_index` of the capture, "
              "scaled down by `extract.downscale`.",
              "- `scenes/<scene>/frames.parquet` is the scene's extraction table (every sharp and blurry frame: `index`, `source_index`, "
              "`time`, `source`; its `path` column is relative to the build folder), `scenes/<scene>/cameras.parquet` the camera table, "
              "`scenes/<scene>/scene.json` the sheet row, SfM summary and 3DGS gate; the manifest's `scene_sfm_*`, `scene_3dgs_*`, "
              "`scene_holdout_*` and `scene_gate_*` columns repeat their main numbers.", "",
              "## Loading", "", "Paths in the manifest are relative to this folder. With Hugging Face `datasets`:", "", LOADING_RECIPE, "",
              "## Figures", ""]
    lines += [f"![{name}]({path})" for name, path in figures.items()]
    lines += alignment_section(scenes)
    kept = pairs[pairs.kept]
    if len(kept):
        lines += ["", "## Blur", "", f"Kernel magnitude (2-sigma extent of the major axis) over kept pairs: median {kept.blur_magnitude_px.median():.1f} px, "
                  f"90th percentile {kept.blur_magnitude_px.quantile(0.9):.1f} px."]
    if fingerprint is not None:
        from ..provenance import provenance_line

        lines += ["", "## Fingerprint", "",
                  f"- Dataset digest: `{fingerprint['dataset_digest']}` (SHA-256 of the manifest's rows, which carry the SHA-256 of every image "
                  "and mask: `blurry_sha256`, `sharp_sha256`, `mask_sha256`). Cite it with the dataset; `gsrealblur dataset-diff A B` "
                  "compares two builds.",
                  f"- Config digest: `{fingerprint['config_digest'] or 'not recorded'}` (the resolved config of the build).",
                  f"- Built by {provenance_line(fingerprint['code'])}."]
    return "\n".join(lines) + "\n"
