# paramcad: `make test` and `make demo` create .venv if needed and install the
# project with its dependencies. On CPU-only machines torch comes from the CPU
# build pinned in constraints-cpu.txt (never a CUDA download).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CONSTRAINTS := constraints-cpu.txt

.PHONY: test test-slow demo benchmark dataset clean

$(STAMP): pyproject.toml $(CONSTRAINTS)
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c $(CONSTRAINTS) -e '.[test]'
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

demo: $(STAMP)
	$(BIN)/paramcad demo --out out/demo

dataset: $(STAMP)
	$(BIN)/paramcad dataset build --out data/dataset --per-category 400 --points 2048 --seed 0

benchmark: $(STAMP)
	$(BIN)/paramcad benchmark --data data/dataset --out out/benchmark

clean:
	rm -rf out .pytest_cache .hypothesis
