"""Per-frame resume of a BPR scene: refined rows saved after every frame with a digest of what they depend
on; a killed run started again with the same inputs and settings skips the frames already done."""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ..io import POSE_COLUMNS, POSES_REFINED_SCHEMA, atomic_path, file_sha256
from .settings import BPRSettings

log = logging.getLogger(__name__)


def progress_digest(poses_initial: pd.DataFrame, cameras: pd.DataFrame, ply: str | Path, gate: dict, scene_scale: float, settings: BPRSettings,
                    ran_on: str = "") -> str:
    """What the refined rows depend on: settings, scene scale, gate, the initial poses, the cameras (intrinsics
    and size), the blurry frames' bytes (``undistorted_path`` of the registered frames), the model file and
    the device and rasterizer that ran (``ran_on``): a CPU run's progress is not resumed on a GPU."""
    h = hashlib.sha256(json.dumps({"settings": asdict(settings), "scale": scene_scale, "gate": bool(gate.get("passed")), "ran_on": ran_on},
                                  sort_keys=True).encode())
    poses = poses_initial.sort_values("index")
    h.update(pd.util.hash_pandas_object(poses[["index", "status", *POSE_COLUMNS]].fillna(0), index=False).values.tobytes())
    exact = lambda v: v.tolist() if hasattr(v, "tolist") else str(v)  # noqa: E731  arrays (camera parameters) to every digit
    h.update(json.dumps(cameras.reset_index(drop=True).to_dict(orient="records"), sort_keys=True, default=exact).encode())
    if "undistorted_path" in poses.columns:
        for path in poses.loc[poses.status == "registered", "undistorted_path"]:
            h.update(file_sha256(path).encode() if isinstance(path, str) and path and Path(path).exists() else b"missing")
    if gate.get("passed"):
        h.update(file_sha256(ply).encode())
    return h.hexdigest()[:16]


def load_progress(path: Path | None, digest: str) -> dict[int, dict]:
    if path is None or not path.exists():
        return {}
    try:
        table = pq.read_table(path)
    except Exception as exc:  # a torn progress file: start over
        log.warning("ignoring unreadable BPR progress file %s (%s)", path, exc)
        return {}
    if (table.schema.metadata or {}).get(b"digest", b"").decode() != digest:
        log.info("BPR progress %s was written for other inputs or settings; starting over", path)
        return {}
    return {int(r["index"]): r for r in table.to_pylist()}


def save_progress(path: Path, rows: list[dict], digest: str) -> None:
    table = pa.Table.from_pylist(rows, schema=POSES_REFINED_SCHEMA).replace_schema_metadata({"digest": digest})
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)
