# Two entry points for a fresh machine with Python 3.10+ and pip:
#   make demo   - create/reuse .venv, install, run the demo experiment (synthetic data, train, test)
#   make test   - create/reuse .venv, install, run the test suite (what CI runs)
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.cariface-installed

.PHONY: demo test test-all bench venv clean-venv

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first, on its own: users with a GPU may pre-install the build that fits their CUDA.
	$(PY) -c "import torch, torchvision" 2>/dev/null || $(PY) -m pip install --quiet torch torchvision
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m cariface.train +experiment=demo

test: $(STAMP)
	CARIFACE_TEST_DOWNLOAD=1 $(PY) -m pytest -q

test-all: $(STAMP)
	CARIFACE_TEST_DOWNLOAD=1 $(PY) -m pytest -q -m "slow or not slow"

bench: $(STAMP)
	$(PY) benchmarks/bench_solve.py
	$(PY) benchmarks/bench_fit.py
	$(PY) benchmarks/bench_synth.py
	$(PY) benchmarks/bench_train_step.py

clean-venv:
	rm -rf $(VENV)
