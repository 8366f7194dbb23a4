# Every target installs what it needs into .venv/ on first use, so a fresh clone needs
# nothing but `make test` or `make demo`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
EXTRAS ?= dev,cpu
SCALE  ?= cpu
KITTI_RAW  ?=
KITTI_ODOM ?=
# A finished training run for table1/table2/figures to evaluate instead of training one
# (e.g. RUN=runs/demo/run after `make demo`).
RUN ?=
# DRY_RUN=1: check the data against the split lists and print the planned runs with an
# estimated time (from results/bench.json), train nothing.
DRY_RUN ?=
# Intrinsics heads of make intrinsics-study: fc (the paper's; the default) and/or per_sequence,
# e.g. HEADS="fc per_sequence" trains and reports both on the same drives and seeds (twice
# the runs and the time).
HEADS ?= fc
XARGS = $(if $(KITTI_RAW),--kitti-raw $(KITTI_RAW)) $(if $(DRY_RUN),--dry-run)
PYTEST_ARGS ?=

.PHONY: install test test-all demo reliability bench bench-quick table1 table2 intrinsics-study intrinsics-recovery observability-check loss-curves figures experiments clean

$(STAMP): setup.cfg pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[$(EXTRAS)]"
	touch $(STAMP)

install: $(STAMP)

## The test command (CI runs exactly this): everything but the tests marked slow, 5.6-7.75
## minutes on a noisy 2-core AMD EPYC (2026-12-24, e42083f / 3ed5ca5) plus about 1.0-1.2 for the install. The slow ones (end-to-end learning,
## the bench at toy sizes, two real worker processes, the reliability suite's quick form)
## run in test-all.
test: $(STAMP)
	$(PY) -m pytest -q -m "not slow" $(PYTEST_ARGS)

## Every test, the slow end-to-end checks included.
test-all: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_ARGS)

## The main command: synthetic data -> train (cpu preset) -> evaluate -> export -> infer -> report.
demo: $(STAMP)
	$(PY) experiments/demo.py --out runs/demo

## Faults and bad input (issue 12): SIGKILL soak, damaged checkpoints, a full disk (a small
## tmpfs when run as root, else injected ENOSPC), NaN/Inf, fuzzed parsers, bad inference
## inputs -> results/reliability.json and results/reliability.md.
reliability: $(STAMP)
	$(PY) experiments/reliability.py --out results

bench: $(STAMP)
	$(PY) tools/bench.py --json results/bench.json
	$(PY) tools/bench_deploy.py --size cpu --size paper --repeats 20 --json results/bench_deploy.json

bench-quick: $(STAMP)
	$(PY) tools/bench.py --json results/bench_quick.json --quick

table1: $(STAMP)
	$(PY) experiments/table1.py --scale $(SCALE) $(XARGS) $(if $(RUN),--run $(RUN))

table2: $(STAMP)
	$(PY) experiments/table2.py --scale $(SCALE) $(XARGS) $(if $(RUN),--run $(RUN)) $(if $(KITTI_ODOM),--kitti-odom $(KITTI_ODOM))

intrinsics-study: $(STAMP)
	$(PY) experiments/intrinsics_study.py --scale $(SCALE) $(XARGS) --heads $(HEADS)

## The intrinsics verdict against what was learned: turning vs straight synthetic footage,
## cpu preset (results/observability_check.md).
observability-check: $(STAMP)
	$(PY) experiments/observability_check.py --out results

## Three synthetic cameras (KITTI-like, wide, narrow), each trained from intrinsics >= 30 %
## off: initial -> learned -> truth (results/intrinsics_recovery.md).
intrinsics-recovery: $(STAMP)
	$(PY) experiments/intrinsics_recovery.py --out results

loss-curves: $(STAMP)
	$(PY) experiments/loss_curves.py --scale $(SCALE) $(XARGS)

## Qualitative depth figure (paper Fig. 4 analogue) from the Table I model.
figures: $(STAMP)
	$(PY) experiments/figures.py --scale $(SCALE) $(XARGS) $(if $(RUN),--run $(RUN))

experiments: table1 table2 intrinsics-study loss-curves figures

clean:
	rm -rf runs results .pytest_cache
