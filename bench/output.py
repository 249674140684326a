"""Where every benchmark writes: results/bench/<name>.json (the raw result) and <name>.md (a table)."""

from __future__ import annotations

import json
import os
from pathlib import Path

OUT_DIR = Path(__file__).resolve().parents[1] / "results" / "bench"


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
