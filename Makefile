# Quick start: `make demo` (simulate the built-in square, write out/demo/) and `make test`.
# Each target creates .venv and installs the package into it on first use.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: demo test bench-sim clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $@

demo: $(VENV)/.installed
	$(PY) -m diwbench demo --out out/demo --json out/demo/summary.json

test: $(VENV)/.installed
	$(PY) -m pytest -q

bench-sim: $(VENV)/.installed
	$(PY) -m diwbench.bench sim --json out/bench_sim.json

clean:
	rm -rf $(VENV) out
