# The two commands of the README: `make demo` and `make test`. Each creates .venv on first use
# and installs only what it needs, once: a stamp per extra, so `make demo` then `make test`
# adds the test extra, and `make test` alone works on a fresh clone.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
DEMO_STAMP := $(VENV)/.installed-demo
TEST_STAMP := $(VENV)/.installed-test
BENCH_STAMP := $(VENV)/.installed-bench
PIP := $(BIN)/python -m pip install --quiet

.PHONY: demo test lint bench bench-test clean

# Agents run under -OO (agent/cli.py): each install caches that bytecode once, so no agent
# start recompiles numpy and scipy (this machine sets PYTHONDONTWRITEBYTECODE). pymavlink is
# compiled too where an extra installed it.
COMPILE_OO = site=$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])'); \
	dirs=; for pkg in numpy scipy msgpack zenoh cryptography pymavlink; do \
	  if [ -d "$$site/$$pkg" ]; then dirs="$$dirs $$site/$$pkg"; fi; done; \
	$(BIN)/python -OO -m compileall -q -j 2 $$dirs > /dev/null

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# The runtime dependencies and the plot extra: what `uav-sim demo` runs on.
$(DEMO_STAMP): pyproject.toml | $(BIN)/python
	$(PIP) -e '.[plot]'
	$(COMPILE_OO)
	touch $@

# What the tests need (the test extra); not the bench extra.
$(TEST_STAMP): pyproject.toml | $(BIN)/python
	$(PIP) -e '.[test]'
	$(COMPILE_OO)
	touch $@

# The baselines the planner benchmark compares against (OR-Tools, elkai): never runtime.
$(BENCH_STAMP): pyproject.toml | $(BIN)/python
	$(PIP) -e '.[bench]'
	touch $@

demo: $(DEMO_STAMP)
	$(BIN)/uav-sim demo

# Two workers for everything but the tests that assert wall-time bounds, which then run on an
# otherwise quiet machine (pytest -m serial). Both phases always run; the target fails if either did.
test: $(TEST_STAMP)
	$(BIN)/python -m ruff check planner shared_state agent sim_harness tests benchmarks
	$(BIN)/python -m mypy
	$(BIN)/python -m pytest -n 2 -m "not serial"; a=$$?; $(BIN)/python -m pytest -m serial; b=$$?; \
	  test $$a -eq 0 -a $$b -eq 0

lint: $(TEST_STAMP)
	$(BIN)/python -m ruff check planner shared_state agent sim_harness tests benchmarks
	$(BIN)/python -m mypy

bench: $(DEMO_STAMP) $(BENCH_STAMP)
	$(BIN)/python benchmarks/planner_bench.py --quick

# The tests marked `bench` (skipped by `make test` when the bench extra is absent).
bench-test: $(TEST_STAMP) $(BENCH_STAMP)
	$(BIN)/python -m pytest -m bench

clean:
	rm -rf $(VENV) build *.egg-info results
