# Two commands do all the set-up on a fresh machine:
#   make run    the paper's scenario 4 with the VO-MPC, plots and animation under results/main/
#   make test   the whole test suite
# The virtual environment is created on first use, from this project's own files.

VENV    ?= .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
# PyTorch's CPU build: a wheel for this machine lies in /opt/wheels; asking for it by version
# before anything else stops stable-baselines3 from pulling a multi-GB CUDA build.
TORCH   ?= torch==2.13.0
WHEELS  := $(wildcard /opt/wheels)
PIP     := $(PY) -m pip install --disable-pip-version-check $(if $(WHEELS),--find-links $(WHEELS))
PYTEST_WORKERS ?= 2
RUN_POLICY ?= vo-mpc

.PHONY: run test lint bench reproduce compare clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) --upgrade pip
	$(PIP) "$(TORCH)"
	$(PIP) -e ".[all]"
	touch $@

run: $(STAMP)
	$(PY) scripts/run.py --policy $(RUN_POLICY) --scenario paper4 --out results/main

test: $(STAMP)
	$(PY) -m pytest -n $(PYTEST_WORKERS) tests

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(PY) scripts/benchmark.py all

reproduce: $(STAMP)
	$(PY) scripts/reproduce_paper.py --workers 2

clean:
	rm -rf $(VENV) results .pytest_cache .hypothesis
