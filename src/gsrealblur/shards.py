"""Frame shards: one scene's per-frame stages split into N independent jobs, merged before filter.

A shard is named ``"<k>of<n>"`` (1-based, e.g. ``"2of3"``) and holds the blurry frames whose frame
``index`` satisfies ``index % n == k - 1``: round-robin, so every shard samples the whole video and the
shards take about equally long even when one part of the capture is harder than another. Each frame's
work (registration, BPR, render, score) depends only on that frame and the fixed scene model, so a
merged table is the same for any number of shards.

The scene-level registration check (``check_registered_share``) lives here too: a shard sees only part of
the scene, so the merge runs it, and ``sfm.register`` runs it when a scene is not sharded (torch-free).
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pyarrow as pa

log = logging.getLogger(__name__)

DEFAULT_MIN_REGISTERED_SHARE = 0.3  # estimate_pose.min_registered_share when the config leaves it out


class RegistrationError(RuntimeError):
    """Too few blurry frames of a scene registered; the message names the scene."""


def check_registered_share(scene: str, table: pd.DataFrame, min_registered_share: float) -> None:
    """Raise RegistrationError when fewer than ``min_registered_share`` of the scene's blurry frames
    (rows of a poses_initial table) registered; the message gives the most common reasons."""
    n_ok = int((table.status == "registered").sum())
    share = n_ok / max(1, len(table))
    if share < min_registered_share:
        reasons = table.loc[table.status != "registered", "reason"].value_counts().head(3)
        raise RegistrationError(
            f"scene '{scene}': only {n_ok}/{len(table)} blurry frames registered ({100 * share:.0f}% < "
            f"estimate_pose.min_registered_share = {100 * min_registered_share:.0f}%); most common reasons: "
            + "; ".join(f"{r} ({n})" for r, n in reasons.items())
            + ". Check that both videos show the same scene and that the handheld path stays inside the gimbal path"
        )


SHARD_NAME = re.compile(r"^(?P<k>[1-9][0-9]*)of(?P<n>[1-9][0-9]*)$")
MAX_SHARDS = 999


class ShardError(ValueError):
    """A shard name or a set of shard tables that does not fit together; the message names the shard."""


@dataclass(frozen=True)
class Shard:
    k: int  # 1-based shard number
    n: int  # number of shards of the scene

    def __post_init__(self) -> None:
        if not (1 <= self.n <= MAX_SHARDS and 1 <= self.k <= self.n):
            raise ShardError(f"shard {self.k}of{self.n}: k must be 1..n and n 1..{MAX_SHARDS}")

    @property
    def name(self) -> str:
        return f"{self.k}of{self.n}"

    @classmethod
    def parse(cls, name: str) -> "Shard":
        match = SHARD_NAME.match(str(name))
        if match is None:
            raise ShardError(f"shard name {name!r} is not of the form '<k>of<n>' (e.g. '2of3')")
        return cls(int(match["k"]), int(match["n"]))

    def holds(self, index) -> bool | pd.Series:
        """Whether frame ``index`` (an int or a Series of them) belongs to this shard."""
        return index % self.n == self.k - 1

    def select(self, table: pd.DataFrame, column: str = "index") -> pd.DataFrame:
        """The rows of ``table`` whose ``column`` (frame index) belongs to this shard, order kept."""
        return table[self.holds(table[column].astype("int64"))]


def shard_names(n: int) -> list[str]:
    """``["1ofN", ..., "NofN"]``."""
    if not (isinstance(n, int) and 1 <= n <= MAX_SHARDS):
        raise ShardError(f"the number of frame shards must be an integer 1..{MAX_SHARDS}, got {n!r}")
    return [Shard(k, n).name for k in range(1, n + 1)]


def merge_shard_tables(tables: dict[str, pd.DataFrame], schema: pa.Schema, what: str, column: str = "index") -> pd.DataFrame:
    """One scene's shard tables (by shard name) -> one table sorted by ``column``.

    Checks that the shard names form a complete set 1..n of one n, that every row sits in the shard its
    frame index belongs to and that no frame appears twice; ``what`` names the table in the errors."""
    shards = sorted((Shard.parse(name) for name in tables), key=lambda s: s.k)
    counts = {s.n for s in shards}
    if len(counts) != 1 or [s.k for s in shards] != list(range(1, shards[0].n + 1)):
        raise ShardError(f"{what}: shards {sorted(tables)} are not a complete set 1of<n>..<n>of<n>")
    parts = []
    for shard in shards:
        table = tables[shard.name]
        wrong = table.loc[~shard.holds(table[column].astype("int64")), column].tolist()
        if wrong:
            raise ShardError(f"{what}: shard {shard.name} holds frames {wrong[:5]} of other shards; rerun that shard")
        parts.append(table)
    nonempty = [p for p in parts if len(p)]
    merged = pd.concat(nonempty, ignore_index=True) if nonempty else parts[0].iloc[0:0]
    dup = merged.loc[merged[column].duplicated(), column].tolist()
    if dup:
        raise ShardError(f"{what}: frames {dup[:5]} appear in more than one shard")
    return merged.sort_values(column, kind="stable").reset_index(drop=True)[schema.names]


def _table_schemas() -> dict[str, pa.Schema]:
    """The shard tables' schemas, from torch-free modules (a merge job should not pay for importing torch)."""
    from .io import POSES_INITIAL_SCHEMA, POSES_REFINED_SCHEMA, RENDERS_SCHEMA, SCORES_SCHEMA

    return {"poses_initial": POSES_INITIAL_SCHEMA, "poses_refined": POSES_REFINED_SCHEMA, "renders": RENDERS_SCHEMA, "scores": SCORES_SCHEMA}


def merge_scene_shards(scene: str, table: str, shard_paths: list[str | Path], out_path: str | Path, min_registered_share: float | None = None) -> pd.DataFrame:
    """Rule merge_shards: ``results/scenes/<scene>/shards/<k>of<n>/<table>.parquet`` -> ``out_path``.

    For ``poses_initial`` the merged table must also pass the scene's ``estimate_pose.min_registered_share``
    (``min_registered_share``), checked here because a shard sees only part of the scene."""
    from .io import read_table, write_table

    schemas = _table_schemas()
    if table not in schemas:
        raise ShardError(f"no shard merge for table {table!r}; one of {', '.join(schemas)}")
    schema = schemas[table]
    tables = {Path(p).parent.name: read_table(p, schema) for p in shard_paths}
    merged = merge_shard_tables(tables, schema, f"scene '{scene}' {table}")
    if table == "poses_initial" and min_registered_share is not None:
        check_registered_share(scene, merged, min_registered_share)
    merged = write_table(merged, out_path, schema)
    log.info("scene %s: %s merged from %d shards (%d rows)", scene, table, len(tables), len(merged))
    return merged
