"""Static guards: checkpoints load with weights_only=True, nothing unpickles or downloads, no shell strings.

What is allowed: ``torch.load(..., weights_only=True)``, which restores tensors and plain containers and runs no
code. That holds for the optional extras' learned weights too (MUSIQ ``score.weights``, LPIPS
``evaluate.lpips_weights``, YOLOv8 ``dynamic_bank.weights``): each is a plain state-dict file; pyiqa, lpips and
ultralytics build their networks without pretrained weights (a download) and ``gsrealblur.metrics`` loads the
file into them. What is not: ``pickle``, a library's own loader that unpickles (pyiqa's ``pretrained_model_path``,
``weights_only=False``) or downloads (``torch.hub``). A full-pickle checkpoint such as ultralytics' ``yolov8n.pt``
would run code on loading, so the project refuses it, naming the file and the one-time conversion the user runs
on it outside the project (docs/extras.md); tests/test_extras.py checks that refusal.
"""

import re

from conftest import ROOT

SOURCES = [p for d in ("src", "workflow", "bench") for p in (ROOT / d).rglob("*.py")] + list((ROOT / "workflow").rglob("*.smk"))


def test_torch_load_is_always_weights_only_and_nothing_unpickles_or_shells_out():
    problems = []
    for path in SOURCES:
        text = path.read_text()
        for m in re.finditer(r"torch\.load\(([^)]*)\)", text):
            if "weights_only=True" not in m.group(1):
                problems.append(f"{path}: torch.load without weights_only=True")
        for pattern in (r"\bimport pickle\b", r"\bpickle\.loads?\(", r"weights_only\s*=\s*False", r"\bpretrained_model_path\s*=",
                        r"\btorch\.hub\.", r"\bload_state_dict_from_url\(", r"shell=True", r"\bos\.system\(", r"^\s*shell:"):
            if re.search(pattern, text, flags=re.M):
                problems.append(f"{path}: {pattern}")
    assert SOURCES and not problems, ("weights load only as plain state dicts with torch.load(weights_only=True), nothing downloads "
                                      "or shells out (this module's docstring says why): " + "; ".join(problems))


def test_a_table_with_a_missing_column_names_the_file_and_the_column(tmp_path):
    import pytest

    from gsrealblur.io import PAIRS_SCHEMA, TableSchemaError, read_table

    path = tmp_path / "pairs.parquet"
    import pyarrow as pa
    import pyarrow.parquet as pq

    partial = pa.schema([PAIRS_SCHEMA.field(n) for n in ("scene", "index", "name", "kept")])
    pq.write_table(pa.Table.from_pylist([{"scene": "a", "index": 0, "name": "x.png", "kept": True}], schema=partial), path)
    with pytest.raises(TableSchemaError, match=r"pairs.parquet: column 'reasons' missing"):
        read_table(path, PAIRS_SCHEMA)
    path.write_bytes(b"PAR1 not really")
    with pytest.raises(TableSchemaError, match="not a readable Parquet file"):
        read_table(path, PAIRS_SCHEMA)
