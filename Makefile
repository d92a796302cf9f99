# motionnet-pl: `make install` then `make test`; `make train` runs the embedded default job.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
CONSTRAINTS ?= constraints-cpu.txt
PIP_FLAGS := $(if $(CONSTRAINTS),-c $(CONSTRAINTS),)

.PHONY: install test test-slow lint format bench train clean wheel

install:
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip
	$(BIN)/python -m pip install $(PIP_FLAGS) -e ".[dev]"
	$(BIN)/python -m pip install --no-deps --config-settings editable_mode=compat -e plugins

# Two workers (pytest-xdist); the tests of the one trained smoke home share a worker.
test:
	$(BIN)/python -m pytest -m "not slow" -q -n 2 --dist loadgroup

test-slow:
	$(BIN)/python -m pytest -m slow -q -n 2 --dist loadgroup

lint:
	$(BIN)/ruff check src tests plugins
	$(BIN)/ruff format --check src tests plugins

format:
	$(BIN)/ruff format src tests plugins
	$(BIN)/ruff check --fix src tests plugins

# Each script replaces its own marked region of BENCHMARKS.md; notes outside stay.
bench:
	$(BIN)/python scripts/bench.py --merge BENCHMARKS.md
	$(BIN)/python scripts/bench_perf.py --merge BENCHMARKS.md
	$(BIN)/python scripts/bench_deploy.py --merge BENCHMARKS.md

.PHONY: bench-perf
bench-perf:
	$(BIN)/python scripts/bench_perf.py --out BENCHMARKS_perf.md

train:
	$(BIN)/motionnet-train experiment=default

# A wheel carrying the configs (conf/ becomes motionnet_pl/conf) in dist/.
wheel:
	$(BIN)/python -m pip wheel --no-deps --no-build-isolation -w dist .

clean:
	rm -rf runs data_cache outputs multirun .pytest_cache build dist
