"""Benchmark: the refinement models on real photographs blurred in image space, scored against the real photo.

The scene is the Lund street of tests/data/lund/images (19 phone photos, 800x600, BSD-2-Clause). The sharp pass
is the photos themselves (the first ``--photos``); the blurry pass is every ``--every``-th photo convolved in linear light with a smooth
random motion kernel of ``--min-px``..``--max-px`` (full-resolution pixels) centred on its centroid, with the
demo's noise (``gsrealblur.capture.image_blur``), so each blurry frame's truth is its own photo, and the blur is
no refinement model's forward model (no parallax, no camera path). The workflow builds the scene in its own
folder (``--out``, default results/bench/real_blur: extract with ``--downscale``, SfM, 3DGS with the gate off,
estimate_pose); then every registered blurry frame is refined from its registered pose by each ``--models``
entry (``bench_refine_models`` names: bpr, lm, adam, ...), its target rendered, and the target (and the render
at the registered pose, ``initial``) compared with the frame's photo, downscaled as extract does and undistorted
as the blurry frame was (``analysis.alignment.photo_alignment``: DIS flow median over covered, textured pixels,
PSNR). Like for like: every row over the pairs every model refined. Writes results/bench/real_blur.{json,md}.

    python bench/bench_real_blur.py                       # 10 blurry photos, bpr and lm (~15 min on 2 cores)
    python bench/bench_real_blur.py --models bpr lm adam@12 --every 1
    python bench/bench_real_blur.py --quick                # 6 photos, 2 blurred, 20 3DGS steps: a check of the script
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import yaml
from output import ROOT, build_arguments, out_dir, write_results

import bench_refine_models

PHOTOS = ROOT / "tests" / "data" / "lund" / "images"
SCENE = "lund"


def make_capture(folder: Path, photos: int, every: int, min_px: float, max_px: float, seed: int) -> dict[str, float]:
    """``folder``/sharp: the first ``photos`` Lund photos (links); ``folder``/blurry: every ``every``-th of them
    blurred (``image_blur``), named as its photo (PNG); returns {photo name: blur length px}."""
    from gsrealblur.capture.image_blur import blur_photo, motion_kernel

    rng = np.random.default_rng(seed)
    out, sharp = folder / "blurry", folder / "sharp"
    for d in (out, sharp):
        shutil.rmtree(d, ignore_errors=True)
        d.mkdir(parents=True)
    chosen = sorted(PHOTOS.glob("*.jpg"))[:photos]
    for photo in chosen:
        (sharp / photo.name).symlink_to(photo)
    lengths = {}
    for photo in chosen[::every]:
        rgb = cv2.cvtColor(cv2.imread(str(photo)), cv2.COLOR_BGR2RGB)
        length = float(rng.uniform(min_px, max_px))
        blurry = blur_photo(rgb, motion_kernel(length, rng), rng)
        cv2.imwrite(str(out / f"{photo.stem}.png"), cv2.cvtColor(blurry, cv2.COLOR_RGB2BGR))
        lengths[photo.name] = length
    return lengths


def workdir(folder: Path, config: dict, downscale: float, steps: int, quick: bool = False) -> Path:
    """A workflow folder for the scene: ``config`` with the extract downscale, 3DGS steps and the gate off, a
    one-scene sheet (the photos as the sharp pass, ``blurry`` as the blurry one)."""
    shutil.copytree(ROOT / "config", folder / "config", dirs_exist_ok=True)
    (folder / "tests").mkdir(exist_ok=True)
    if not (folder / "tests" / "data").exists():
        (folder / "tests" / "data").symlink_to(ROOT / "tests" / "data")
    cfg = json.loads(json.dumps(config))
    cfg["extract"]["downscale"] = downscale
    cfg["reconstruct"]["matching"] = "sequential"  # the photos are a walk (tests/test_sfm.py reconstructs them so)
    cfg["train_3dgs"].update(max_steps=steps, gate_psnr=0.0)
    if quick:  # a check of the script: a few refinement steps, no densification
        cfg["refine_bpr"].update(iterations=3, trajectory_evaluations=2)
        cfg["train_3dgs"].update(eval_every=steps, checkpoint_every=steps)
        cfg["train_3dgs"]["densify"].update(refine_start=steps, refine_stop=steps)
    (folder / "config" / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    (folder / "config" / "scenes.tsv").write_text(f"scene\tsharp\tblurry\tnotes\n{SCENE}\tsharp\tblurry\treal photos, image-space blur\n")
    return folder


def build(folder: Path, cores: int) -> None:
    targets = [f"results/scenes/{SCENE}/poses_initial.parquet", f"results/scenes/{SCENE}/3dgs/gate.json"]
    cmd = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(folder), "--cores", str(cores), *targets]
    with open(folder / "build.log", "w") as log:
        if subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT).returncode != 0:
            raise RuntimeError(f"the {SCENE} build failed; see {folder / 'build.log'}")


def photos_of(frames, downscale: float) -> dict[int, np.ndarray]:
    """Blurry frame index -> its sharp photo (float sRGB, downscaled as extract does)."""
    from gsrealblur.capture.frames import downscale_image

    out = {}
    for _, fr in frames[frames.role == "blurry"].iterrows():
        photo = PHOTOS / f"{Path(fr.source_name).stem}.jpg"
        rgb = cv2.cvtColor(cv2.imread(str(photo)), cv2.COLOR_BGR2RGB)
        out[int(fr["index"])] = downscale_image(rgb, downscale).astype(np.float32) / 255.0
    return out


def main(argv: list[str] | None = None) -> None:
    ap = build_arguments(__doc__)
    ap.add_argument("--models", nargs="+", default=["bpr", "lm"], type=bench_refine_models.model_name)
    ap.add_argument("--photos", type=int, default=19, help="the first this many Lund photos are the sharp pass")
    ap.add_argument("--every", type=int, default=2, help="blur every n-th photo (the blurry pass)")
    ap.add_argument("--min-px", type=float, default=6.0, help="shortest blur, full-resolution pixels")
    ap.add_argument("--max-px", type=float, default=24.0, help="longest blur, full-resolution pixels")
    ap.add_argument("--downscale", type=float, default=1.0, help="extract.downscale (the photos are 800x600; at 2, SfM registers half of them)")
    ap.add_argument("--steps", type=int, default=3000, help="train_3dgs.max_steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="the scene's workflow folder (default results/bench/real_blur)")
    ap.add_argument("--quick", action="store_true", help="6 photos, 2 blurred, 20 3DGS steps, 3 BPR iterations: a check of the script")
    args = ap.parse_args(argv)
    if args.quick:
        args.photos, args.steps, args.every, args.models = 6, 20, 3, ["bpr"]
    from gsrealblur.analysis.alignment import AlignmentSettings, photo_alignment
    from gsrealblur.bpr.refine import refine_scene
    from gsrealblur.bpr.render import render_scene
    from gsrealblur.bpr.settings import BPRSettings
    from gsrealblur.config import stage_section
    from gsrealblur.io import FRAMES_SCHEMA, read_table
    from output import built_scene, registered_frames, start_on_build

    config = yaml.safe_load(Path(args.config).resolve().read_text())
    folder = (args.out or out_dir() / "real_blur").resolve()
    folder.mkdir(parents=True, exist_ok=True)
    lengths = make_capture(folder, args.photos, args.every, args.min_px, args.max_px, args.seed)
    workdir(folder, config, args.downscale, args.steps, args.quick)
    print(f"building {SCENE} ({len(lengths)} blurry photos) in {folder}", flush=True)
    build(folder, args.threads)
    args.work, args.scene, args.config = folder, SCENE, folder / "config" / "config.yaml"
    scene_dir, cfg = start_on_build(args)
    base = BPRSettings.from_config(stage_section(cfg, "refine_bpr"))
    todo = registered_frames(scene_dir)
    built = built_scene(scene_dir)
    frames = read_table(scene_dir / "frames.parquet", FRAMES_SCHEMA)
    photos = photos_of(frames, args.downscale)
    result = {"scene": SCENE, "quick": args.quick, "blurry_photos": len(lengths), "registered": int(len(todo)), "blur_px": lengths,
              "downscale": args.downscale, "steps": args.steps, "gate": {k: built.gate.get(k) for k in ("mean_holdout_psnr",)}, "models": {}}
    tables = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for model in args.models:
            s = bench_refine_models.model_settings(model, base)
            t0 = time.perf_counter()
            refined = refine_scene(SCENE, todo, built.cameras, built.ply, {**built.gate, "passed": True}, built.scene_scale, s, tmp / f"{model}.parquet",
                                   num_threads=args.threads)
            seconds = time.perf_counter() - t0
            renders = render_scene(SCENE, refined, todo, built.cameras, built.ply, tmp / f"{model}_render", tmp / f"{model}_renders.parquet", num_threads=args.threads)
            tables[model] = photo_alignment(SCENE, photos, todo, refined, renders, built.cameras, built.ply, scene_dir / "sfm",
                                            AlignmentSettings(hole_alpha=cfg["score"]["hole_alpha"]), tmp / f"{model}_alignment.parquet")
            flagged = refined[refined.status == "flagged"]
            result["models"][model] = {"refined": int((refined.status == "refined").sum()), "flagged": int(len(flagged)),
                                       "flagged_frames": [{"index": int(r["index"]), "flags": str(r["flags"])} for _, r in flagged.iterrows()],
                                       "seconds_per_frame_mean": float(refined.loc[refined.status != "skipped", "seconds"].mean()), "seconds_total": seconds,
                                       "unchanged": int(((refined.status == "refined") & (refined.delta_rotation_deg < 1e-4) & (refined.delta_translation < 1e-6)).sum())}
            rows, _ = bench_refine_models.same_pairs_rows(tables, result["models"], references=("photo",))
            same_pairs = result["models"][model]["same_pairs"]
            notes = [f"Scene {SCENE}: {len(lengths)} Lund photos blurred in image space ({args.min_px:g}-{args.max_px:g} px at 800x600, kernels centred on "
                     f"their centroid), extracted at 1/{args.downscale:g}; {len(todo)} registered; 3DGS {args.steps} steps, held-out PSNR "
                     f"{built.gate.get('mean_holdout_psnr', float('nan')):.2f} dB; CPU, {args.threads} threads. Flow median (px) of the target "
                     "against the frame's own sharp photo (undistorted like the frame), PSNR / SSIM over covered pixels.",
                     f"Like for like: every row over the same {same_pairs} pairs; "
                     + "; ".join(f"{m}: {v['refined']} refined ({v['unchanged']} left at the registered pose), {v['flagged']} flagged" for m, v in result["models"].items()) + "."]
            write_results("real_blur", result, HEADER, rows, notes)


HEADER = ["model", "ground truth at", "target at", "pairs", "flow median (px)", "flow p90 (px)", "PSNR (dB)", "SSIM", "s per frame (refinement)"]


if __name__ == "__main__":
    main()
