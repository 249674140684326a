"""Where every benchmark writes: results/bench/<name>.json (the raw result) and <name>.md (a table)."""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = ROOT / "results" / "bench"


def write_results(name: str, result: dict, header: list[str], rows: list[str], notes: list[str] = ()) -> Path:
    """Write ``result`` as JSON and a Markdown table (``header`` cells, ``rows`` already formatted as
    ``| a | b |`` lines, then ``notes`` paragraphs); print the table. Returns the JSON path."""
    OUT_DIR.mkdir(parents=True, exist_ok=True)
    path = OUT_DIR / f"{name}.json"
    path.write_text(json.dumps(result, indent=2))
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *rows]
    if notes:
        lines += ["", *notes]
    (OUT_DIR / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return path


def build_arguments(description: str | None) -> argparse.ArgumentParser:
    """A parser with the arguments of every benchmark over a built workflow folder: ``--work`` (the folder,
    default this clone), ``--scene`` (demo), ``--config`` (config/config.yaml) and ``--threads`` (2)."""
    ap = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=ROOT, help="a built workflow folder (results/scenes/SCENE, and results/demo/SCENE for ground truth)")
    ap.add_argument("--scene", default="demo")
    ap.add_argument("--config", type=Path, default=ROOT / "config" / "config.yaml")
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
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


def stage_settings(cfg: dict, section: str) -> dict:
    """A config section without the job-only keys (``num_threads``), as a stage's settings dataclass takes it."""
    return {k: v for k, v in cfg[section].items() if k != "num_threads"}
