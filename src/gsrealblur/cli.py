"""`gsrealblur <stage> ...`: run one stage by hand, without Snakemake.

Settings come from a config file (default config/config.yaml), validated like the workflow's.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import yaml


def _load_config(path: str) -> dict:
    from .config import validate_config

    config = yaml.safe_load(Path(path).read_text())
    schema = Path(__file__).resolve().parents[2] / "workflow" / "schemas" / "config.schema.yaml"
    if schema.exists():
        validate_config(config, schema, [path])
    return config


def _check_capture(args: argparse.Namespace) -> int:
    from .capture.check import CheckSettings, check_capture, to_text, write_report

    # the default config file is optional here: the check is also for captures not yet in a project
    config = _load_config(args.config) if Path(args.config).exists() or args.config != "config/config.yaml" else {}
    report = check_capture(args.sharp, args.blurry, CheckSettings.from_config(config.get("check_capture")), scene=args.scene, extract=config.get("extract"))
    sys.stdout.write(to_text(report))
    write_report(report, args.json, args.markdown)
    return 1 if args.strict and report["warnings"] else 0


def _dataset_diff(args: argparse.Namespace) -> int:
    import json
    import math

    from .curate.fingerprint import dataset_diff, diff_text

    try:
        diff = dataset_diff(args.a, args.b)
    except (ValueError, OSError) as exc:  # a manifest that is not one (TableSchemaError), an unreadable file
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(diff_text(diff, args.limit))
    if args.json:  # strict JSON: an infinite PSNR (equal pixels) or a missing number as a string / null
        clean = lambda v: ({k: clean(x) for k, x in v.items()} if isinstance(v, dict) else [clean(x) for x in v] if isinstance(v, list)  # noqa: E731
                           else (None if v != v else str(v)) if isinstance(v, float) and not math.isfinite(v) else v)
        Path(args.json).write_text(json.dumps(clean(diff), indent=2, default=str, allow_nan=False) + "\n")
    return 0 if diff["identical"] else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="gsrealblur", description=__doc__)
    parser.add_argument("--config", default="config/config.yaml", help="config file (default: %(default)s)")
    sub = parser.add_subparsers(dest="stage", required=True)

    p = sub.add_parser("demo-capture", help="render the synthetic demo capture into a folder")
    p.add_argument("out", help="output folder (sharp.mp4, blurry.mp4, ground_truth.parquet)")
    p.add_argument("--seed", type=int, help="override demo.seed")

    p = sub.add_parser("extract", help="extract frames of one scene")
    p.add_argument("--scene", required=True)
    p.add_argument("--sharp", required=True, help="sharp capture: video file or image folder")
    p.add_argument("--blurry", required=True, help="blurry capture: video file or image folder")
    p.add_argument("--out", required=True, help="scene output folder (frames/ and frames.parquet go here)")

    p = sub.add_parser("check-capture", help="report on a scene's two captures in seconds, with warnings, before building",
                       description="Frames, fps, resolution, rotation, codec/bit depth and sharpness of each capture, and the "
                       "brightness and colour ratio between them; warns (saying what to do) about mismatched resolution or "
                       "orientation, exposure or white-balance differences, a sharp pass that is not sharp, stabilisation "
                       "cropping, HDR video, and a sharp pass that cannot give a model (too few frames, too little overlap or parallax). Settings: config section check_capture (defaults without a config file).")
    p.add_argument("sharp", help="sharp (gimbal) capture: video file or image folder")
    p.add_argument("blurry", help="blurry (handheld) capture: video file or image folder")
    p.add_argument("--scene", help="scene name for the report's title")
    p.add_argument("--json", help="also write the report as JSON here")
    p.add_argument("--markdown", help="also write the report as Markdown here")
    p.add_argument("--strict", action="store_true", help="exit with status 1 when there are warnings")

    p = sub.add_parser("review", help="serve the review page of one scene on 127.0.0.1")
    p.add_argument("scene")
    p.add_argument("--port", type=int, help="override review.port (0 picks a free port)")
    p.add_argument("--results", default="results", help="results folder (default: %(default)s)")
    p.add_argument("--reviews", default="config/reviews", help="decisions folder (default: %(default)s)")

    p = sub.add_parser("build-native", help="compile the native CPU kernels now (the rasterizer's compositing, the demo's ray caster; make install does this once)")

    p = sub.add_parser("dataset-diff", help="what changed between two built datasets (exit status 0: identical, 1: different)",
                       description="Compare two built datasets (their results/dataset folders, or the build folders holding them): "
                       "rows added and removed, pairs whose pixels changed (max abs difference, PSNR between versions), refined poses "
                       "that moved (degrees, pixels), verdicts that flipped, other columns that changed; 'identical' when the dataset "
                       "digests agree.")
    p.add_argument("a", help="the first dataset folder (or build folder)")
    p.add_argument("b", help="the second dataset folder (or build folder)")
    p.add_argument("--json", help="also write the differences as JSON here")
    p.add_argument("--limit", type=int, default=20, help="rows listed per section (default: %(default)s)")

    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from .capture.frames import CaptureError
    from .config import ConfigError

    try:
        if args.stage == "check-capture":
            return _check_capture(args)
        if args.stage == "dataset-diff":
            return _dataset_diff(args)
        config = _load_config(args.config)
        if args.stage == "demo-capture":
            from .capture.demo import DemoSettings, make_demo_capture

            settings = dict(config["demo"])
            if args.seed is not None:
                settings["seed"] = args.seed
            make_demo_capture(args.out, DemoSettings.from_config(settings))
        elif args.stage == "extract":
            from .capture.frames import ExtractSettings, extract_scene

            out = Path(args.out)
            extract_scene(args.scene, args.sharp, args.blurry, out / "frames", out / "frames.parquet", ExtractSettings.from_config(config["extract"]))
        elif args.stage == "review":
            from .curate.review import serve

            serve(args.scene, args.results, args.reviews, config["review"]["port"] if args.port is None else args.port)
        elif args.stage == "build-native":
            from .kernels import main as build_native

            return build_native()
    except (CaptureError, ConfigError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
