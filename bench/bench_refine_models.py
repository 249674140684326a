"""Benchmark: the refinement models on the demo's own blurry frames — BPR (the paper's) and the exposure-trajectory
model (``refine_bpr.model: trajectory``) — measured in pixels against the exact ground truth.

On a built demo scene (``snakemake --cores 2`` first), every registered blurry frame is refined from its
registered pose by each model (``bpr.refine.refine_scene``, settings from the config's ``refine_bpr`` with
``model`` switched), its target rendered (``bpr.render``), and the alignment rule's measure applied
(``analysis.alignment``: DIS optical flow median of the target against the exact sharp image at the
frame's mean and mid exposure pose, on the pair's undistorted grid; PSNR / SSIM over covered pixels).
Writes results/bench/refine_models.{json,md}: per model and reference, the median over the same pairs for
every model (those every model refined; the count is in the table, each model's flagged frames are listed
apart), and the seconds per frame of the refinement on this machine. Work files go to a temporary folder.

The ``truth`` row renders every target at the frame's ground-truth mean exposure pose, carried into the
model's frame by the similarity of the sharp cameras to their truth (``analysis.pose_accuracy``): the
floor any pose estimate meets on this measure, set by the 3DGS model and the SfM frame.

    python bench/bench_refine_models.py                    # all 40 demo frames, bpr, trajectory and truth
    python bench/bench_refine_models.py --frames 10 --models lm adam@30 lm@20
    python bench/bench_refine_models.py --quick      # 2 frames, bpr and truth (a check of the script)
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import pandas as pd
from output import build_arguments, built_scene, registered_frames, start_on_build, write_results

from gsrealblur.analysis.alignment import AlignmentSettings, alignment_summary, scene_alignment
from gsrealblur.analysis.pose_accuracy import blurry_references_in_model
from gsrealblur.bpr.refine import refine_scene
from gsrealblur.bpr.render import render_scene
from gsrealblur.bpr.settings import BPRSettings
from gsrealblur.config import scene_seed, stage_section
from gsrealblur.geometry import rotmat_to_quat
from gsrealblur.io import FRAMES_SCHEMA, GROUND_TRUTH_SCHEMA, POSE_COLUMNS, read_table


MODEL_KINDS = ("bpr", "trajectory", "adam", "lm", "lm+rs", "lm+rse", "truth")


def model_name(name: str) -> str:
    """``--models`` entry: bpr, trajectory (the config's solver), adam / trajectory@N (the trajectory model fitted by
    Adam, N iterations), lm / lm@N (fitted by Levenberg-Marquardt, at most N loss evaluations), lm+rs / lm+rs@N (lm
    with the rolling shutter modelled, ``--readout-ms``, and a quadratic path), lm+rse / lm+rse@N (as lm+rs with the read-out
    estimated within [0, ``--readout-max-ms``], ``refine_bpr.rolling_shutter_range_ms``) or truth."""
    kind, _, n = name.partition("@")
    counted = kind in ("trajectory", "adam", "lm", "lm+rs", "lm+rse")
    if kind not in MODEL_KINDS or (n and (not counted or not n.isdigit() or int(n) < 1)):
        raise argparse.ArgumentTypeError(f"'{name}': expected bpr, trajectory, trajectory@N or adam@N (Adam, N iterations), lm or lm@N "
                                         "(Levenberg-Marquardt, at most N evaluations; N >= 1), lm+rs or lm+rs@N (with --readout-ms), lm+rse or lm+rse@N "
                                         "(read-out estimated) or truth")
    return name


def model_settings(name: str, base: BPRSettings, readout_ms: float = 0.0, exposure_ms: float | None = None, readout_max_ms: float = 40.0) -> BPRSettings:
    """The refinement settings of a ``--models`` entry (truth: the config's, unused); ``readout_ms`` and
    ``exposure_ms`` (default the config's): lm+rs's ``rolling_shutter_ms`` and ``exposure_ms``; ``readout_max_ms``:
    the top of lm+rse's read-out range."""
    kind, _, n = name.partition("@")
    if kind == "truth":
        return base
    if kind == "bpr":
        return replace(base, model="bpr", rolling_shutter_ms=0.0, rolling_shutter_range_ms=None)  # the paper's model has no read-out
    solver = {"trajectory": "adam" if n else base.trajectory_solver, "adam": "adam", "lm": "lm", "lm+rs": "lm", "lm+rse": "lm"}[kind]
    s = replace(base, model="trajectory", trajectory_solver=solver, **({"rolling_shutter_range_ms": None} if solver == "adam" else {}))  # Adam fixes it
    if kind == "lm+rs":  # with the read-out modelled and a quadratic path: the rows span more than the exposure, along a curved shake
        s = replace(s, rolling_shutter_ms=readout_ms, rolling_shutter_range_ms=None, exposure_ms=exposure_ms or base.exposure_ms,
                    trajectory_order=max(2, base.trajectory_order))  # given, not estimated
    if kind == "lm+rse":  # the same, the read-out estimated from 0 within [0, readout_max_ms]
        s = replace(s, rolling_shutter_ms=0.0, rolling_shutter_range_ms=(0.0, readout_max_ms), exposure_ms=exposure_ms or base.exposure_ms,
                    trajectory_order=max(2, base.trajectory_order))
    if n:
        s = replace(s, **({"trajectory_iterations": int(n)} if solver == "adam" else {"trajectory_evaluations": int(n)}))
    return s


def settings_overrides(items: list[str]) -> dict:
    """``--set`` entries ``key=value`` as {key: YAML value}."""
    import yaml

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set {item!r}: expected KEY=VALUE (a refine_bpr key)")
        out[key] = yaml.safe_load(value)
    return out


def truth_poses(todo: pd.DataFrame, references: dict[int, dict]) -> pd.DataFrame:
    """``todo``'s frames as refined rows at their ground-truth mean exposure pose (``references``, in the model's frame)."""
    rows = []
    for _, fr in todo.iterrows():
        rot, t = references[int(fr["index"])]["mean"]
        rows.append({**fr.to_dict(), "status": "refined", "flags": "", "seconds": 0.0, **dict(zip(POSE_COLUMNS, [*rotmat_to_quat(rot), *t]))})
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> None:
    ap = build_arguments(__doc__, frames=0)
    ap.add_argument("--models", nargs="+", default=["bpr", "trajectory", "truth"], type=model_name,
                    help="bpr, trajectory (the config's settings), adam@N / trajectory@N (Adam, N iterations), lm@N (Levenberg-Marquardt, N evaluations) or truth")
    ap.add_argument("--quick", action="store_true", help="2 frames, bpr and truth (a check of the script, not a measurement)")
    ap.add_argument("--ignore-gate", action="store_true", help="refine even when the scene failed its 3DGS gate (its held-out PSNR is recorded)")
    ap.add_argument("--readout-ms", type=float, default=0.0, help="lm+rs: the rolling shutter's read-out time (refine_bpr.rolling_shutter_ms)")
    ap.add_argument("--readout-max-ms", type=float, default=40.0, help="lm+rse: the read-out is estimated within [0, this] ms")
    ap.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                    help="refine_bpr settings for every model (YAML values), e.g. rolling_shutter_range_ms=[0,40] trajectory_order=2")
    args = ap.parse_args(argv)
    if any(m.partition("@")[0] == "lm+rs" for m in args.models) and args.readout_ms <= 0:
        ap.error("lm+rs needs --readout-ms > 0 (the capture's read-out time)")
    if args.quick:
        args.frames, args.models = 2, ["bpr", "truth"]
    scene_dir, cfg = start_on_build(args)
    overrides = settings_overrides(args.set)
    base = BPRSettings.from_config({**stage_section(cfg, "refine_bpr"), **overrides})
    todo = registered_frames(scene_dir, args.frames)
    built = built_scene(scene_dir)
    cameras, ply = built.cameras, built.ply
    frames = read_table(scene_dir / "frames.parquet", FRAMES_SCHEMA)
    gt = read_table(Path("results") / "demo" / args.scene / "ground_truth.parquet", GROUND_TRUTH_SCHEMA)
    demo = {**cfg["demo"], "seed": scene_seed(cfg["demo"]["seed"], args.scene)}
    result, rows = {"scene": args.scene, "quick": args.quick, "frames": int(len(todo)), "models": {}, "set": overrides,
                    "gate": {k: built.gate.get(k) for k in ("passed", "mean_holdout_psnr", "gate_psnr")}, "gate_ignored": args.ignore_gate}, []
    notes = [f"Scene {args.scene}: {len(todo)} registered blurry frames, refined from their registered poses; CPU, {args.threads} threads. "
             "Medians over pairs of the per-pair median DIS flow magnitude (covered, textured pixels) against the exact sharp image at the mean / mid "
             "exposure pose (the alignment rule's measure). The trajectory model's target is rendered at its fitted path's mean pose; truth's at the "
             "ground-truth mean exposure pose in the model's frame (the floor set by the 3DGS model and the SfM frame)."]
    tables: dict[str, pd.DataFrame] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for model in args.models:
            s = model_settings(model, base, args.readout_ms, cfg.get("demo", {}).get("exposure_ms"), args.readout_max_ms)  # lm+rs(e): the capture's exposure
            t0 = time.perf_counter()
            if model == "truth":
                refined = truth_poses(todo, blurry_references_in_model(gt, frames, built.sharp_poses, todo))
            else:
                gate = {**built.gate, "passed": True} if args.ignore_gate else built.gate
                refined = refine_scene(args.scene, todo, cameras, ply, gate, built.scene_scale, s, tmp / f"{model}_refined.parquet", num_threads=args.threads)
            seconds = time.perf_counter() - t0
            renders = render_scene(args.scene, refined, todo, cameras, ply, tmp / f"{model}_render", tmp / f"{model}_renders.parquet", num_threads=args.threads)
            tables[model] = scene_alignment(args.scene, gt, frames, todo, refined, renders, cameras, ply, scene_dir / "sfm", demo,
                                            AlignmentSettings(hole_alpha=cfg["score"]["hole_alpha"]), tmp / f"{model}_alignment.parquet")
            per_frame = refined.loc[refined.status != "skipped", "seconds"]
            flagged = refined[refined.status == "flagged"]
            result["models"][model] = {"summary_own_pairs": alignment_summary(tables[model]), "seconds_total": seconds,
                                       "seconds_per_frame_mean": float(per_frame.mean()),
                                       "refined": int((refined.status == "refined").sum()), "flagged": int(len(flagged)),
                                       "flagged_frames": [{"index": int(r["index"]), "flags": str(r["flags"])} for _, r in flagged.iterrows()],
                                       "settings": {"model": "truth"} if model == "truth" else
                                       {k: getattr(s, k) for k in ("model", "iterations", "trajectory_samples", "trajectory_solver", "trajectory_iterations",
                                                                   "trajectory_evaluations", "trajectory_downsample", "trajectory_lr_factor", "trajectory_order",
                                                                   "rolling_shutter_ms", "exposure_ms", "rolling_shutter_range_ms", "rolling_shutter_model")}}
            rows, same_notes = same_pairs_rows(tables, result["models"])
            write_results("refine_models", result, HEADER, rows, notes + same_notes)  # after every model: a long run keeps what it measured


def same_pairs_rows(tables: dict[str, pd.DataFrame], models: dict, references: tuple[str, ...] = ("mean", "mid")) -> tuple[list[str], list[str]]:
    """Table rows (model, reference, pose, ...) of every model so far over the pairs all of them refined (like for
    like), each model's ``summary`` (in ``models``) set to those: the ``references`` the alignment tables hold (the
    demo's mean and mid exposure poses; ``photo`` for real photos, ``analysis.alignment.photo_alignment``). Also
    notes with the count and each model's flagged frames."""
    common = set.intersection(*(set(t["index"]) for t in tables.values()))
    rows = []
    for model, table in tables.items():
        summary = alignment_summary(table[table["index"].isin(common)])
        summary = {ref: summary[ref] for ref in references if ref in summary}
        models[model]["summary"], models[model]["same_pairs"] = summary, len(common)
        if not summary:
            rows.append(f"| {model} | (no pair refined and measured) | | 0 | | | | | |")
        for ref in references:
            for pose in ("initial", "refined"):
                e = summary.get(ref, {}).get(pose)
                if e:
                    rows.append(f"| {model} | {ref} | {pose} | {e['pairs']} | {e['flow_median_px']:.3f} | {e['flow_p90_px']:.3f} | {e['psnr']:.2f} | "
                                f"{e['ssim']:.4f} | {models[model]['seconds_per_frame_mean']:.1f} |")
    notes = [f"Like for like: every row over the same {len(common)} pairs, those every model refined; "
             + "; ".join(f"{m}: {v['refined']} refined, {v['flagged']} flagged"
                         + (" (" + ", ".join(f"frame {f['index']}: {f['flags']}" for f in v["flagged_frames"]) + ")" if v["flagged_frames"] else "")
                         for m, v in models.items()) + "."]
    return rows, notes


HEADER = ["model", "ground truth at", "target at", "pairs", "flow median (px)", "flow p90 (px)", "PSNR (dB)", "SSIM", "s per frame (refinement)"]


if __name__ == "__main__":
    main()
