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
# DAQP (the planner's QP solver) rebuilt from its source release for this CPU: its generic PyPI
# wheel solves the VO-MPC's softened QPs about 2x slower (README, Speed). NATIVE_DAQP=0 keeps
# the wheel; a failed build keeps it too, with a warning. The venv is not portable to other CPUs.
NATIVE_DAQP ?= 1
DAQP_STAMP := $(VENV)/.daqp-native

.PHONY: run test lint bench reproduce compare clean venv

venv: $(DAQP_STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) --upgrade pip
	$(PIP) "$(TORCH)"
	$(PIP) -e ".[all]"
	touch $@

$(DAQP_STAMP): $(STAMP)
ifeq ($(NATIVE_DAQP),1)
	CFLAGS="-O3 -march=native" $(PIP) --no-deps --force-reinstall --no-binary daqp \
		"daqp==$$($(PY) -c 'import importlib.metadata as m; print(m.version("daqp"))')" \
		|| echo "warning: building DAQP for this CPU failed; the generic wheel stays"
endif
	touch $@

run: $(DAQP_STAMP)
	$(PY) scripts/run.py --policy $(RUN_POLICY) --scenario paper4 --out results/main

test: $(DAQP_STAMP)
	$(PY) -m pytest -n $(PYTEST_WORKERS) tests

lint: $(DAQP_STAMP)
	$(VENV)/bin/ruff check .

bench: $(DAQP_STAMP)
	$(PY) scripts/benchmark.py all

reproduce: $(DAQP_STAMP)
	$(PY) scripts/reproduce_paper.py --workers 2

compare: $(DAQP_STAMP)
	$(PY) scripts/compare.py --workers 2

clean:
	rm -rf $(VENV) results .pytest_cache .hypothesis
