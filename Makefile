# Two commands do all the set-up on a fresh machine with only Python 3:
#   make demo   -> creates .venv if missing, flies the stadium mission against the mock
#   make test   -> creates .venv if missing, runs ruff, mypy and the test suite
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.installed-bench

MAVSDK3 := .venv-mavsdk3
MAVSDK3_STAMP := $(MAVSDK3)/.installed

.PHONY: venv venv-mavsdk3 demo test lint typecheck pytest bench replicate clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	# the bytecode cache, as an installed wheel has it (an editable install has none, and
	# a PYTHONDONTWRITEBYTECODE environment would make every process compile again)
	$(BIN)/python -m compileall -q ibsmc_offboard sitl_mock
	touch $(STAMP)

venv: $(STAMP)

# MAVSDK-Python 3.x (gRPC System()) in a venv of its own: the tests fly the 3.x examples
# (examples/mavsdk3/) with it, the project itself needs the native 4.x binding
$(MAVSDK3_STAMP): requirements-mavsdk3.txt
	test -x $(MAVSDK3)/bin/python || $(PY) -m venv $(MAVSDK3)
	$(MAVSDK3)/bin/python -m pip install --quiet -r requirements-mavsdk3.txt
	touch $(MAVSDK3_STAMP)

venv-mavsdk3: $(MAVSDK3_STAMP)

demo: $(STAMP)
	$(BIN)/python -m ibsmc_offboard.demo --out out/demo

replicate: $(STAMP)
	$(BIN)/ibsmc-replicate --all-readings --out out/replicate

lint: $(STAMP)
	$(BIN)/ruff check ibsmc_offboard sitl_mock tests bench examples

typecheck: $(STAMP)
	$(BIN)/mypy ibsmc_offboard sitl_mock bench tests

# two workers (pytest-xdist): most of the suite's time is flights waiting on the mock's
# clock, so two run side by side on two cores; worksteal evens out the long tests
pytest: $(STAMP) $(MAVSDK3_STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist worksteal tests

test: lint typecheck pytest

# rotorpy (the SE3 baseline) is a benchmark-only dependency: the bench extra, once
$(BENCH_STAMP): $(STAMP) pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[bench]'
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(BIN)/python -m bench

clean:
	rm -rf $(VENV) $(MAVSDK3) out .pytest_cache .mypy_cache .ruff_cache
