# stlsynth: `make test` and `make demo` work on a fresh machine (they install what is missing).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
RAY_STAMP := $(VENV)/.installed-ray

.PHONY: install install-ray test test-slow test-explore lint demo clean bench bench-quick bench-monitor bench-semantics \
	bench-rollout bench-fast bench-verify bench-cases bench-faithful bench-reliability bench-tie \
	bench-multi-dubins bench-ablation-dubins bench-ablation-quad bench-portfolio bench-noise bench-scale bench-tune \
	bench-reproducible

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

# the optional Ray backend (`--backend ray`); `make install` and `make test` work without it
$(RAY_STAMP): $(STAMP)
	$(PY) -m pip install --quiet -e '.[dev,ray]'
	touch $(RAY_STAMP)

install-ray: $(RAY_STAMP)

# --durations: the slowest tests in every CI log, so a slow-down shows where it is
test: $(STAMP)
	$(PY) -m pytest --durations=15

# ruff (pyflakes, bugbear, isort, pyupgrade, complexity) and mypy, configured in pyproject.toml
lint: $(STAMP)
	$(PY) -m ruff check stlsynth tests bench
	$(PY) -m mypy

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

# One target per table of docs/results.md; each writes its table to $(BENCH_OUT)/<target>.md.
# Timings are only comparable when taken on an idle machine: the header line of each script
# records the machine and its load average.  `make bench` runs the quick (seconds-to-minutes)
# ones; the training tables take hours with their default 8 report seeds (100-107).
BENCH_OUT ?= runs/bench
BENCH    := mkdir -p $(BENCH_OUT) && $(PY) bench

bench: bench-monitor bench-semantics bench-rollout bench-fast bench-verify

# every script end to end in its smoke-test mode (a few minutes; the numbers mean nothing)
bench-quick: $(STAMP)
	$(BENCH)/monitor.py --quick
	$(BENCH)/semantics.py --quick
	$(BENCH)/rollout.py --quick
	$(BENCH)/fast_path.py --quick
	$(BENCH)/verify_speed.py --quick
	$(BENCH)/train_cases.py --quick --mode shipped
	$(BENCH)/train_cases.py --quick --mode faithful
	$(BENCH)/reliability.py --quick
	$(BENCH)/ablations.py --quick
	$(BENCH)/portfolio.py --quick
	$(BENCH)/noise_robustness.py --quick
	$(BENCH)/reproducible.py --quick

bench-monitor: $(STAMP)
	$(BENCH)/monitor.py --markdown $(BENCH_OUT)/$@.md
bench-semantics: $(STAMP)
	$(BENCH)/semantics.py --markdown $(BENCH_OUT)/$@.md
bench-rollout: $(STAMP)
	$(BENCH)/rollout.py --markdown $(BENCH_OUT)/$@.md
bench-fast: $(STAMP)
	$(BENCH)/fast_path.py --markdown $(BENCH_OUT)/$@.md
bench-verify: $(STAMP)
	$(BENCH)/verify_speed.py --markdown $(BENCH_OUT)/$@.md

# case studies, shipped settings (tuned; beyond the paper), seeds 100-107, cold + warm wall-clock
bench-cases: $(STAMP)
	$(BENCH)/train_cases.py --mode shipped --markdown $(BENCH_OUT)/$@.md
# like for like with the paper: --faithful, the paper's initial weights and N1, seeds 100-107
bench-faithful: $(STAMP)
	$(BENCH)/train_cases.py --mode faithful --markdown $(BENCH_OUT)/$@.md
# shipped vs --faithful across seeds 100-107 on every case study
bench-reliability: $(STAMP)
	$(BENCH)/reliability.py --tasks dubins_10,dubins_50,dubins_100,dubins_500,dubins_1000,quad_landing,multi_dubins10,quad12_hoops \
		--modes default,faithful --markdown $(BENCH_OUT)/$@.md
# the tie-mode table, cap 3000: the paper's algorithm, tie 0.1 alone (quad12_hoops: at lr 1e-3;
# quad_landing: at lr 3e-3, all 9 states), and the shipped settings
bench-tie: $(STAMP)
	$(BENCH)/reliability.py --tasks quad12_hoops,quad_landing --cap 3000 \
		--modes faithful,ties.tolerance=0.1+ties.limit=10+gradient_backoff=false+guard.enabled=false,default \
		--markdown $(BENCH_OUT)/$@.md
# multi_dubins10 against the paper's run: as shipped (the paper's N1 = 30), the reference's 37
# pairs, N1 = 60 and 120
bench-multi-dubins: $(STAMP)
	$(BENCH)/reliability.py --tasks multi_dubins10 --cap 4000 \
		--modes default,spec=bench/reference_specs/multi_dubins10_37pairs.stl,N1=60,N1=120 \
		--markdown $(BENCH_OUT)/$@.md
bench-ablation-dubins: $(STAMP)
	$(BENCH)/ablations.py --table dubins --markdown $(BENCH_OUT)/$@.md
bench-ablation-quad: $(STAMP)
	$(BENCH)/ablations.py --table quad --markdown $(BENCH_OUT)/$@.md
bench-portfolio: $(STAMP)
	$(BENCH)/portfolio.py --markdown $(BENCH_OUT)/$@.md
bench-noise: $(STAMP)
	$(BENCH)/noise_robustness.py --markdown $(BENCH_OUT)/$@.md
# local processes vs Ray on the same cores (verify M = 10^6, train --restarts 8, a 2 x 8 sweep)
bench-scale: $(RAY_STAMP)
	$(BENCH)/scale.py --markdown $(BENCH_OUT)/$@.md
# Ray Tune vs the plain Ray tasks `sweep` uses, on bench-scale's 2 x 8 grid (Tune brings pandas and pyarrow)
bench-tune: $(RAY_STAMP)
	$(PY) -m pip install --quiet 'ray[tune]>=2.40,<3'
	$(BENCH)/tune.py --markdown $(BENCH_OUT)/$@.md

# reproducible mode (--reproducible) vs native: cost per iteration and per kernel, histories (~10 min)
bench-reproducible: $(STAMP)
	$(BENCH)/reproducible.py --markdown $(BENCH_OUT)/$@.md

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis .mypy_cache .ruff_cache demo-out
