"""Rule ``evaluate``: deblur every benchmark of the config and score input and output.

A benchmark is ``{name, dataset}`` (a gs-realblur dataset folder: its test split) or ``{name, blurry,
sharp}`` (two folders matched by file name) or ``{name, blurry}`` (no ground truth). With ground truth:
PSNR/SSIM under the benchmark's ``protocol`` (``realblur``: intensity scaling + ECC homography + masked
metrics; ``plain``), LPIPS when ``lpips_weights`` is configured. Without: the no-reference scorer (MUSIQ
etc. with local weights, else PIQE). The blurry input itself is scored as the baseline row. On a
gs-realblur dataset every metric covers only the pixels its sharp render covers (the packed ``mask_path``):
PSNR/SSIM average over them (and the realblur alignment fits on them), LPIPS sees the target's own pixels in
the holes (so they add no distance); ``coverage`` records the share of pixels scored.

A dataset benchmark whose split holds no kept pair (every test pair rejected by the gates or in review)
does not stop the rule: its summary rows say ``images = 0`` and ``note = "no images: <why>"``, the
Markdown table shows "no images" with the reason, and the other benchmarks are scored as usual. Folder
benchmarks that are missing or empty remain errors (a wrong path in the config).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from ..io import EVAL_METRICS_SCHEMA, EVAL_SUMMARY_SCHEMA, read_image, write_image, write_table
from ..metrics import Lpips, full_reference, make_scorer
from ..tensors import describe_device, pick_device, set_torch_threads
from .data import PairRecord, folder_pairs, manifest_pairs, read_coverage
from .inference import deblur_image, load_model

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EvaluateSettings:
    """Config key ``evaluate``."""

    benchmarks: list[dict] = field(default_factory=list)
    tile: int = 512
    overlap: int = 32
    noref_scorer: str = "auto"  # auto | musiq | piqe
    noref_weights: str | None = None
    lpips_weights: str | None = None
    save_outputs: bool = True
    device: str = "auto"  # auto | cpu | cuda

    @classmethod
    def from_config(cls, cfg: dict) -> "EvaluateSettings":
        from ..config import settings_from_config

        return settings_from_config(cls, cfg, "evaluate")


def empty_split_reason(dataset_dir: str | Path, split: str) -> str:
    """Why a dataset's ``split`` has no kept pair, from its manifest: no pairs assigned, or all rejected (with the reasons)."""
    m = pd.read_parquet(Path(dataset_dir) / "manifest.parquet", columns=["kind", "kept", "split", "reasons"])
    pairs = m[(m.kind == "pair") & (m.split == split)]
    if not len(pairs):
        keys = f" (pack.{split}_scenes / pack.{split}_share)" if split in ("test", "val") else ""
        return f"the '{split}' split of {dataset_dir} has no pairs{keys}"
    reasons = pd.Series([r for text in pairs.reasons.fillna("") for r in text.split()]).value_counts()
    why = ", ".join(f"{r} {n}" for r, n in reasons.items()) or "no reason recorded"
    return f"all {len(pairs)} pairs of the '{split}' split of {dataset_dir} were rejected ({why})"


def benchmark_pairs(bench: dict) -> tuple[list[PairRecord], str, str]:
    """A benchmark's pairs, its protocol and, when a dataset split has no kept pair, why (else "")."""
    name = bench.get("name", "?")
    if "dataset" in bench:
        split = bench.get("split", "test")
        pairs = manifest_pairs(bench["dataset"], split)
        protocol = bench.get("protocol", "realblur")
        return pairs, protocol, "" if pairs else empty_split_reason(bench["dataset"], split)
    if "blurry" in bench:
        pairs = folder_pairs(bench["blurry"], bench.get("sharp"))
        protocol = bench.get("protocol", "realblur") if bench.get("sharp") else "noref"
    else:
        raise ValueError(f"evaluate.benchmarks entry {name!r} needs 'dataset' or 'blurry' (and optionally 'sharp')")
    if not pairs:
        raise ValueError(f"benchmark {name!r} has no images")
    return pairs, protocol, ""


def evaluate(model_path: str | Path, settings: EvaluateSettings, out_table: str | Path, out_summary: str | Path, out_markdown: str | Path,
             outputs_dir: str | Path | None = None, *, num_threads: int = 1) -> pd.DataFrame:
    """Rule ``evaluate``; ``num_threads``: torch's CPU threads (the job's). The summary records the device."""
    set_torch_threads(num_threads)
    device = pick_device(settings.device, "evaluate.device")
    where = describe_device(device)
    log.info("evaluating %s on %s, %d torch threads", model_path, where, torch.get_num_threads())
    model = load_model(model_path, device)
    scorer = make_scorer(settings.noref_scorer, settings.noref_weights, key="evaluate.noref_weights")
    lpips = Lpips(settings.lpips_weights, device) if settings.lpips_weights else None
    if not settings.benchmarks:
        raise ValueError("evaluate.benchmarks is empty: name at least one benchmark (a dataset folder or blurry/sharp folders)")
    if outputs_dir is not None:
        Path(outputs_dir).mkdir(parents=True, exist_ok=True)  # the rule's output folder, even when no benchmark has images
    rows, empty = [], []
    for bench in settings.benchmarks:
        pairs, protocol, why = benchmark_pairs(bench)
        name = bench["name"]
        if not pairs:
            log.warning("benchmark %s: no images (%s); marked 'no images' in the summary", name, why)
            empty += [{"benchmark": name, "method": method, "protocol": protocol, "images": 0, "unaligned": 0, "noref_scorer": "", "note": f"no images: {why}"}
                      for method in ("input", "nafnet")]
            continue
        t_bench = time.perf_counter()
        for i, p in enumerate(pairs):
            blurry = read_image(p.blurry)
            t0 = time.perf_counter()
            with torch.no_grad():
                out = deblur_image(model, blurry, device, settings.tile, settings.overlap)
            secs = time.perf_counter() - t0
            if settings.save_outputs and outputs_dir is not None:
                dst = Path(outputs_dir) / name / p.name
                dst.parent.mkdir(parents=True, exist_ok=True)
                write_image(dst, out)
            mp = blurry.shape[0] * blurry.shape[1] / 1e6
            for method, img, sec in (("input", blurry, float("nan")), ("nafnet", out, secs)):
                row = {"benchmark": name, "image": p.name, "method": method, "protocol": protocol, "psnr": np.nan, "ssim": np.nan, "lpips": np.nan,
                       "noref": np.nan, "noref_scorer": "", "coverage": np.nan, "aligned": None, "seconds": sec, "megapixels": mp}
                if p.sharp is not None:
                    sharp = read_image(p.sharp)
                    covered = read_coverage(p.mask) if p.mask is not None else None
                    row.update(full_reference(img, sharp, protocol, coverage=covered))
                    row["coverage"] = 1.0 if covered is None else float(covered.mean())
                    if not row["aligned"]:
                        log.warning("benchmark %s, %s (%s): the realblur alignment's ECC fit failed; scored unaligned (aligned: false in %s)",
                                    name, p.name, method, Path(out_table).name)
                    if lpips is not None:
                        row["lpips"] = lpips(img if covered is None else np.where(covered[..., None], img, sharp), sharp)
                else:
                    row.update(noref=scorer.score(img), noref_scorer=scorer.name)
                rows.append(row)
            if (i + 1) % 10 == 0 or i + 1 == len(pairs):
                log.info("benchmark %s: %d/%d images (%.0f s)", name, i + 1, len(pairs), time.perf_counter() - t_bench)
    table = write_table(pd.DataFrame(rows, columns=EVAL_METRICS_SCHEMA.names), out_table, EVAL_METRICS_SCHEMA)
    summary = (table.groupby(["benchmark", "method", "protocol"], sort=False)
               .agg(images=("image", "count"), unaligned=("aligned", lambda a: int(a.eq(False).sum())), psnr=("psnr", "mean"),
                    ssim=("ssim", "mean"), lpips=("lpips", "mean"), noref=("noref", "mean"),
                    noref_scorer=("noref_scorer", "first"), seconds_per_megapixel=("seconds", "sum"), megapixels=("megapixels", "sum"))
               .reset_index())
    summary["seconds_per_megapixel"] = summary.seconds_per_megapixel / summary.megapixels.where(summary.method == "nafnet")
    summary = summary.drop(columns="megapixels")
    summary["note"] = ""
    if empty:
        summary = pd.concat([summary, pd.DataFrame(empty)], ignore_index=True) if len(summary) else pd.DataFrame(empty)
        order = {b["name"]: k for k, b in enumerate(settings.benchmarks)}  # the config's order of benchmarks
        summary = summary.sort_values("benchmark", key=lambda c: c.map(order), kind="stable").reset_index(drop=True)
    summary["device"] = where
    summary = write_table(summary.reindex(columns=EVAL_SUMMARY_SCHEMA.names), out_summary, EVAL_SUMMARY_SCHEMA)
    Path(out_markdown).write_text(markdown_table(summary))
    for r in summary.itertuples():
        if r.images:
            log.info("%s %s: PSNR %.2f SSIM %.4f noref %.1f (%d images%s)", r.benchmark, r.method, r.psnr, r.ssim, r.noref, r.images,
                     f", {r.unaligned} scored unaligned: ECC failed" if r.unaligned else "")
    return table


def markdown_table(summary: pd.DataFrame) -> str:
    """Methods as rows, benchmarks as column groups (PSNR / SSIM / LPIPS, or the no-reference score)."""
    benches = list(dict.fromkeys(summary.benchmark))
    head, sub = ["method"], ["---"]
    for b in benches:
        s = summary[summary.benchmark == b].iloc[0]
        cols = [f"{s.noref_scorer or 'no-ref'}"] if s.protocol == "noref" else ["PSNR", "SSIM", "LPIPS"]
        head += [f"{b} {c}" for c in cols]
        sub += ["---"] * len(cols)
    lines = ["# Deblurring evaluation", "", "| " + " | ".join(head) + " |", "| " + " | ".join(sub) + " |"]
    fmt = lambda v, d: "-" if v != v else f"{v:.{d}f}"  # noqa: E731
    for method in dict.fromkeys(summary.method):
        cells = [method]
        for b in benches:
            s = summary[(summary.benchmark == b) & (summary.method == method)]
            if not len(s):
                continue
            s = s.iloc[0]
            if not s.images:
                cells += ["no images"] * (1 if s.protocol == "noref" else 3)
                continue
            cells += [fmt(s.noref, 2)] if s.protocol == "noref" else [fmt(s.psnr, 2), fmt(s.ssim, 4), fmt(s.lpips, 3)]
        lines.append("| " + " | ".join(cells) + " |")
    prot = ", ".join(f"{b}: {summary[summary.benchmark == b].protocol.iloc[0]}" for b in benches)
    lines += ["", f"Protocols: {prot}. `input` is the blurry image itself. LPIPS '-' = no LPIPS weights configured."]
    notes = summary[summary.note.fillna("") != ""].drop_duplicates("benchmark") if "note" in summary else summary.iloc[:0]
    if len(notes):
        lines += [""] + [f"**{r.benchmark}**: {r.note}." for r in notes.itertuples()]
    if "unaligned" in summary:
        unaligned = summary[summary.unaligned.fillna(0) > 0]
        lines += [""] + [f"**{r.benchmark}** ({r.method}): {int(r.unaligned)} of {r.images} images scored without the realblur alignment "
                         "(its ECC fit failed; `aligned: false` in metrics.parquet)." for r in unaligned.itertuples()] if len(unaligned) else []
    if "device" in summary:
        lines += ["", f"Device: {', '.join(dict.fromkeys(summary.device))}."]
    return "\n".join(lines) + "\n"
