"""Benchmark: BPR under an exposure and white-balance shift of the handheld pass, with and without the colour model.

On a built scene (default: the demo, ``results/scenes/demo`` after ``snakemake --cores 2``), the undistorted
blurry frames are shifted as a camera would shift them — a gain on linear intensity (x1.3 overall, red
x1.1 and blue x0.88 on top: a white-balance change), then back to 8-bit sRGB — and BPR is run from the
same initial poses on the shifted and the original frames, once with ``refine_bpr.colour_model`` as
configured (gain_offset) and once with ``none``. For each frame it compares the refined pose on the
shifted frames with the refined pose on the original ones, in image space (mean displacement in pixels of
the scene's Gaussians visible from the frame, between the two poses) and as rotation / translation,
against BPR's own correction (refined vs initial pose, same measure). Writes results/bench/colour_shift.json
and .md.

    python bench/bench_colour_shift.py                       # the demo build in results/
    python bench/bench_colour_shift.py --work path/to/another/build --frames 20
"""

from __future__ import annotations

import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from output import build_arguments, built_scene, registered_frames, stage_settings, start_on_build, write_results  # noqa: E402

from gsrealblur.bpr.refine import refine_scene  # noqa: E402
from gsrealblur.bpr.settings import BPRSettings  # noqa: E402
from gsrealblur.geometry import image_displacement_px, quat_to_rotmat, rotation_error_deg  # noqa: E402
from gsrealblur.io import linear_to_srgb, read_image, srgb_to_linear, write_image  # noqa: E402
from gsrealblur.splat.ply import load_ply  # noqa: E402

GAIN = np.array([1.3 * 1.1, 1.3, 1.3 * 0.88])  # linear-light gain per channel: exposure x1.3 and a white-balance shift


def shift_frame(src: Path, dst: Path) -> None:
    """The frame as the handheld pass would have recorded it with another exposure and white balance."""
    write_image(dst, linear_to_srgb(np.clip(srgb_to_linear(read_image(src)) * GAIN, 0, 1)))


def displacement_px(means: np.ndarray, cam: pd.Series, pose_a: np.ndarray, pose_b: np.ndarray) -> float:
    """``geometry.image_displacement_px`` between world->camera poses a and b given as qw qx qy qz tx ty tz."""
    return image_displacement_px(means, (quat_to_rotmat(pose_a[:4]), pose_a[4:]), (quat_to_rotmat(pose_b[:4]), pose_b[4:]),
                                 cam.fx, cam.fy, cam.cx, cam.cy, int(cam.width), int(cam.height))


def main() -> None:
    ap = build_arguments(__doc__, frames=0)
    args = ap.parse_args()
    scene_dir, cfg = start_on_build(args)
    base = BPRSettings.from_config(stage_settings(cfg, "refine_bpr"))
    reg = registered_frames(scene_dir, args.frames)
    built = built_scene(scene_dir)
    means = load_ply(built.ply)["means"].double().numpy()
    cam = built.cameras.iloc[0]
    cols = ["qw", "qx", "qy", "qz", "tx", "ty", "tz"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        shifted = reg.copy()
        for i, row in enumerate(reg.itertuples()):
            dst = tmp / f"shifted_{row.index:05d}.png"
            shift_frame(Path(row.undistorted_path), dst)
            shifted.loc[shifted["index"] == row.index, "undistorted_path"] = str(dst)
        runs, seconds = {}, {}
        for model in (base.colour_model if base.colour_model != "none" else "gain_offset", "none"):
            s = replace(base, colour_model=model)
            for name, table in (("original", reg), ("shifted", shifted)):
                t0 = time.perf_counter()
                runs[model, name] = refine_scene(args.scene, table, built.cameras, built.ply, built.gate, built.scene_scale, s, tmp / f"{model}_{name}.parquet", num_threads=args.threads).set_index("index")
                seconds[model, name] = time.perf_counter() - t0
                print(f"{model} / {name}: {seconds[model, name]:.0f} s", flush=True)
    result = {"scene": args.scene, "work": str(args.work), "frames": int(len(reg)), "gain_linear": GAIN.tolist(), "models": {}}
    rows = []
    for model in dict.fromkeys(m for m, _ in runs):
        orig, shift = runs[model, "original"], runs[model, "shifted"]
        ok = orig.index[(orig.status == "refined") & (shift.loc[orig.index, "status"] == "refined")]
        per = []
        for idx in ok:
            p0 = orig.loc[idx, [f"{c}_init" for c in cols]].to_numpy(float)
            pa, pb = orig.loc[idx, cols].to_numpy(float), shift.loc[idx, cols].to_numpy(float)
            per.append({"index": int(idx), "correction_px": displacement_px(means, cam, p0, pa), "shift_effect_px": displacement_px(means, cam, pa, pb),
                        "correction_deg": rotation_error_deg(quat_to_rotmat(pa[:4]), quat_to_rotmat(p0[:4])),
                        "shift_effect_deg": rotation_error_deg(quat_to_rotmat(pa[:4]), quat_to_rotmat(pb[:4])),
                        "correction_translation": float(np.linalg.norm(pa[4:] - p0[4:])), "shift_effect_translation": float(np.linalg.norm(pa[4:] - pb[4:]))})
        per = pd.DataFrame(per)
        summary = {"frames_compared": int(len(per)), "median_correction_px": float(per.correction_px.median()), "median_shift_effect_px": float(per.shift_effect_px.median()),
                   "ratio_of_medians": float(per.shift_effect_px.median() / per.correction_px.median()),
                   "mean_ratio": float((per.shift_effect_px / per.correction_px).mean()),
                   "median_correction_deg": float(per.correction_deg.median()), "median_shift_effect_deg": float(per.shift_effect_deg.median()),
                   "seconds_original": seconds[model, "original"], "seconds_shifted": seconds[model, "shifted"], "frames": per.to_dict("records")}
        result["models"][model] = summary
        rows.append(f"| {model} | {len(per)} | {summary['median_correction_px']:.3f} | {summary['median_shift_effect_px']:.3f} | {100 * summary['ratio_of_medians']:.1f}% "
                    f"| {summary['median_correction_deg']:.4f} | {summary['median_shift_effect_deg']:.4f} |")
    write_results("colour_shift", result, ["colour model", "frames", "BPR correction (px, median)", "shifted - original (px, median)", "ratio",
                                           "correction (deg)", "shifted - original (deg)"], rows,
                  [f"Scene {args.scene} in {args.work}; blurry frames shifted by a linear-light gain {GAIN.round(3).tolist()} (exposure x1.3 and a "
                   "white-balance change), 8-bit sRGB. Both runs start from the same initial poses. px: mean image displacement of the visible "
                   "Gaussians between two poses."])


if __name__ == "__main__":
    main()
