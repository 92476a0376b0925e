# stlsynth: `make test` and `make demo` work on a fresh machine (they install what is missing).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: install test test-slow test-explore demo bench bench-noise bench-cases clean

$(PY):
	$(PYTHON) -m venv $(VENV)

# torch first, pinned: this machine has a local CPU wheel for 2.13.0; a bare `torch`
# requirement would otherwise pull a multi-GB CUDA build.
$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest

test-slow: $(STAMP)
	$(PY) -m pytest -m slow

# Random hypothesis examples (tests/conftest.py's `explore` profile): SEED=N replays a run,
# FACTOR scales each test's max_examples.  `make test` stays deterministic.
SEED   ?= $(shell date +%s)
FACTOR ?= 5
test-explore: $(STAMP)
	HYPOTHESIS_PROFILE=explore HYPOTHESIS_EXPLORE_FACTOR=$(FACTOR) \
	  $(PY) -m pytest -m hypothesis --hypothesis-seed=$(SEED) -p no:cacheprovider

demo: $(STAMP)
	bash examples/demo.sh $(VENV)

bench: $(STAMP)
	$(PY) bench/monitor.py
	$(PY) bench/semantics.py
	$(PY) bench/rollout.py
	$(PY) bench/fast_path.py
	$(PY) bench/verify_speed.py
	$(PY) bench/train_cases.py --cases dubins_10,dubins_50,dubins_100,dubins_500,dubins_1000

bench-noise: $(STAMP)
	$(PY) bench/noise_robustness.py

bench-cases: $(STAMP)
	$(PY) bench/train_cases.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis demo-out
