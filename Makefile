# Quick start: `make demo` (simulate the built-in square, write out/demo/) and `make test`.
# Each target creates .venv and installs the package into it on first use. `make test-fast` is
# the suite less the tests marked slow (under 2 minutes on 2 cores); `make lint` runs ruff.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: demo test test-fast lint bench-sim proof leaderboard clean printer-test-env

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,lint]'
	touch $@

demo: $(VENV)/.installed
	$(PY) -m diwbench demo --out out/demo --json out/demo/summary.json

# OctoPrint's virtual printer, an independent Marlin simulator that tests/test_printer_pty.py
# drives over a pseudo-terminal: the `printer-test` extra's packages, in a venv of their own
# (OctoPrint pins versions of rich, Flask, ... that the project's venv need not share). The
# tests find it through DIWBENCH_OCTOPRINT_PYTHON, and skip, saying so, without it.
PRINTER_TEST_VENV ?= .venv-printer-test
export DIWBENCH_OCTOPRINT_PYTHON ?= $(if $(wildcard $(PRINTER_TEST_VENV)/bin/python),$(abspath $(PRINTER_TEST_VENV)/bin/python),)

$(PRINTER_TEST_VENV)/.installed: pyproject.toml $(VENV)/.installed
	$(PY) -m venv $(PRINTER_TEST_VENV)
	$(PRINTER_TEST_VENV)/bin/python -m pip install -q $$($(PY) -c "import tomllib; \
		print(' '.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['optional-dependencies']['printer-test']))")
	touch $@

printer-test-env: $(PRINTER_TEST_VENV)/.installed

# The suite runs on TEST_WORKERS pytest-xdist workers, one test file each at a time (files share
# their compiled functions); TEST_WORKERS=auto uses every core, 0 runs in this process.
TEST_WORKERS ?= 2
test: $(VENV)/.installed
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

test-fast: $(VENV)/.installed
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m "not slow"

lint: $(VENV)/.installed
	$(PY) -m ruff check diwbench baselines studies tests

bench-sim: $(VENV)/.installed
	$(PY) -m diwbench bench sim --json out/bench_sim.json

# The PPO proof run of docs/results.md on the local GPU(s): train TASK for 4M steps, evaluate on
# the held-out slices against the path planner, time the policy. Run dir: runs/$(TASK)-proof.
# PPO_ARGS adds training options, e.g. PPO_ARGS="--batch-size 64 --num-minibatches 32".
TASK ?= Outline-Noisy-v0
RUN ?= runs/$(TASK)-proof
PPO_ARGS ?=
proof: $(VENV)/.installed
	$(PY) -m baselines.brax_ppo --task $(TASK) --num-envs 1024 --anneal-segments 2 --epochs-per-segment 1 \
		--out $(RUN) --json $(RUN)/train_summary.json $(PPO_ARGS)
	$(PY) -m diwbench export --checkpoint $(RUN) --json $(RUN)/policy.json
	$(PY) -m baselines.brax_ppo eval --checkpoint $(RUN) --split heldout \
		--json $(RUN)/eval_heldout.json --png $(RUN)/eval_heldout.png
	$(PY) -m diwbench bench policy --checkpoint $(RUN) --json $(RUN)/latency.json

# The leaderboard's records of the built-in controllers (docs/leaderboard.md) on every suite, and
# the page. One GPU takes minutes; RECORDS collects the JSON records (one file per task, suite
# and group of controllers that share a batch), LEADERBOARD_ARGS adds more records (e.g. PPO's).
RECORDS ?= docs/leaderboard/records
SUITES ?= thingi10k abc procedural-heldout
leaderboard: $(VENV)/.installed
	mkdir -p $(RECORDS)
	for s in $(SUITES); do \
	  $(PY) -m diwbench evaluate --task Outline-Noisy-v1 --suite $$s --policy width-feedback --policy flow-estimate \
	    --policy flow-oracle --env bead_mask_overlap=true --json $(RECORDS)/Outline-Noisy-v1-$$s-builtin.json --no-progress && \
	  $(PY) -m diwbench evaluate --task Infill-Noisy-v1 --suite $$s --policy flow-oracle \
	    --json $(RECORDS)/Infill-Noisy-v1-$$s-oracle.json --no-progress || exit 1; \
	done
	$(PY) -m diwbench leaderboard $(RECORDS)/*.json $(LEADERBOARD_ARGS) --md $(RECORDS)/../leaderboard.md.part \
	  --html $(RECORDS)/../index.html

clean:
	rm -rf $(VENV) $(PRINTER_TEST_VENV) out
