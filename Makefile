# The two Quickstart commands (`make demo`, `make test`) create and reuse .venv/.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: demo tune-paper test test-slow test-all reproduce lint venv clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "vhmpc_jax needs Python >= 3.11; set PYTHON=python3.11 (or newer)")'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

venv: $(STAMP)

## The main job: the paper's NSGA-II search (ipopt_tree evaluator) and a grid, IPOPT validation,
## then the evaluation scenario with the tuned rule beside N = 2/10/20 and CBF (runs/demo/REPORT.md).
demo: $(STAMP)
	$(PY) -m experiments.main_job --out runs/demo

## The paper's search alone (population 50, 200 generations; minutes on a 2-core CPU).
tune-paper: $(STAMP)
	$(PY) -m vhmpc_jax.tune --config configs/tune/paper.toml --out runs/tune-paper --resume

## The default test suite (slow tests excluded), one worker per core up to 4 (pytest-xdist):
## 9 to 12 min on the 2-core development machines on 2026-12-19, 19 min in one slow hour (the README's Tests section; the hour matters).
## Tests marked xdist_group compile the same programs and share a worker. A plain `pytest` runs it in one process.
test: $(STAMP)
	$(PY) -m pytest -n auto --maxprocesses 4 --dist loadgroup

## Only the slow tests (real-time closed loops, a wall-clock deploy, the kill-and-resume runs; 11 min on 2026-12-19).
test-slow: $(STAMP)
	$(PY) -m pytest -m slow

test-all: $(STAMP)
	$(PY) -m pytest -m "slow or not slow"

## Every paper figure and Table 1 (real-time mode: about 40 minutes), with runs/paper/REPORT.md.
reproduce: $(STAMP)
	$(PY) -m experiments.reproduce_paper --solver ipopt --out runs/paper

lint: $(STAMP)
	$(PY) -m ruff check vhmpc_jax experiments tests
	$(PY) -m ruff format --check vhmpc_jax experiments tests

clean:
	rm -rf $(VENV) runs .pytest_cache
