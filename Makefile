# The README's first two commands: `make demo` and `make test`.
# Both create .venv if missing and install the package (CPU torch wheel) before running.
PYTHON ?= python3.11
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed.stamp
CORES  ?= 2

.PHONY: demo test install dry-run rulegraph clean

$(BIN)/python:
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found; install Python 3.11 or run 'make PYTHON=/path/to/python3.11 ...'" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[test]"
	$(BIN)/gsrealblur build-native
	@touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/snakemake --cores $(CORES)

test: $(STAMP)
	$(BIN)/python -m pytest -q -rs

dry-run: $(STAMP)
	$(BIN)/snakemake -n

rulegraph: $(STAMP)
	$(BIN)/snakemake --rulegraph

clean:
	rm -rf results .snakemake
