# Two commands do all the set-up on a fresh machine:
#   make run    the paper's scenario 4 with the VO-MPC, plots and animation under results/main/
#   make test   the whole test suite
# The virtual environment is created on first use, from this project's own files: pyproject.toml
# and the lock requirements/lock.txt (the exact versions the tests, results and models were made
# with). `make lock` refreshes the lock against the newest releases, after the tests pass on them.

VENV    ?= .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
LOCK    := requirements/lock.txt
# PyTorch's CPU build: a wheel for this machine lies in /opt/wheels; asking for it before anything
# else stops stable-baselines3 from pulling a multi-GB CUDA build. The lock pins its version.
TORCH   ?= torch==2.13.0
WHEELS  := $(wildcard /opt/wheels)
PIP_OPTS := --disable-pip-version-check $(if $(WHEELS),--find-links $(WHEELS))
PIP     := $(PY) -m pip install $(PIP_OPTS)
PYTEST_WORKERS ?= 2
RUN_POLICY ?= vo-mpc
# DAQP (the planner's QP solver) rebuilt from its source release for this CPU: its generic PyPI
# wheel solves the VO-MPC's softened QPs about 2x slower (docs/results.md). NATIVE_DAQP=0 keeps
# the wheel; a failed build keeps it too, with a warning. The venv is not portable to other CPUs.
NATIVE_DAQP ?= 1
DAQP_STAMP := $(VENV)/.daqp-native
LOCK_VENV := .venv-lock

.PHONY: run test lint bench reproduce compare clean venv lock

venv: $(DAQP_STAMP)

$(STAMP): pyproject.toml $(LOCK)
	test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) -c $(LOCK) pip setuptools wheel
	$(PIP) -c $(LOCK) torch
	$(PIP) -c $(LOCK) -e ".[all]"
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
	$(VENV)/bin/ruff format --check .

bench: $(DAQP_STAMP)
	$(PY) scripts/benchmark.py all

reproduce: $(DAQP_STAMP)
	$(PY) scripts/reproduce_paper.py --workers 2

compare: $(DAQP_STAMP)
	$(PY) scripts/compare.py --workers 2

# A fresh venv with the newest releases that pyproject.toml admits (torch: $(TORCH), the CPU
# build); the lock is rewritten only if the whole suite passes there. Review the diff, then commit.
lock:
	rm -rf $(LOCK_VENV)
	python3 -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/python -m pip install $(PIP_OPTS) --upgrade pip setuptools wheel
	$(LOCK_VENV)/bin/python -m pip install $(PIP_OPTS) "$(TORCH)"
	$(LOCK_VENV)/bin/python -m pip install $(PIP_OPTS) -e ".[all]"
	$(LOCK_VENV)/bin/python -m pytest -n $(PYTEST_WORKERS) tests
	mkdir -p $(dir $(LOCK))
	{ echo "# The exact versions vo-env is tested with: pip install -c $(LOCK) \".[all]\"."; \
	  echo "# Written by 'make lock' on $$(date -u +%Y-%m-%d), $$($(LOCK_VENV)/bin/python -V), after the suite passed."; \
	  $(LOCK_VENV)/bin/python -m pip freeze --all --exclude-editable; } > $(LOCK).tmp
	mv $(LOCK).tmp $(LOCK)
	rm -rf $(LOCK_VENV)

# Removes what the build and the runs made; tracked files (results/paper, results/compare, ...) stay.
clean:
	rm -rf $(VENV) $(LOCK_VENV) results/main .pytest_cache .hypothesis .ruff_cache
	git clean -fdX -- results 2>/dev/null || true
