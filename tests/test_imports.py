"""One direction of imports: every module of ``src/gsrealblur`` imports only its own layer or lower ones.

The layers (docs/layout.md), bottom first:

    0  io, geometry, metrics, flow, tensors, photometric, config, logs, memory, shards, provenance, kernels (and the package itself)
    1  capture
    2  sfm
    3  splat           (trains on the SfM model: reads it through sfm.model)
    4  bpr             (refines poses in a frozen splat model)
    5  curate, deblur  (side by side: neither imports the other)
    6  analysis
    7  cli             (workflow/scripts and bench/ sit above everything, outside the package)

Imports inside a layer are free, except between the packages that share a layer above the bottom (curate
and deblur). The walk covers module-level and function-level imports, absolute (``gsrealblur.x``) and
relative (``..x``) ones. Every stage table's pyarrow schema is defined in ``io.py`` and nowhere else.
"""

from __future__ import annotations

import ast
import importlib
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import gsrealblur

PACKAGE = "gsrealblur"
SRC = Path(gsrealblur.__file__).resolve().parent

LAYERS = {
    "": 0, "io": 0, "geometry": 0, "metrics": 0, "flow": 0, "tensors": 0, "photometric": 0, "colour_models": 0, "config": 0, "logs": 0, "memory": 0, "shards": 0, "provenance": 0, "cluster": 0, "kernels": 0,
    "capture": 1,
    "sfm": 2,
    "splat": 3,
    "bpr": 4,
    "curate": 5, "deblur": 5,
    "analysis": 6,
    "cli": 7,
}
# pack: its job imports torch for nothing else (2 s of every build); colour_models: the settings that name a colour model
TORCH_FREE = ("gsrealblur.curate.review", "gsrealblur.shards", "gsrealblur.io", "gsrealblur.geometry", "gsrealblur.metrics", "gsrealblur.flow",
              "gsrealblur.curate.pack", "gsrealblur.colour_models", "gsrealblur.bpr.settings")


def module_name(path: Path, src: Path = SRC) -> str:
    parts = [PACKAGE, *path.relative_to(src).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def component(module: str) -> str:
    """``gsrealblur.curate.score`` -> ``curate``; the package itself -> ``""``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def imported_modules(path: Path, src: Path = SRC):
    """(line, module) for every import of a ``gsrealblur`` module in the file at ``path``, at any depth."""
    name = module_name(path, src)
    package = name if is_package(path) else name.rpartition(".")[0]
    exists = lambda m: (src.joinpath(*m.split(".")[1:]).with_suffix(".py").is_file()  # noqa: E731
                        or src.joinpath(*m.split(".")[1:], "__init__.py").is_file())
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == PACKAGE or alias.name.startswith(PACKAGE + "."):
                    yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                if node.level - 1 >= len(base):
                    raise AssertionError(f"{path}:{node.lineno}: relative import beyond the package")
                base = ".".join(base[: len(base) - (node.level - 1)] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            if not (base == PACKAGE or base.startswith(PACKAGE + ".")):
                continue
            # `from .. import bpr` / `from gsrealblur import metrics` import submodules
            subs = [f"{base}.{a.name}" for a in node.names if exists(f"{base}.{a.name}")]
            for target in subs or [base]:
                yield node.lineno, target


def violations(src: Path = SRC) -> list[str]:
    problems = []
    for path in sorted(src.rglob("*.py")):
        name = module_name(path, src)
        own = component(name)
        rel = path.relative_to(src.parent)
        if own not in LAYERS:
            problems.append(f"{rel}: {name} belongs to no layer: give '{own}' a rank in LAYERS (and in docs/layout.md)")
            continue
        for line, target in imported_modules(path, src):
            other = component(target)
            if other not in LAYERS:
                problems.append(f"{rel}:{line}: {name} imports {target}, which belongs to no layer")
            elif LAYERS[other] > LAYERS[own]:
                problems.append(f"{rel}:{line}: {name} (layer {LAYERS[own]}, {own or PACKAGE}) imports {target} "
                                f"(layer {LAYERS[other]}, {other}): an upward import")
            elif LAYERS[other] == LAYERS[own] > 0 and other != own:
                problems.append(f"{rel}:{line}: {name} ({own}) imports {target} ({other}): {own} and {other} share layer "
                                f"{LAYERS[own]} and may not import each other")
    return problems


def import_cycles(src: Path = SRC) -> list[list[str]]:
    """Every circle of imports between the package's modules (module- or function-level): the strongly
    connected components of the import graph with more than one module, each sorted, sorted."""
    graph = {module_name(path, src): {t for _, t in imported_modules(path, src)} for path in sorted(src.rglob("*.py"))}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(node: str) -> None:  # Tarjan's algorithm
        index[node] = low[node] = len(index)
        stack.append(node)
        for other in sorted(graph.get(node, ())):
            if other not in graph:
                continue
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(cycles)


def schema_definitions(src: Path = SRC) -> list[str]:
    """``file:line`` of every ``pa.schema(...)`` / ``pyarrow.schema(...)`` call outside io.py."""
    found = []
    for path in sorted(src.rglob("*.py")):
        if path == src / "io.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "schema"
                    and isinstance(node.func.value, ast.Name) and node.func.value.id in ("pa", "pyarrow")):
                found.append(f"{path.relative_to(src.parent)}:{node.lineno}")
    return found


def test_imports_go_downward_only():
    problems = violations()
    assert not problems, "imports against the layer order (tests/test_imports.py, docs/layout.md):\n" + "\n".join(problems)


def test_the_walk_sees_every_kind_of_import(tmp_path):
    """The check itself: an upward import in each form (module level, in a function, absolute, relative,
    ``from .. import x``) and one between the siblings are each reported with file, line and both modules."""
    src = tmp_path / PACKAGE
    for pkg in ("geometry", "curate", "deblur", "bpr"):
        (src / pkg).mkdir(parents=True)
        (src / pkg / "__init__.py").write_text("")
    (src / "__init__.py").write_text("")
    (src / "io.py").write_text("import gsrealblur.bpr.refine\n")
    (src / "bpr" / "refine.py").write_text("from ..geometry import pose\n")
    (src / "geometry" / "pose.py").write_text("import numpy\n\n\ndef f():\n    from ..bpr import refine\n")
    (src / "geometry" / "align.py").write_text("from .. import bpr\n")
    (src / "curate" / "score.py").write_text("from gsrealblur.deblur.metrics import psnr\n")
    (src / "deblur" / "metrics.py").write_text("from ..curate import score\nfrom ..bpr.refine import x\n")
    assert violations(src) == [
        "gsrealblur/curate/score.py:1: gsrealblur.curate.score (curate) imports gsrealblur.deblur.metrics (deblur): curate and deblur share layer 5 and may not import each other",
        "gsrealblur/deblur/metrics.py:1: gsrealblur.deblur.metrics (deblur) imports gsrealblur.curate.score (curate): deblur and curate share layer 5 and may not import each other",
        "gsrealblur/geometry/align.py:1: gsrealblur.geometry.align (layer 0, geometry) imports gsrealblur.bpr (layer 4, bpr): an upward import",
        "gsrealblur/geometry/pose.py:5: gsrealblur.geometry.pose (layer 0, geometry) imports gsrealblur.bpr.refine (layer 4, bpr): an upward import",
        "gsrealblur/io.py:1: gsrealblur.io (layer 0, io) imports gsrealblur.bpr.refine (layer 4, bpr): an upward import",
    ]
    (src / "extra.py").write_text("")
    assert "gsrealblur/extra.py: gsrealblur.extra belongs to no layer: give 'extra' a rank in LAYERS (and in docs/layout.md)" in violations(src)


def test_no_import_circles():
    cycles = import_cycles()
    assert not cycles, "modules that import each other (directly or around a circle; a function-level import counts too):\n" + \
        "\n".join(" <-> ".join(c) for c in cycles)


def test_the_circle_check_finds_a_circle_through_a_function_level_import(tmp_path):
    src = tmp_path / PACKAGE
    (src / "sfm").mkdir(parents=True)
    (src / "__init__.py").write_text("")
    (src / "sfm" / "__init__.py").write_text("")
    (src / "sfm" / "register.py").write_text("def f():\n    from .joint import g\n")
    (src / "sfm" / "joint.py").write_text("from .matching import h\nfrom .register import f\n")
    (src / "sfm" / "matching.py").write_text("import numpy\n")
    assert import_cycles(src) == [["gsrealblur.sfm.joint", "gsrealblur.sfm.register"]]
    (src / "sfm" / "joint.py").write_text("from .matching import h\n")
    assert import_cycles(src) == []


def test_the_workflow_start_up_imports_no_torch():
    """Every ``gsrealblur`` import of the Snakefile and the rule files, run together, leaves torch unimported: each
    ``snakemake`` call (a dry run included) parses them, and torch alone costs it seconds."""
    root = SRC.parents[1]
    lines = [line.strip() for path in [root / "Snakefile", *sorted((root / "workflow" / "rules").glob("*.smk"))]
             for line in path.read_text().splitlines() if line.strip().startswith(("from gsrealblur", "import gsrealblur"))]
    assert any("deblur" in line for line in lines) and any("curate" in line for line in lines), lines
    code = "\n".join(lines + ["import sys", "print(sorted(m for m in ('torch', 'kornia', 'pycolmap', 'skimage') if m in sys.modules))"])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]", f"the workflow's start-up imports {out}: python -X importtime -c '<the imports of workflow/rules/*.smk>' shows through what"


def test_every_module_imports():
    names = [m.name for m in pkgutil.walk_packages(gsrealblur.__path__, PACKAGE + ".")]
    assert {"gsrealblur.metrics", "gsrealblur.curate.review", "gsrealblur.bpr.refine", "gsrealblur.deblur.evaluate"} <= set(names)
    for name in names:
        importlib.import_module(name)


@pytest.mark.parametrize("module", TORCH_FREE)
def test_torch_free_modules(module):
    """The review web server, the shard merge, the dataset pack and the bottom table/geometry/metric modules import no torch."""
    code = f"import sys, {module}; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False", f"importing {module} imports torch (python -X importtime -c 'import {module}' shows through what)"


def test_schemas_only_in_io():
    found = schema_definitions()
    assert not found, "pyarrow schemas defined outside gsrealblur/io.py (every stage table's schema lives there):\n" + "\n".join(found)


def test_one_name_per_table():
    """io.py names each stage table's schema once (no table under two names, no two tables under one)."""
    import pyarrow as pa

    from gsrealblur import io

    schemas = {k: v for k, v in vars(io).items() if isinstance(v, pa.Schema)}
    assert all(k.endswith("_SCHEMA") for k in schemas), sorted(schemas)
    seen: dict[bytes, str] = {}
    for k, v in schemas.items():
        key = v.serialize().to_pybytes()
        assert key not in seen, f"{k} and {seen[key]} are the same table"
        seen[key] = k
