"""Benchmark: estimate_pose's two localisation modes on a sparse sharp pass, against ground truth.

The demo capture's extracted frames (results/scenes/demo/frames.parquet, built by the workflow; only read)
with only K of its sharp frames, evenly spaced: reconstruct those K (GLOMAP), then place all the blurry
frames in that model with ``estimate_pose.mode: register`` and ``mode: joint``. Per mode: the share of
blurry frames placed, their pose errors against the ground truth's mid-exposure poses after the project's
pose-accuracy alignment (analysis/pose_accuracy.py: a similarity fitted on the K sharp cameras), seconds;
joint also its Sim(3) residual to the sharp model. Translation errors are given in mean spacings of the
*dense* ground-truth sharp path (the demo's usual unit) and of the K sharp cameras used.
Writes results/bench/localisation.json and .md; scratch in a temporary folder.

    python bench/bench_localisation.py              # K = 4, 6, 8 and all 60 (about 2 minutes on 2 cores)
    python bench/bench_localisation.py --sharp 4
"""

from __future__ import annotations

import argparse
import logging
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from output import write_results  # noqa: E402

SCENE = ROOT / "results" / "scenes" / "demo"
GROUND_TRUTH = ROOT / "results" / "demo" / "demo" / "ground_truth.parquet"


def one(k: int, frames: pd.DataFrame, gt: pd.DataFrame, work: Path) -> dict:
    from gsrealblur.analysis.pose_accuracy import pose_accuracy
    from gsrealblur.geometry import camera_centers, mean_spacing, quat_to_rotmat
    from gsrealblur.sfm.reconstruct import SfMError, SfMSettings, reconstruct_scene
    from gsrealblur.sfm.register import RegisterSettings, estimate_scene_poses

    sharp_all = frames[frames.role == "sharp"].sort_values("index")
    keep = sharp_all["index"].to_numpy()[np.unique(np.linspace(0, len(sharp_all) - 1, k).round().astype(int))]
    sub = pd.concat([sharp_all[sharp_all["index"].isin(keep)], frames[frames.role == "blurry"]], ignore_index=True)
    out = {"sharp_frames": int(len(keep)), "sharp_indices": [int(i) for i in keep], "blurry_frames": int((sub.role == "blurry").sum())}
    t0 = time.perf_counter()
    try:
        summary = reconstruct_scene("demo", sub, work / "sfm", work / "cameras.parquet", work / "sharp_poses.parquet", SfMSettings())
    except SfMError as exc:
        return {**out, "reconstruct_error": str(exc)}
    out["reconstruct"] = {"seconds": time.perf_counter() - t0, "registered": summary["registered"], "mapper": summary["mapper"],
                          "reprojection_error_px": summary["mean_reprojection_error_px"]}
    sharp_poses = pd.read_parquet(work / "sharp_poses.parquet")
    g = gt[gt.role == "sharp"].set_index("index").loc[sharp_all.set_index("index").source_index.loc[keep].to_numpy()]
    rots = quat_to_rotmat(g[["qw", "qx", "qy", "qz"]].to_numpy())
    sparse_spacing = mean_spacing(camera_centers(rots, g[["tx", "ty", "tz"]].to_numpy()))
    for mode in ("register", "joint"):
        t0 = time.perf_counter()
        poses = estimate_scene_poses("demo", sub, work / "sfm", work / f"{mode}.parquet", work / f"{mode}_undistorted", RegisterSettings(mode=mode),
                                     check_share=False, summary_path=work / f"{mode}.json")
        seconds = time.perf_counter() - t0
        metrics, per_frame = pose_accuracy(gt, frames, sharp_poses, poses)
        m = metrics["blurry_initial"]
        blurry = per_frame[per_frame.role == "blurry"]
        entry = {"seconds": seconds, "registered": m["registered"], "total": m["total"], "share": m["share"],
                 "rotation_deg_median": m.get("rotation_deg_median"), "rotation_deg_max": m.get("rotation_deg_max"),
                 "translation_spacing_median": m.get("translation_spacing_median"), "translation_spacing_max": m.get("translation_spacing_max"),
                 "translation_sparse_spacing_median": float(blurry.translation_error.median() / sparse_spacing) if len(blurry) else None,
                 "reasons": poses.loc[poses.status != "registered", "reason"].value_counts().to_dict()}
        if mode == "joint":
            import json

            js = json.loads((work / "joint.json").read_text())["joint"]
            entry["joint"] = {key: js.get(key) for key in ("mapper", "fallback", "alignment", "camera_max_param_change", "pairs", "timings")}
        out[mode] = entry
    out["dense_spacing"] = metrics["mean_sharp_spacing"]
    out["sparse_spacing"] = sparse_spacing
    return out


def _fmt(v, spec=".3f") -> str:
    return "-" if v is None else format(v, spec)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sharp", type=int, nargs="+", default=[4, 6, 8, 60], help="sharp frames kept (evenly spaced; 60 = all of the demo)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    frames = pd.read_parquet(SCENE / "frames.parquet")
    frames["path"] = [str(ROOT / p) if not Path(p).is_absolute() else p for p in frames.path]
    gt = pd.read_parquet(GROUND_TRUTH)
    runs = []
    for k in args.sharp:
        with tempfile.TemporaryDirectory(prefix=f"localisation_{k}_") as tmp:
            runs.append(one(k, frames, gt, Path(tmp)))
    rows, header = [], ["sharp views", "mode", "placed", "rot. median (deg)", "rot. max (deg)", "transl. median (dense sp.)",
                        "transl. max (dense sp.)", "transl. median (sparse sp.)", "Sim(3) residual median / max (sparse sp.)", "seconds"]
    for r in runs:
        if "reconstruct_error" in r:
            rows.append(f"| {r['sharp_frames']} | (reconstruct failed) | - | - | - | - | - | - | - | - |")
            continue
        for mode in ("register", "joint"):
            e = r[mode]
            a = e.get("joint", {}).get("alignment", {})
            res = f"{a['residual_median_spacings']:.3f} / {a['residual_max_spacings']:.3f}" if "residual_median_spacings" in a else "-"
            rows.append(f"| {r['sharp_frames']} | {mode} | {e['registered']}/{e['total']} | {_fmt(e['rotation_deg_median'])} | {_fmt(e['rotation_deg_max'])} | "
                        f"{_fmt(e['translation_spacing_median'])} | {_fmt(e['translation_spacing_max'])} | {_fmt(e['translation_sparse_spacing_median'])} | {res} | {e['seconds']:.1f} |")
    notes = [
        "Demo capture (results/scenes/demo: 320x240 synthetic, ground truth known), only the given number of sharp frames "
        "(evenly spaced over the gimbal pass) reconstructed with GLOMAP, then all blurry frames placed in that model. "
        "Errors against the mid-exposure ground-truth pose after aligning the sharp model to the ground truth (analysis/pose_accuracy.py); "
        "dense sp. = mean spacing of all ground-truth sharp cameras, sparse sp. = of the sharp views used. seconds: estimate_pose alone "
        f"(SIFT of the blurry frames included), {platform.processor() or platform.machine()}, 2 threads.",
    ]
    write_results("localisation", {"runs": runs, "platform": platform.platform()}, header, rows, notes)


if __name__ == "__main__":
    main()
