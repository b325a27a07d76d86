# The two commands of the README: `make demo` and `make test`. Each creates .venv on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

# Agents run under -OO (agent/cli.py): the install caches that bytecode once, so no agent
# start recompiles numpy and scipy (this machine sets PYTHONDONTWRITEBYTECODE).
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,bench]'
	site=$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])'); \
	  $(BIN)/python -OO -m compileall -q -j 2 "$$site/numpy" "$$site/scipy" "$$site/msgpack" "$$site/zenoh" "$$site/pymavlink" > /dev/null
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/uav-sim demo

test: $(STAMP)
	$(BIN)/python -m ruff check planner shared_state agent sim_harness tests benchmarks
	$(BIN)/python -m mypy
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/python -m ruff check planner shared_state agent sim_harness tests benchmarks
	$(BIN)/python -m mypy

bench: $(STAMP)
	$(BIN)/python benchmarks/planner_bench.py --quick

clean:
	rm -rf $(VENV) build *.egg-info results
