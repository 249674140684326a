"""A built dataset's fingerprint, and what changed between two built datasets.

Fingerprint: every file the manifest names (blurry, sharp, mask) carries the SHA-256 of its bytes in the
manifest (``blurry_sha256``, ``sharp_sha256``, ``mask_sha256``); the **dataset digest** is the SHA-256 of the
manifest's rows (every column of ``MANIFEST_SCHEMA``, those hashes included) in a canonical form: the
values as the schema types them (through Arrow, so a missing value is null whatever pandas made of it:
None, NaN or NA), rows sorted by scene, kind, frame and patch, each row a JSON object with sorted keys and
floats written exactly (``repr``; infinities by name). Two datasets with the same digest hold the same rows and the same pixels, whatever
order the Parquet file lists them in. The **config digest** is the SHA-256 of the resolved config the
build ran with (canonical JSON), so a dataset names the settings that made it.

Diff (``gsrealblur dataset-diff A B``): rows added and removed (by scene, kind, frame and patch); pairs whose
files' pixels changed, with the largest absolute difference (8-bit levels) and the PSNR between the two
versions; refined poses that moved (rotation in degrees and the image shift it alone gives, fx x angle,
in pixels; camera-centre shift in scene units); verdicts (kept / rejected) that flipped; and the other
columns that changed. "identical" when the digests agree.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from ..io import MANIFEST_SCHEMA, file_sha256, read_table

FILE_COLUMNS = {"blurry_path": "blurry_sha256", "sharp_path": "sharp_sha256", "mask_path": "mask_sha256"}
ROW_KEY = ["scene", "kind", "frame", "patch"]
POSE = ["qw", "qx", "qy", "qz", "tx", "ty", "tz"]


def _canonical(value):
    """A JSON-ready value that writes a float exactly and the same way every time (a missing value: null)."""
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return None if math.isnan(value) else repr(value) if math.isfinite(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_canonical(v) for v in value]
    if pd.api.types.is_scalar(value) and pd.isna(value):  # pd.NA, NaT
        return None
    return str(value)


def _sorted_positions(manifest: pd.DataFrame) -> np.ndarray:
    """Row positions sorted by scene, kind, frame, patch (pairs first); stable, whatever the index holds."""
    key = manifest[ROW_KEY].reset_index(drop=True).copy()
    key["patch"] = pd.to_numeric(key["patch"], errors="coerce").fillna(-1).astype("int64")
    return key.sort_values(ROW_KEY, kind="stable").index.to_numpy()


def canonical_rows(manifest: pd.DataFrame) -> list[dict]:
    """The manifest's rows in canonical form (module notes): ``MANIFEST_SCHEMA``'s columns typed by the schema,
    sorted; a manifest of an older schema keeps its own columns, typed by Arrow."""
    import pyarrow as pa

    ordered = manifest.iloc[_sorted_positions(manifest)]
    if all(f.name in ordered.columns for f in MANIFEST_SCHEMA):
        table = pa.Table.from_pandas(ordered[MANIFEST_SCHEMA.names], schema=MANIFEST_SCHEMA, preserve_index=False)
    else:
        table = pa.Table.from_pandas(ordered, preserve_index=False)
    return [{c: _canonical(v) for c, v in row.items()} for row in table.to_pylist()]


def dataset_digest(manifest: pd.DataFrame) -> str:
    """``sha256:<hex>`` of the manifest's rows in canonical form (see the module notes)."""
    h = hashlib.sha256()
    for record in canonical_rows(manifest):
        h.update(json.dumps(record, sort_keys=True, separators=(",", ":")).encode())
        h.update(b"\n")
    return "sha256:" + h.hexdigest()


def config_digest(config: dict) -> str:
    """``sha256:<hex>`` of a resolved config (canonical JSON: sorted keys, floats exactly)."""
    def walk(node):
        if isinstance(node, dict):
            return {str(k): walk(v) for k, v in node.items()}
        if isinstance(node, (list, tuple)):
            return [walk(v) for v in node]
        return _canonical(node)

    return "sha256:" + hashlib.sha256(json.dumps(walk(config), sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def hash_files(manifest: pd.DataFrame, root: str | Path) -> pd.DataFrame:
    """``manifest`` with the hash column of each file column filled from the files under ``root`` (null where
    a row names no file)."""
    root = Path(root)
    out = manifest.copy()
    for path_col, hash_col in FILE_COLUMNS.items():
        out[hash_col] = [file_sha256(root / p) if isinstance(p, str) else None for p in out[path_col]]
    return out


# --------------------------------------------------------------------------------------------------
# diff


def dataset_folder(path: str | Path) -> Path:
    """A dataset folder (holding manifest.parquet) given it or a build folder (results/dataset under it)."""
    path = Path(path)
    for candidate in (path, path / "results" / "dataset"):
        if (candidate / "manifest.parquet").exists():
            return candidate
    raise FileNotFoundError(f"{path}: no manifest.parquet here nor in {path / 'results' / 'dataset'}; give a built dataset folder (results/dataset)")


def _read_manifest(folder: Path) -> pd.DataFrame:
    """A dataset's manifest; one packed before the fingerprint (no file hashes) gets them from its files."""
    path = folder / "manifest.parquet"
    if all(c in pq.read_schema(path).names for c in FILE_COLUMNS.values()):
        return read_table(path, MANIFEST_SCHEMA)
    hashed = pd.read_parquet(path)
    for path_col, hash_col in FILE_COLUMNS.items():
        if path_col in hashed.columns:
            hashed[hash_col] = [file_sha256(folder / p) if isinstance(p, str) and (folder / p).exists() else None for p in hashed[path_col]]
    return hashed


def _keyed(manifest: pd.DataFrame) -> pd.DataFrame:
    m = manifest.copy()
    m["patch"] = m["patch"].fillna(-1).astype("int64")
    return m.set_index(ROW_KEY, drop=False).sort_index()


def _image_change(a: Path, b: Path) -> dict:
    from ..io import read_image_uint8

    missing = [str(p) for p in (a, b) if not p.exists()]
    if missing:
        return {"max_abs_diff": None, "psnr": None, "missing": missing}
    x, y = read_image_uint8(a).astype(np.int16), read_image_uint8(b).astype(np.int16)
    if x.shape != y.shape:
        return {"max_abs_diff": None, "psnr": None, "shapes": [list(x.shape), list(y.shape)]}
    diff = np.abs(x - y)
    mse = float(np.mean((diff / 255.0) ** 2))
    return {"max_abs_diff": int(diff.max()), "psnr": float("inf") if mse == 0 else float(10 * np.log10(1.0 / mse))}


def _rotation_deg(qa: np.ndarray, qb: np.ndarray) -> float:
    qa, qb = qa / np.linalg.norm(qa), qb / np.linalg.norm(qb)
    return float(np.degrees(2 * np.arccos(np.clip(abs(float(np.dot(qa, qb))), 0.0, 1.0))))


def _centre(row: pd.Series) -> np.ndarray:
    from ..geometry import camera_center, quat_to_rotmat

    return camera_center(quat_to_rotmat(row[POSE[:4]].to_numpy(dtype=float)), row[POSE[4:]].to_numpy(dtype=float))


def dataset_diff(a: str | Path, b: str | Path) -> dict:
    """What changed from dataset ``a`` to dataset ``b`` (folders, or build folders holding results/dataset)."""
    dir_a, dir_b = dataset_folder(a), dataset_folder(b)
    man_a, man_b = _read_manifest(dir_a), _read_manifest(dir_b)
    digest_a, digest_b = dataset_digest(man_a), dataset_digest(man_b)
    result = {"a": str(dir_a), "b": str(dir_b), "digest_a": digest_a, "digest_b": digest_b, "identical": digest_a == digest_b,
              "rows_a": int(len(man_a)), "rows_b": int(len(man_b)), "added": [], "removed": [], "pixels_changed": [], "poses_moved": [],
              "verdicts_flipped": [], "columns_changed": {}}
    if result["identical"]:
        return result
    ka, kb = _keyed(man_a), _keyed(man_b)
    key_text = lambda k: f"{k[0]}/{k[2]}" + ("" if k[1] == "pair" else f" patch {k[3]}")  # noqa: E731
    result["added"] = [key_text(k) for k in kb.index.difference(ka.index)]
    result["removed"] = [key_text(k) for k in ka.index.difference(kb.index)]
    common = ka.index.intersection(kb.index)
    skip = {*ROW_KEY, *FILE_COLUMNS, *FILE_COLUMNS.values(), *POSE, "kept", "reasons"}  # reported in their own sections
    for k in common:
        ra, rb = ka.loc[k], kb.loc[k]
        name = key_text(k)
        for path_col, hash_col in FILE_COLUMNS.items():
            if ra[hash_col] != rb[hash_col] and isinstance(ra[path_col], str) and isinstance(rb[path_col], str):
                change = _image_change(dir_a / ra[path_col], dir_b / rb[path_col])
                result["pixels_changed"].append({"row": name, "file": path_col.removesuffix("_path"), **change})
        if k[1] == "pair":
            if bool(ra["kept"]) != bool(rb["kept"]):
                result["verdicts_flipped"].append({"row": name, "a": "kept" if ra["kept"] else f"rejected ({ra['reasons']})",
                                                   "b": "kept" if rb["kept"] else f"rejected ({rb['reasons']})"})
            elif (ra["reasons"] or "") != (rb["reasons"] or ""):  # the same verdict for other reasons
                result["columns_changed"]["reasons"] = result["columns_changed"].get("reasons", 0) + 1
            pa_, pb_ = ra[POSE].to_numpy(dtype=float), rb[POSE].to_numpy(dtype=float)
            if np.isfinite(pa_).all() and np.isfinite(pb_).all() and not np.array_equal(pa_, pb_):
                rot = _rotation_deg(pa_[:4], pb_[:4])
                fx = float(rb["fx"]) if pd.notna(rb.get("fx")) else float("nan")
                result["poses_moved"].append({"row": name, "rotation_deg": rot, "rotation_px": fx * np.radians(rot),
                                              "centre_shift": float(np.linalg.norm(_centre(ra) - _centre(rb)))})
            elif np.isfinite(pa_).all() != np.isfinite(pb_).all():  # refined on one side only
                result["poses_moved"].append({"row": name, "rotation_deg": None, "rotation_px": None, "centre_shift": None,
                                              "note": "refined in A only" if np.isfinite(pa_).all() else "refined in B only"})
        for col in ka.columns:
            if col in skip or col not in kb.columns:
                continue
            if json.dumps(_canonical(ra[col])) != json.dumps(_canonical(rb[col])):
                result["columns_changed"][col] = result["columns_changed"].get(col, 0) + 1
    return result


def diff_text(diff: dict, limit: int = 20) -> str:
    """The diff as lines for a terminal (at most ``limit`` rows per section, then a count)."""
    lines = [f"A: {diff['a']} ({diff['rows_a']} rows, {diff['digest_a']})", f"B: {diff['b']} ({diff['rows_b']} rows, {diff['digest_b']})"]
    if diff["identical"]:
        return "\n".join([*lines, "identical"]) + "\n"

    def section(title: str, items: list, fmt) -> None:
        lines.append(f"{title}: {len(items)}")
        lines.extend("  " + fmt(x) for x in items[:limit])
        if len(items) > limit:
            lines.append(f"  ... and {len(items) - limit} more")

    section("rows added", diff["added"], str)
    section("rows removed", diff["removed"], str)
    def pixels(x: dict) -> str:
        if x.get("missing"):
            return f"{x['row']} {x['file']}: file missing: {', '.join(x['missing'])}"
        if x["max_abs_diff"] is None:
            return f"{x['row']} {x['file']}: size {x['shapes'][0]} -> {x['shapes'][1]}"
        return f"{x['row']} {x['file']}: max abs diff {x['max_abs_diff']} levels, PSNR {x['psnr']:.2f} dB"

    section("pixels changed", diff["pixels_changed"], pixels)
    section("poses moved", diff["poses_moved"], lambda x: f"{x['row']}: {x['note']}" if x.get("note") else
            f"{x['row']}: {x['rotation_deg']:.4f} deg ({x['rotation_px']:.3f} px), centre {x['centre_shift']:.3g} scene units")
    section("verdicts flipped", diff["verdicts_flipped"], lambda x: f"{x['row']}: {x['a']} -> {x['b']}")
    changed = diff["columns_changed"]
    lines.append("other columns changed: " + (", ".join(f"{c} ({n} rows)" for c, n in sorted(changed.items())) if changed else "none"))
    return "\n".join(lines) + "\n"
