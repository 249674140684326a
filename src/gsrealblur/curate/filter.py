"""Rule ``filter``: keep or reject every blurry frame of a scene with all the reasons that apply, apply
the manual review decisions, and cut the kept pairs into patches.

Reasons (``reasons`` column, space-separated; docs/troubleshooting.md explains each):
``not_registered`` (estimate_pose could not place the frame), ``scene_gate_failed`` (3DGS held-out PSNR
under the gate), ``pose_flagged`` (BPR flagged the frame: NaN, divergence, low coverage), ``low_quality``
(render quality score past its threshold), ``holes`` (too much of the render uncovered),
``extrapolated`` (camera too far from every training camera), ``kernel_off_centre`` (residual blur-kernel
centroid offset: misaligned), ``lowfreq_mismatch`` (render and blurry frame disagree at low frequencies),
``flow_misaligned`` (score's ``flow_lowfreq_px``, the optical flow between the low-passed render and blurry
frame, over ``max_flow_px``: misaligned by that many pixels; a pair whose flow could not be measured, NaN,
is not rejected by it), ``rejected_in_review`` (a person rejected it). A review ``accept`` keeps a pair whose only reasons are
score/indicator gates (it cannot bring back a frame without a render).
"""

from __future__ import annotations

import csv
import logging
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ..io import PAIRS_SCHEMA, PATCHES_SCHEMA, read_image, write_table

log = logging.getLogger(__name__)

HARD_REASONS = ("not_registered", "scene_gate_failed", "pose_flagged")  # no usable render: review cannot override
REVIEW_COLUMNS = ("name", "decision", "note", "time")
DECISIONS = ("accept", "reject")
# score.hole_alpha's default, its one setting: render pixels whose coverage alpha is below it are holes, in score's
# hole_share of a pair and in filter's hole share of a patch (here, torch-free, so that review imports no torch).
HOLE_ALPHA = 0.5


@dataclass(frozen=True)
class PatchSettings:
    size: int = 128
    stride: int = 96
    max_hole_share: float = 0.0


@dataclass(frozen=True)
class FilterSettings:
    """Config key ``filter``. Thresholds that are ``None`` switch that gate off."""

    scene_gate: bool = True
    musiq_min: float | None = 63.0  # the paper's image gate
    piqe_max: float | None = 60.0  # the weights-free fallback's gate (PIQE: lower is better; > 50 is "poor"; demo-calibrated)
    max_hole_share: float | None = 0.03
    max_camera_distance: float | None = 7.0
    max_centroid_offset_px: float | None = 2.0
    min_lowfreq_psnr: float | None = None
    max_flow_px: float | None = None  # score's flow_lowfreq_px (px); off by default (docs/method.md)
    patches: PatchSettings = field(default_factory=PatchSettings)

    @classmethod
    def from_config(cls, cfg: dict) -> "FilterSettings":
        from ..config import settings_from_config

        cfg = dict(cfg)
        patches = PatchSettings(**cfg.pop("patches", {}))
        return settings_from_config(cls, cfg, "filter", patches=patches)


class ReviewFileError(ValueError):
    pass


def read_reviews(path: str | Path | None) -> pd.DataFrame:
    """Decisions from ``config/reviews/<scene>.tsv`` (columns name, decision, note, time; the last row
    for a name wins). A missing file means no decisions; a malformed one raises naming the file and line."""
    empty = pd.DataFrame(columns=list(REVIEW_COLUMNS))
    if path is None or not Path(path).exists():
        return empty
    path = Path(path)
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh, delimiter="\t")
        if reader.fieldnames is None:
            return empty
        missing = {"name", "decision"} - set(reader.fieldnames)
        if missing:
            raise ReviewFileError(f"{path}: header lacks {sorted(missing)}; expected tab-separated columns {', '.join(REVIEW_COLUMNS)}")
        rows = []
        for line, row in enumerate(reader, start=2):
            if row.get("decision") not in DECISIONS:
                raise ReviewFileError(f"{path} line {line}: decision {row.get('decision')!r} is not one of {', '.join(DECISIONS)}; fix or delete the line")
            rows.append({k: (row.get(k) or "") for k in REVIEW_COLUMNS})
    table = pd.DataFrame(rows, columns=list(REVIEW_COLUMNS))
    return table.drop_duplicates("name", keep="last").reset_index(drop=True)


def automatic_reasons(refined_row: pd.Series, score_row: pd.Series | None, gate_passed: bool, s: FilterSettings) -> list[str]:
    reasons = []
    if refined_row["status"] == "skipped" and "not_registered" in str(refined_row["flags"]).split():
        reasons.append("not_registered")
    if s.scene_gate and not gate_passed:
        reasons.append("scene_gate_failed")
    if refined_row["status"] == "flagged":
        reasons.append("pose_flagged")
    if score_row is None:
        if not reasons:
            reasons.append("not_registered" if refined_row["status"] == "skipped" else "pose_flagged")
        return reasons
    q, scorer = score_row["quality"], score_row["quality_scorer"]
    if (scorer == "musiq" and s.musiq_min is not None and not q >= s.musiq_min) or (scorer == "piqe" and s.piqe_max is not None and not q <= s.piqe_max):
        reasons.append("low_quality")
    if s.max_hole_share is not None and not score_row["hole_share"] <= s.max_hole_share:
        reasons.append("holes")
    if s.max_camera_distance is not None and not score_row["camera_distance"] <= s.max_camera_distance:
        reasons.append("extrapolated")
    if s.max_centroid_offset_px is not None and not score_row["centroid_offset_px"] <= s.max_centroid_offset_px:
        reasons.append("kernel_off_centre")
    if s.min_lowfreq_psnr is not None and not score_row["lowfreq_psnr"] >= s.min_lowfreq_psnr:
        reasons.append("lowfreq_mismatch")
    if s.max_flow_px is not None and score_row["flow_lowfreq_px"] > s.max_flow_px:
        reasons.append("flow_misaligned")
    return reasons


def patch_boxes(width: int, height: int, size: int, stride: int) -> list[tuple[int, int, int, int]]:
    """Grid of (x, y, w, h) boxes covering the image, the last row/column flush with the border; an image
    smaller than ``size`` gives one box of the whole image."""
    def starts(n):
        if n <= size:
            return [0]
        s = list(range(0, n - size + 1, stride))
        return s if s[-1] == n - size else s + [n - size]

    w, h = min(size, width), min(size, height)
    return [(x, y, w, h) for y in starts(height) for x in starts(width)]


def filter_scene(scene: str, refined: pd.DataFrame, scores: pd.DataFrame, renders: pd.DataFrame, gate: dict, reviews: pd.DataFrame,
                 settings: FilterSettings, pairs_path, patches_path, hole_alpha: float = HOLE_ALPHA) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``hole_alpha``: ``score.hole_alpha``, the threshold of score's ``hole_share``, applied to the patches."""
    gate_passed = bool(gate.get("passed", False))
    by_index = scores.set_index("index") if len(scores) else None
    decisions = {r.name: r for r in reviews.itertuples(index=False)}
    unknown = sorted(set(decisions) - set(refined["name"]))
    if unknown:
        log.warning("scene %s: review decisions for unknown frames ignored: %s", scene, ", ".join(unknown[:10]))
    pairs = []
    for _, r in refined.sort_values("index").iterrows():
        score = by_index.loc[r["index"]] if by_index is not None and r["index"] in by_index.index else None
        reasons = automatic_reasons(r, score, gate_passed, settings)
        d = decisions.get(r["name"])
        decision, note = (d.decision, d.note) if d is not None else ("", "")
        if decision == "reject":
            kept = False
        elif decision == "accept":
            kept = not any(x in HARD_REASONS for x in reasons)
        else:
            kept = not reasons
        pairs.append({"scene": scene, "index": int(r["index"]), "name": r["name"], "kept": kept,
                      "reasons": " ".join(reasons + (["rejected_in_review"] if decision == "reject" else [])), "review": decision, "review_note": note})
    pairs = write_table(pd.DataFrame(pairs, columns=PAIRS_SCHEMA.names), pairs_path, PAIRS_SCHEMA)

    alpha_paths = dict(zip(renders["index"], renders["alpha_path"]))
    patches = []
    p = settings.patches
    for pair in pairs[pairs.kept].itertuples(index=False):
        alpha = read_image(alpha_paths[pair.index])[..., 0]
        holes = alpha < hole_alpha
        for k, (x, y, w, h) in enumerate(patch_boxes(alpha.shape[1], alpha.shape[0], p.size, p.stride)):
            share = float(holes[y : y + h, x : x + w].mean())
            ok = share <= p.max_hole_share
            patches.append({"scene": scene, "index": pair.index, "name": pair.name, "patch": k, "x": x, "y": y, "width": w, "height": h,
                            "hole_share": share, "kept": ok, "reason": "" if ok else "holes"})
    patches = write_table(pd.DataFrame(patches, columns=PATCHES_SCHEMA.names), patches_path, PATCHES_SCHEMA)
    counts = count_reasons(pairs)
    log.info("scene %s: %d of %d pairs kept; rejected by reason: %s; %d patches kept of %d", scene, int(pairs.kept.sum()), len(pairs),
             ", ".join(f"{k} {v}" for k, v in counts.items()) or "none", int(patches.kept.sum()) if len(patches) else 0, len(patches))
    return pairs, patches


def count_reasons(pairs: pd.DataFrame) -> dict[str, int]:
    """Rejected pairs per reason (a pair with several reasons counts under each)."""
    out: dict[str, int] = {}
    for reasons in pairs.loc[~pairs.kept, "reasons"]:
        for r in str(reasons).split():
            out[r] = out.get(r, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))
