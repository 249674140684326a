"""Benchmark: wall time and peak memory of a whole demo build against the number of scenes and the frame
count, with `snakemake --cores 2` (scenes build in parallel where the DAG allows).

Each point is a fresh scratch workdir (copy of Snakefile, workflow/, config/) built from nothing, with a
CPU-small configuration (the test suite's fast workflow, ``make_workdir`` of tests/conftest.py: the builds
the suite runs; --full uses config/config.yaml as is).
Per-job wall time and peak RSS come from Snakemake's benchmark files. Writes results/bench/scale.json
and scale.md.

    python bench/bench_scale.py [--scenes 1 2 4] [--frames 16 32] [--shards 1 4] [--full]
    python bench/bench_scale.py --quick     # one fast build of the first stages, no warm-up (a check of the script)

The shard points build one scene of the largest --frames with sharding.frame_shards = N: on 2 cores
they show the cost of splitting (more, smaller jobs), not the cluster speed-up.
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml
from output import ROOT, write_results


def test_helpers():
    """tests/conftest.py as a module (not imported by name: pytest owns that name): ``make_workdir``, ``set_key``."""
    spec = importlib.util.spec_from_file_location("gsrealblur_test_conftest", ROOT / "tests" / "conftest.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def workdir(tmp: Path, scenes: int, blurry_frames: int | None, full: bool, shards: int = 1) -> Path:
    helpers = test_helpers()  # the test suite's scratch workdir and CPU-small settings
    make_workdir, set_key = helpers.make_workdir, helpers.set_key

    names = ["demo"] + [f"demo{i}" for i in range(2, scenes + 1)]
    frames = {} if blurry_frames is None else {"demo.blurry_frames": blurry_frames, "demo.sharp_frames": 3 * blurry_frames}
    frames["sharding.frame_shards"] = shards
    work = make_workdir(tmp, frames, [(n, f"results/demo/{n}/sharp.mp4", f"results/demo/{n}/blurry.mp4") for n in names])
    if full:  # the shipped config instead of the fast one
        config = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
        for key, value in frames.items():
            set_key(config, key, value)
        (work / "config" / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    return work


def build(work: Path, targets: list[str] = ()) -> dict:
    snakemake = str(Path(sys.executable).with_name("snakemake"))
    t0 = time.perf_counter()
    proc = subprocess.run([snakemake, "--cores", "2", *targets, "-q"], cwd=work, capture_output=True, text=True)  # -q takes choices: last
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"build in {work} failed:\n{proc.stderr[-3000:]}")
    jobs = []
    for f in (work / "results" / "benchmarks").rglob("*.tsv"):
        with f.open() as fh:
            row = next(csv.DictReader(fh, delimiter="\t"))
        rel = f.relative_to(work / "results" / "benchmarks")  # <rule>/<scene>.tsv or <rule>/<scene>/<shard>.tsv
        jobs.append({"rule": rel.parts[0], "target": "/".join(rel.with_suffix("").parts[1:]), "s": float(row["s"]), "max_rss_mb": float(row["max_rss"])})
    return {"wall_s": wall, "peak_job_rss_mb": max(j["max_rss_mb"] for j in jobs), "job_seconds": sum(j["s"] for j in jobs), "jobs": jobs}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--frames", type=int, nargs="+", default=[16, 32], help="blurry frames per scene (sharp: 3x); the fast config has 8")
    parser.add_argument("--shards", type=int, nargs="+", default=[1, 4], help="frame shards for one scene of max(--frames) blurry frames")
    parser.add_argument("--full", action="store_true", help="the shipped demo config instead of the fast test config")
    parser.add_argument("--quick", action="store_true", help="one fast build of one scene up to its extracted frames (the demo capture, its check and extract), no warm-up (a check of the script, not a measurement)")
    parser.add_argument("--targets", nargs="*", default=[], help="build only these targets (default: everything, rule all)")
    args = parser.parse_args(argv)
    rows = []
    if args.quick:
        points, args.targets = [(1, None, 1)], args.targets or ["results/scenes/demo/frames.parquet"]
    else:
        with tempfile.TemporaryDirectory() as tmp:  # warm-up: the first build also pays for cold file caches
            build(workdir(Path(tmp), 1, None, args.full))
        points = [(n, None, 1) for n in args.scenes] + [(1, f, 1) for f in args.frames]
        points += [(1, max(args.frames), k) for k in args.shards if (1, max(args.frames), k) not in points]
    for scenes, frames, shards in points:
        with tempfile.TemporaryDirectory() as tmp:
            res = build(workdir(Path(tmp), scenes, frames, args.full, shards), args.targets)
        per_rule: dict[str, float] = {}
        for j in res["jobs"]:
            per_rule[j["rule"]] = per_rule.get(j["rule"], 0.0) + j["s"]
        row = {"scenes": scenes, "blurry_frames": frames, "frame_shards": shards, **{k: v for k, v in res.items() if k != "jobs"},
               "rule_seconds": dict(sorted(per_rule.items(), key=lambda kv: -kv[1]))}
        rows.append(row)
        print(f"{scenes} scene(s), blurry frames {frames or 'default'}, {shards} shard(s): {row['wall_s']:.0f} s wall, {row['job_seconds']:.0f} job-s, "
              f"peak job RSS {row['peak_job_rss_mb']:.0f} MB", flush=True)
    base = next(r for r in rows if r["scenes"] == 1 and r["blurry_frames"] is None and r["frame_shards"] == 1)
    for r in rows:
        r["wall_vs_one_scene"] = r["wall_s"] / base["wall_s"]
    write_results("scale", {"benchmark": "scale", "quick": args.quick, "machine": platform.platform(), "cpus": os.cpu_count(),
                            "config": "shipped demo" if args.full else "fast test config", "rows": rows},
                  ["scenes", "blurry frames / scene", "frame shards", "wall (s)", "x one scene", "job-seconds", "peak job RSS (MB)"],
                  [f"| {r['scenes']} | {r['blurry_frames'] or 'default'} | {r['frame_shards']} | {r['wall_s']:.0f} | {r['wall_vs_one_scene']:.2f} | {r['job_seconds']:.0f} | {r['peak_job_rss_mb']:.0f} |" for r in rows])


if __name__ == "__main__":
    main()
