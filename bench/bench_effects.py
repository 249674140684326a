"""Benchmark: the refinement models on demo scenes built under each real-camera effect of the demo capture
(``demo.rolling_shutter_ms``, ``tone_curve``, ``highlight_gain``, noise and compression) alone and all together.

Each effect's scene is a workflow build of its own (a folder under ``--out``: this clone's Snakefile, a copy of
``--config`` with the effect's ``demo:`` keys, built through ``estimate_pose``, so capture, SfM and 3DGS are
made under the effect); ``plain`` is the build in ``--work`` (this clone, after ``make demo``). On each,
``bench_refine_models`` refines the same ``--frames`` registered blurry frames with every model and scores
them like the alignment rule (flow median against the exact sharp image at the mean exposure pose, over the
pairs every model refined). Models: ``initial`` (the registered pose, no refinement), ``bpr`` (the paper's),
``adam`` (the trajectory model, Adam), ``lm`` (the trajectory model, Levenberg-Marquardt: the default), and on
effects with a rolling shutter ``lm+rs@20`` (``lm`` with ``refine_bpr.rolling_shutter_ms`` set to the capture's
read-out, a quadratic path and 20 evaluations) and ``lm+rse@20`` (the same, the read-out estimated within [0, 40] ms), then ``truth`` (targets at the true pose: the floor). Writes results/bench/effects.{json,md};
each effect's own refine_models.{json,md} stay in its folder.

    python bench/bench_effects.py                          # all effects, 12 frames each (~1 h on 2 cores)
    python bench/bench_effects.py --effects rolling_shutter --frames 40
    python bench/bench_effects.py --quick --work BUILD --config BUILD/config/config.yaml   # plain only, 2 frames
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml
from output import ROOT, build_arguments, out_dir, write_results

import bench_refine_models

# effect -> demo: keys (each off by default in config/config.yaml)
EFFECTS: dict[str, dict] = {
    "plain": {},
    "rolling_shutter": {"rolling_shutter_ms": 20.0},
    "tone_curve": {"tone_curve": "filmic"},
    "clipping": {"highlight_gain": 1.6},
    "noise_compression": {"shot_noise": 0.008, "read_noise": 0.004, "crf": 28},
}
EFFECTS["all"] = {k: v for e in list(EFFECTS.values()) for k, v in e.items()}
RS_MODEL = "lm+rs@20"  # the read-out modelled, a quadratic path, 20 evaluations (docs/method.md, "Rolling shutter")
RSE_MODEL = "lm+rse@20"  # the same with the read-out estimated within [0, 40] ms (refine_bpr.rolling_shutter_range_ms)
TARGETS = ["results/scenes/{scene}/poses_initial.parquet", "results/scenes/{scene}/3dgs/gate.json", "results/demo/{scene}/ground_truth.parquet"]


def effect_workdir(folder: Path, config: dict, demo_keys: dict) -> Path:
    """A workflow folder for one effect: ``config`` with ``demo_keys`` set, the clone's config folder (sheet,
    reviews) and tests/data (the demo's photos) linked, run with this clone's Snakefile."""
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / "config").exists():
        shutil.copytree(ROOT / "config", folder / "config")
    (folder / "tests").mkdir(exist_ok=True)
    if not (folder / "tests" / "data").exists():
        (folder / "tests" / "data").symlink_to(ROOT / "tests" / "data")
    cfg = {**config, "demo": {**config["demo"], **demo_keys}}
    (folder / "config" / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    return folder


def build(folder: Path, scene: str, cores: int) -> None:
    """Build ``folder``'s scene through estimate_pose (and its ground truth); its log in ``folder``/build.log."""
    targets = [t.format(scene=scene) for t in TARGETS]
    cmd = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(folder), "--cores", str(cores), *targets]
    with open(folder / "build.log", "w") as log:
        proc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        raise RuntimeError(f"the {folder.name} build failed (exit {proc.returncode}); see {folder / 'build.log'}")


def main(argv: list[str] | None = None) -> None:
    ap = build_arguments(__doc__, frames=12)
    ap.add_argument("--effects", nargs="+", default=list(EFFECTS), choices=list(EFFECTS))
    ap.add_argument("--out", type=Path, default=None, help="where the effects' builds go (default: results/bench/effects next to the results)")
    ap.add_argument("--quick", action="store_true", help="plain only (the --work build), 2 frames: a check of the script, not a measurement")
    args = ap.parse_args(argv)
    if args.quick:
        args.effects, args.frames = ["plain"], 2
    config = yaml.safe_load(Path(args.config).resolve().read_text())
    work = Path(args.work).resolve()
    builds = (args.out or out_dir() / "effects").resolve()
    results_dir = out_dir().resolve()
    result = {"quick": args.quick, "scene": args.scene, "frames": args.frames, "effects": {}}
    earlier = results_dir / "effects.json"
    if not args.quick and earlier.exists():  # a run over some effects updates theirs and keeps the others' (same frame count)
        old = json.loads(earlier.read_text())
        if old.get("frames") == args.frames and not old.get("quick") and old.get("scene", args.scene) == args.scene:
            result["effects"] = {k: v for k, v in old.get("effects", {}).items() if k in EFFECTS and k not in args.effects and v.get("demo") == EFFECTS[k]}
    here = Path.cwd()
    for effect in args.effects:
        keys = EFFECTS[effect]
        folder = work if effect == "plain" else effect_workdir(builds / effect, config, keys)
        if effect != "plain":
            print(f"building the demo under {effect} ({keys}) in {folder}", flush=True)
            build(folder, args.scene, args.threads)
        models = ["bpr", "adam", "lm"] + ([RS_MODEL, RSE_MODEL] if keys.get("rolling_shutter_ms") else []) + ["truth"]
        if args.quick:
            models = ["lm", "truth"]
        bench_out = folder / "bench" if effect != "plain" else builds / "plain"
        os.environ["GSREALBLUR_BENCH_OUT"] = str(bench_out)
        try:
            bench_refine_models.main(["--work", str(folder), "--config", str(folder / "config" / "config.yaml" if effect != "plain" else Path(args.config).resolve()),
                                      "--scene", args.scene, "--threads", str(args.threads), "--frames", str(args.frames), "--models", *models, "--ignore-gate",
                                      *(["--readout-ms", str(keys["rolling_shutter_ms"])] if keys.get("rolling_shutter_ms") else [])])
        finally:
            os.environ["GSREALBLUR_BENCH_OUT"] = str(results_dir)
            os.chdir(here)
        measured = json.loads((bench_out / "refine_models.json").read_text())
        result["effects"][effect] = {"demo": keys, "refine_models": measured}
        ordered = {k: result["effects"][k] for k in EFFECTS if k in result["effects"]}
        rows = [effect_row(k, v["demo"], v["refine_models"]) for k, v in ordered.items()]
        write_results("effects", {**result, "effects": ordered}, HEADER, rows, NOTES)  # after every effect


def effect_row(effect: str, keys: dict, measured: dict) -> str:
    """One table row: the pairs, then the mean-exposure flow median (px) and s/frame of every model."""
    m = measured["models"]
    first = next(iter(m.values()))
    pairs = first["same_pairs"]
    initial = first["summary"].get("mean", {}).get("initial")
    cells = [f"{initial['flow_median_px']:.3f}" if initial else "no pairs"]
    for name in ("bpr", "adam", "lm", RS_MODEL, RSE_MODEL, "truth"):
        entry = m.get(name) or (m.get("lm+rs") if name == RS_MODEL else None) or {}  # lm+rs: measured before the quadratic path and 20 evaluations
        e = entry.get("summary", {}).get("mean", {}).get("refined")
        if e:
            cells.append(f"{e['flow_median_px']:.3f}" + ("" if name == "truth" else f" ({entry['seconds_per_frame_mean']:.1f} s)"))
        else:
            cells.append("")
    setting = ", ".join(f"{k} {v}" for k, v in keys.items()) or "none"
    gate = measured.get("gate") or {}
    held = f"{gate['mean_holdout_psnr']:.2f}" + ("" if gate.get("passed") else f" (under the {gate['gate_psnr']:g} dB gate)") if gate.get("mean_holdout_psnr") else ""
    return f"| {effect} | {setting} | {held} | {pairs} | " + " | ".join(cells) + " |"


HEADER = ["effect", "demo settings", "3DGS held-out PSNR (dB)", "pairs", "initial (px)", "bpr (px, s/frame)", "trajectory adam", "trajectory lm (default)", "lm + rolling shutter (order 2, 20 evaluations)", "lm + read-out estimated (0-40 ms)", "truth (floor)"]
NOTES = ["Flow median (px) of the target against the exact sharp image at the frame's mean exposure pose (the alignment rule's measure), "
         "median over the same pairs for every model of a row (those all of them refined; each effect's refine_models.md lists flagged frames); "
         "seconds per frame of the refinement, CPU. Each effect's scene is built from scratch under that effect (capture, SfM, 3DGS) and refined "
         "even when its 3DGS falls under the scene gate (the workflow would discard it; its held-out PSNR is in the table)."]


if __name__ == "__main__":
    main()
