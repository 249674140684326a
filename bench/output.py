"""What the benchmarks share: where every one writes (results/bench/<name>.json, the raw result, and
<name>.md, a table; the environment variable GSREALBLUR_BENCH_OUT names another folder), the code they
ran (package version and git commit, in both files), their common arguments, and how they open a built
workflow folder and its scene.

Every bench is a script (``python bench/bench_<name>.py``: its folder is then on ``sys.path``, so
``from output import ...`` needs no path set-up) with a ``main(argv)`` and a ``--quick`` mode that
``tests/test_bench.py`` runs."""

from __future__ import annotations

import argparse
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]


def out_dir() -> Path:
    """Where the benchmarks write: ``$GSREALBLUR_BENCH_OUT``, else results/bench in this clone."""
    return Path(os.environ.get("GSREALBLUR_BENCH_OUT") or ROOT / "results" / "bench")


def write_results(name: str, result: dict, header: list[str], rows: list[str], notes: list[str] = ()) -> Path:
    """Write ``result`` as JSON and a Markdown table (``header`` cells, ``rows`` already formatted as
    ``| a | b |`` lines, then ``notes`` paragraphs); print the table. Both name the code that ran
    (``provenance``: version, commit, uncommitted changes). Returns the JSON path."""
    from gsrealblur.provenance import provenance, provenance_line

    folder = out_dir()
    folder.mkdir(parents=True, exist_ok=True)
    code = provenance(ROOT)
    path = folder / f"{name}.json"
    path.write_text(json.dumps({**result, "provenance": code}, indent=2))
    quick = ["Quick mode (`--quick`): small sizes that check the script, not a measurement."] if result.get("quick") else []
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *rows, "", *notes, *quick, f"Measured with {provenance_line(code)}."]
    (folder / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return path


def build_arguments(description: str | None, frames: int | None = None) -> argparse.ArgumentParser:
    """A parser with the arguments of every benchmark over a built workflow folder: ``--work`` (the folder,
    default this clone), ``--scene`` (demo), ``--config`` (config/config.yaml), ``--threads`` (2) and, with
    ``frames`` given, ``--frames`` (that default; how many registered blurry frames, see ``registered_frames``)."""
    ap = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=ROOT, help="a built workflow folder (results/scenes/SCENE, and results/demo/SCENE for ground truth)")
    ap.add_argument("--scene", default="demo")
    ap.add_argument("--config", type=Path, default=ROOT / "config" / "config.yaml")
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
    if frames is not None:
        ap.add_argument("--frames", type=int, default=frames, help="only this many registered blurry frames, evenly spread (0: all)")
    return ap


def start_on_build(args: argparse.Namespace) -> tuple[Path, dict]:
    """Log at INFO, set torch's threads to ``args.threads`` and ``open_build`` the arguments' folder."""
    from gsrealblur.tensors import set_torch_threads

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    set_torch_threads(args.threads)
    return open_build(args.work, args.config, args.scene)


def open_build(work: Path, config: Path, scene: str) -> tuple[Path, dict]:
    """Change into the built workflow folder ``work`` (the scene's tables name their files relative to it)
    and read ``config`` (resolved first); returns the scene's folder (relative) and the config."""
    import yaml

    config = Path(config).resolve()
    os.chdir(work)
    return Path("results") / "scenes" / scene, yaml.safe_load(config.read_text())


@dataclass
class BuiltScene:
    """What refinement needs of a built scene besides its blurry frames (``bpr.refine.refine_scene``'s inputs)."""

    cameras: pd.DataFrame
    ply: Path
    gate: dict
    sharp_poses: pd.DataFrame
    scene_scale: float


def built_scene(scene_dir: Path) -> BuiltScene:
    """The scene's cameras, 3DGS model and gate, sharp poses and scene scale, as the workflow built them."""
    from gsrealblur.bpr.refine import scene_scale_from_poses
    from gsrealblur.io import CAMERAS_SCHEMA, SHARP_POSES_SCHEMA, read_table

    scene_dir = Path(scene_dir)
    sharp = read_table(scene_dir / "sharp_poses.parquet", SHARP_POSES_SCHEMA)
    return BuiltScene(read_table(scene_dir / "cameras.parquet", CAMERAS_SCHEMA), scene_dir / "3dgs" / "scene.ply",
                      json.loads((scene_dir / "3dgs" / "gate.json").read_text()), sharp, scene_scale_from_poses(sharp))


def registered_frames(scene_dir: Path, count: int = 0):
    """The scene's registered blurry frames (``poses_initial`` rows, by index); ``count`` > 0: that many,
    evenly spread."""
    import numpy as np

    from gsrealblur.io import POSES_INITIAL_SCHEMA, read_table

    poses = read_table(Path(scene_dir) / "poses_initial.parquet", POSES_INITIAL_SCHEMA)
    registered = poses[poses.status == "registered"].sort_values("index")
    if count:
        registered = registered.iloc[np.unique(np.linspace(0, len(registered) - 1, count).round().astype(int))]
    return registered
