"""The benchmarks run: every script under bench/ in its ``--quick`` mode, as a user runs it
(``python bench/bench_<name>.py``), writing its JSON and Markdown with the code's version and commit.
A check of the scripts, not of their numbers (those are measurements, docs/benchmarks.md)."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys

import pytest
from conftest import ROOT

from gsrealblur.provenance import provenance, provenance_line, source_commit

BENCH = ROOT / "bench"
# script -> (output name, arguments besides --quick; "{build}" is the session's fast workflow build)
QUICK_RUNS = {
    "bench_reproducibility": ("reproducibility", []),
    "bench_deblur": ("deblur", []),
    "bench_raster": ("raster", []),
    "bench_memory": ("memory", []),
    "bench_sfm": ("sfm", []),
    "bench_device": ("device", ["--device", "cpu"]),
    "bench_train": ("train", ["--work", "{build}", "--config", "{build}/config/config.yaml", "--rerun"]),
    "bench_refine_models": ("refine_models", ["--work", "{build}", "--config", "{build}/config/config.yaml"]),
    "bench_effects": ("effects", ["--work", "{build}", "--config", "{build}/config/config.yaml"]),
    "bench_scale": ("scale", []),
    "bench_real_blur": ("real_blur", []),
}


def test_every_bench_has_a_quick_run_and_imports_without_running(monkeypatch):
    scripts = {p.stem for p in BENCH.glob("bench_*.py")}
    assert scripts == set(QUICK_RUNS), "a bench without a quick run here (or a quick run of a bench that is gone)"
    monkeypatch.syspath_prepend(str(BENCH))  # what `python bench/x.py` puts on sys.path
    for name in sorted(scripts):
        module = importlib.import_module(name)
        assert callable(module.main), name
        text = (BENCH / f"{name}.py").read_text()
        assert "sys.path.insert" not in text, f"{name}: a sys.path hack"
        assert "--quick" in text, name


@pytest.mark.parametrize("script", list(QUICK_RUNS))
def test_bench_quick_mode_writes_its_results_with_the_commit(script, tmp_path, request):
    name, extra = QUICK_RUNS[script]
    if any("{build}" in a for a in extra):
        build = request.getfixturevalue("fast_build")
        extra = [a.replace("{build}", str(build)) for a in extra]
    out = tmp_path / "bench"
    env = dict(os.environ, GSREALBLUR_BENCH_OUT=str(out))
    proc = subprocess.run([sys.executable, str(BENCH / f"{script}.py"), "--quick", *extra], cwd=tmp_path, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, f"{script} --quick failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    result = json.loads((out / f"{name}.json").read_text())
    assert result["quick"] is True
    assert result["provenance"] == provenance(ROOT)
    table = (out / f"{name}.md").read_text()
    assert table.startswith("| ") and f"Measured with {provenance_line(provenance(ROOT))}." in table
    assert "not a measurement" in table


def test_provenance_names_the_commit_and_uncommitted_changes(tmp_path):
    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    assert source_commit(tmp_path) == (None, None)  # not a checkout
    assert "commit unknown" in provenance_line(provenance(tmp_path))
    git("init", "-q")
    (tmp_path / "a.txt").write_text("one")
    git("add", "a.txt")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one")
    head = subprocess.run(["git", "-C", str(tmp_path), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert source_commit(tmp_path) == (head, False)
    (tmp_path / "b.txt").write_text("untracked")  # untracked files do not make it dirty
    assert source_commit(tmp_path) == (head, False)
    (tmp_path / "a.txt").write_text("two")
    assert source_commit(tmp_path) == (head, True)
    line = provenance_line(provenance(tmp_path))
    assert head[:12] in line and "uncommitted changes" in line
