# The README's first two commands: `make demo` and `make test`.
# Both create .venv if missing and install the package (CPU torch wheel) before running.
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed.stamp
CORES  ?= 2
# The suite runs on this many pytest-xdist workers, one test file per worker at a time (--dist loadfile), heavy files
# first (tests/conftest.py HEAVY_FIRST); TEST_WORKERS=0 runs it in one process.
TEST_WORKERS ?= 2

# The optional extras (pyiqa, lpips, ultralytics, gsplat) need torchvision, which does not install beside the
# CPU torch wheel: `make test-extras` tests them in a second environment (requirements-extras.txt).
XVENV   ?= .venv-extras
XBIN    := $(XVENV)/bin
XSTAMP  := $(XVENV)/.installed.stamp
# pip names every missing path of this machine's configured local indexes in one harmless line each.
PIP_NOISE := ^WARNING: Location 'file://[^']*' is ignored

.PHONY: demo test test-extras install install-extras dry-run rulegraph clean

$(BIN)/python:
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found; install Python 3.11 or run 'make PYTHON=/path/to/python3.11 ...'" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

# pip compiles every installed module to bytecode one file after the other (47 of its 80 s on 2 cores): here it only
# unpacks, and compileall then writes the environment's bytecode on every core (25 s), as pip would have. Compiled
# here, because Python may be told not to write bytecode itself (PYTHONDONTWRITEBYTECODE, set on some machines):
# every process would then compile each module it imports again. A file that does not compile (a few test helpers
# of torch written for Python 3.12) is left to be compiled when imported, as pip leaves it. Nothing is written into
# src/: bytecode there would name this checkout's path.
$(STAMP): SHELL := /bin/bash
$(STAMP): pyproject.toml | $(BIN)/python
	set -o pipefail; $(BIN)/python -m pip install -q --no-compile -e ".[test]" 2>&1 | { grep -v "$(PIP_NOISE)" || test $$? = 1; }
	$(BIN)/python -c 'import compileall, sys; compileall.compile_dir(sys.argv[1], quiet=2, workers=0)' $(VENV)/lib
	$(BIN)/gsrealblur build-native
	@touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/snakemake --cores $(CORES)

test: $(STAMP)
	$(BIN)/python -m pytest -q -rs -m "not extras" -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder --durations=20

$(XBIN)/python $(XSTAMP): SHELL := /bin/bash
$(XBIN)/python:
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found; install Python 3.11 or run 'make PYTHON=/path/to/python3.11 ...'" >&2; exit 1; }
	$(PYTHON) -m venv $(XVENV)
	set -o pipefail; $(XBIN)/python -m pip install -q --upgrade pip 2>&1 | { grep -v "$(PIP_NOISE)" || test $$? = 1; }

# The project's runtime and test dependencies come from pyproject.toml (all but its torch pin), the extras and
# their torch from requirements-extras.txt, installed by uv with pip's configuration (envs/uv_install.py: ~25 s
# instead of pip's ~2.5 min for these 7 GB); the project itself last, by pip, without dependencies (it pins the CPU torch).
# Each pip runs under pipefail with its noise filtered out (grep -v exits 1 when it filtered every line).
$(XSTAMP): pyproject.toml requirements-extras.txt | $(XBIN)/python
	$(XBIN)/python -c 'import re, tomllib; p = tomllib.load(open("pyproject.toml", "rb"))["project"]; \
	    print("\n".join(d for d in p["dependencies"] + p["optional-dependencies"]["test"] if re.match(r"[A-Za-z0-9_.-]+", d)[0].lower() != "torch"))' \
	    > $(XVENV)/project-requirements.txt
	set -o pipefail; $(XBIN)/python -m pip install -q "uv>=0.9,<0.14" 2>&1 | { grep -v "$(PIP_NOISE)" || test $$? = 1; }
	$(XBIN)/python envs/uv_install.py $(XBIN)/python -q -r $(XVENV)/project-requirements.txt -r requirements-extras.txt
	set -o pipefail; $(XBIN)/python -m pip install -q --no-deps -e . 2>&1 | { grep -v "$(PIP_NOISE)" || test $$? = 1; }
	$(XBIN)/gsrealblur build-native
	@touch $(XSTAMP)

install-extras: $(XSTAMP)

# Every test marked `extras` (tests/test_extras.py), in .venv-extras: .ci/run runs it after `make test`.
# Python writes the bytecode of what it imports (uv installs none), even where PYTHONDONTWRITEBYTECODE is set.
test-extras: $(XSTAMP)
	env -u PYTHONDONTWRITEBYTECODE $(XBIN)/python -m pytest -q -rs -m extras

dry-run: $(STAMP)
	$(BIN)/snakemake -n

rulegraph: $(STAMP)
	$(BIN)/snakemake --rulegraph

clean:
	rm -rf results .snakemake
