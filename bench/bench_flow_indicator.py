"""Benchmark: does score's ground-truth-free alignment indicator ``flow_lowfreq_px`` track the true misalignment?

On a built demo scene (``results/scenes/demo`` after ``snakemake --cores 2``: the demo's ground truth is
known), every refined pair's sharp target is rendered at several poses — the refined pose (the packed
render), the initial (registered) pose, and the refined pose turned about an axis in the image plane by
the angle that moves the image centre 0.5, 1, 2 and 4 px (a seeded direction per pair) — and for each
target two numbers are compared:

- the *true* misalignment: the rule ``alignment``'s measure, the DIS flow median (px) against the exact
  ground-truth sharp image at the blurry frame's mean exposure pose, over covered, textured pixels;
- the indicator, computed as ``score`` does (colour model fitted per target, ``flow.lowfreq_flow``) against
  the blurry frame, at several downsampling factors (1 = no low-pass), and two alternatives: the render
  convolved with the pair's estimated blur kernel re-centred on its centroid (``kernel``: the "most
  faithful" low-pass; the uncentred kernel would absorb the shift it should measure), and the kernel
  centroid offset (as BPR's centroid term sees it) and ``-lowfreq_psnr`` (rank only).

Reports Spearman's rank correlation per target set, the median indicator per known shift, the
indicator's error, and what a gate ``filter.max_flow_px`` at a few values would catch (targets truly off
by more than 1 px) and wrongly reject. Writes results/bench/flow_indicator.json and .md.

    python bench/bench_flow_indicator.py                  # the demo build in results/
    python bench/bench_flow_indicator.py --pairs 10       # the first 10 pairs
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import torch
import yaml
from scipy import ndimage, stats

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from output import write_results  # noqa: E402

from gsrealblur.analysis.alignment import AlignmentSettings, compare, ground_truth_image, undistorter  # noqa: E402
from gsrealblur.analysis.pose_accuracy import with_mean_exposure_poses  # noqa: E402
from gsrealblur.bpr.kernel import centroid, estimate_kernel, geometric_centre  # noqa: E402
from gsrealblur.bpr.scene import Camera, FrozenScene  # noqa: E402
from gsrealblur.capture.demo import DemoSettings, build_scene, intrinsics  # noqa: E402
from gsrealblur.flow import flow_stats, lowfreq_flow  # noqa: E402
from gsrealblur.geometry import quat_to_rotmat  # noqa: E402
from gsrealblur.geometry.lie import viewmat  # noqa: E402
from gsrealblur.io import read_image  # noqa: E402
from gsrealblur.photometric import apply_colour, fit_lowpassed, lowfreq_psnr  # noqa: E402

SHIFTS_PX = (0.5, 1.0, 2.0, 4.0)
FACTORS = (1, 2, 4, 8)
CHOSEN = "down4"  # score's flow_lowfreq_px at its default score.flow_downsample
GATES_PX = (0.75, 1.0, 1.5, 2.0)
BAD_PX = 1.0  # a target truly off by more than this is one a gate should catch


def kernel_flow(render: np.ndarray, blurry: np.ndarray, covered: np.ndarray) -> tuple[float, float]:
    """The render convolved with the pair's estimated kernel re-centred on its centroid, flow to the blurry
    frame (full resolution); and the kernel's centroid offset (px)."""
    k = estimate_kernel(torch.from_numpy(render).double().permute(2, 0, 1), torch.from_numpy(blurry).double().permute(2, 0, 1), size=41, lam=1e3)
    off = (centroid(k) - geometric_centre(k)).numpy()
    centred = np.clip(ndimage.shift(k.numpy(), (-off[1], -off[0]), order=1), 0, None)
    centred /= centred.sum()
    conv = cv2.filter2D(render, -1, centred[::-1, ::-1].astype(np.float32), borderType=cv2.BORDER_REFLECT)  # B ~ K * S: a convolution
    return flow_stats(conv, blurry, covered)["flow_median_px"], float(np.hypot(*off))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", default=str(ROOT / "results"), help="the build folder (results/)")
    ap.add_argument("--scene", default="demo")
    ap.add_argument("--pairs", type=int, default=0, help="first N refined pairs (0: all)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the shift directions")
    args = ap.parse_args()
    torch.set_num_threads(1)
    work = Path(args.work)
    d = work / "scenes" / args.scene
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    demo = DemoSettings.from_config(cfg["demo"])
    truth_scene = build_scene(demo.seed, demo.texture_px_per_m)
    gt = pd.read_parquet(work / "demo" / args.scene / "ground_truth.parquet")
    frames = pd.read_parquet(d / "frames.parquet")
    blurry_frames = frames[frames.role == "blurry"].set_index("index")
    width, height = int(blurry_frames.width.iloc[0]), int(blurry_frames.height.iloc[0])
    K = intrinsics(demo) * np.array([[width / demo.width], [height / demo.height], [1.0]])
    mean_poses = with_mean_exposure_poses(gt)[lambda g: g.role == "blurry"].set_index("index")
    undistort = undistorter(d / "sfm")
    cam = pd.read_parquet(d / "cameras.parquet").iloc[0]
    frozen = FrozenScene(d / "3dgs" / "scene.ply", Camera(int(cam.width), int(cam.height), float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy)))
    refined = pd.read_parquet(d / "poses_refined.parquet").set_index("index")
    initial = pd.read_parquet(d / "poses_initial.parquet").set_index("index")
    renders = pd.read_parquet(d / "renders.parquet").set_index("index")
    hole_alpha = float(cfg["score"]["hole_alpha"])
    settings = AlignmentSettings(hole_alpha=hole_alpha)
    rng = np.random.default_rng(args.seed)

    def render(p, omega=None):
        rot = torch.from_numpy(quat_to_rotmat([p.qw, p.qx, p.qy, p.qz])).double()
        t = torch.tensor([p.tx, p.ty, p.tz], dtype=torch.float64)
        if omega is not None:  # turn the camera about its own centre: x_cam' = dR x_cam
            turn = torch.from_numpy(cv2.Rodrigues(np.asarray(omega, np.float64))[0])
            rot, t = turn @ rot, turn @ t
        with torch.no_grad():
            img, alpha = frozen.render(viewmat(rot.float(), t.float()))
        return np.clip(img.numpy(), 0, 1).astype(np.float32), alpha.numpy()

    todo = list(refined.index[refined.status == "refined"])
    todo = todo[: args.pairs] if args.pairs else todo
    rows, t0 = [], time.perf_counter()
    for i in todo:
        blurry = read_image(renders.loc[i, "blurry_path"])
        truth = undistort(ground_truth_image(truth_scene, mean_poses.loc[int(blurry_frames.loc[i, "source_index"])], K, width, height,
                                             demo.sharp_supersample))
        targets = {"refined": (read_image(renders.loc[i, "sharp_path"]), read_image(renders.loc[i, "alpha_path"])[..., 0]),
                   "initial": render(initial.loc[i])}
        phi = rng.uniform(0, 2 * np.pi)  # turning by theta about (-sin phi, cos phi, 0) moves the centre f tan(theta) along (cos phi, sin phi)
        for shift in SHIFTS_PX:
            targets[f"shift_{shift:g}px"] = render(refined.loc[i], np.arctan(shift / float(cam.fx)) * np.array([-np.sin(phi), np.cos(phi), 0.0]))
        for name, (target, alpha) in targets.items():
            covered = alpha >= hole_alpha
            rt, bt = torch.from_numpy(target).double(), torch.from_numpy(blurry).double()
            coeffs = fit_lowpassed(rt, bt, cfg["score"]["colour_model"], int(cfg["score"]["colour_fit_downsample"]), torch.from_numpy(alpha).double())
            mapped = apply_colour(rt, coeffs).numpy().astype(np.float32)
            row = {"index": int(i), "target": name, "true_px": compare(truth, target, covered, settings)["flow_median_px"]}
            row.update({f"down{f}": lowfreq_flow(mapped, blurry, covered, f) for f in FACTORS})
            row["kernel"], row["centroid_px"] = kernel_flow(mapped, blurry, covered)
            row["neg_lowfreq_psnr"] = -lowfreq_psnr(mapped, blurry)
            rows.append(row)
        print(f"pair {i}: {time.perf_counter() - t0:.0f} s", flush=True)
    seconds = time.perf_counter() - t0
    table = pd.DataFrame(rows)
    measures = [*(f"down{f}" for f in FACTORS), "kernel", "centroid_px", "neg_lowfreq_psnr"]
    sets = {"refined": table.target == "refined", "initial": table.target == "initial", "refined+initial": table.target.isin(["refined", "initial"]),
            "all (with shifted)": table.target.notna()}
    spearman = {s: {m: float(stats.spearmanr(table.loc[mask, m], table.loc[mask, "true_px"], nan_policy="omit")[0]) for m in measures}
                for s, mask in sets.items()}
    medians = {t: {c: float(g[c].median()) for c in ["true_px", *measures]} for t, g in table.groupby("target", sort=False)}
    err = table[CHOSEN] - table.true_px
    error = {t: {"median": float(e.median()), "mad": float((e - e.median()).abs().median()), "p90_abs": float(e.abs().quantile(0.9))}
             for t, e in err.groupby(table.target, sort=False)}
    bad = table.true_px > BAD_PX
    gates = {f"{g:g}": {"caught": float((table[CHOSEN] > g)[bad].mean()), "wrongly_rejected": float((table[CHOSEN] > g)[~bad].mean()),
                        "demo_refined_rejected": int((table.loc[sets["refined"], CHOSEN] > g).sum())} for g in GATES_PX}
    result = {"scene": args.scene, "pairs": len(todo), "targets": len(table), "seconds": seconds, "chosen": CHOSEN, "spearman": spearman,
              "medians": medians, "error_px": error, "bad_px": BAD_PX, "gates": gates, "nan": {m: int(table[m].isna().sum()) for m in measures},
              "device": "cpu", "torch_threads": torch.get_num_threads()}
    header = ["targets", *measures]
    md = [f"| Spearman, {s} ({int(mask.sum())}) | " + " | ".join(f"{spearman[s][m]:.2f}" for m in measures) + " |" for s, mask in sets.items()]
    md += [f"| median, {t} (true {medians[t]['true_px']:.2f} px) | " + " | ".join(f"{medians[t][m]:.2f}" for m in measures) + " |" for t in medians]
    notes = [f"{len(todo)} pairs of scene {args.scene}, {len(table)} targets, {seconds:.0f} s on the CPU ({torch.get_num_threads()} torch thread). "
             "Columns: the indicator at downsampling factors 1, 2, 4, 8 (`down4` is score's `flow_lowfreq_px`), the kernel-convolved render, "
             "the kernel's centroid offset, -lowfreq_psnr. Rows: Spearman's rank correlation with the true misalignment against the "
             "mean-exposure ground truth, then medians per target.", "",
             f"Error of `{CHOSEN}` against the truth (px): " + "; ".join(f"{t} median {e['median']:+.2f}, MAD {e['mad']:.2f}, 90% within {e['p90_abs']:.2f}"
                                                                      for t, e in error.items()) + ".", "",
             f"A gate `filter.max_flow_px` on all targets (truly off by more than {BAD_PX:g} px: {int(bad.sum())} of {len(table)}): "
             + "; ".join(f"at {g} px catches {v['caught']:.0%}, wrongly rejects {v['wrongly_rejected']:.0%} and rejects {v['demo_refined_rejected']} of the "
                         f"{int(sets['refined'].sum())} refined (packed) demo pairs" for g, v in gates.items()) + "."]
    write_results("flow_indicator", result, header, md, notes)


if __name__ == "__main__":
    main()
