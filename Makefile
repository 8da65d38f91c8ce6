# tsa-jax: `make demo` and `make test` work on a fresh machine (they create .venv).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-all bench lint format firmware clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,dev]'
	touch $(STAMP)

# demo_out is emptied first: no plot of an earlier run (say, of a correction this
# run did not fit) is left beside the new ones.
demo: $(STAMP)
	rm -rf demo_out
	$(PY) -m identification diagnose examples/example.csv -o demo_out/report.json --plots demo_out

# The real-time HIL loops run alone, after the rest: beside the compiling
# workers they missed deadlines now and then (three in session 8; two in
# session 17, once the suite's faster fits left them beside other compiles).
test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadgroup -m "not slow and not realtime"
	$(PY) -m pytest -q -m "realtime and not slow"

test-all: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadgroup -m "not realtime"
	$(PY) -m pytest -q -m realtime

bench: $(STAMP)
	$(PY) experiments/bench_sim.py

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

# The rig firmware (hil/firmware) with avr-gcc; needs gcc-avr avr-libc arduino-core-avr.
firmware:
	$(MAKE) -C hil/firmware

clean:
	rm -rf $(VENV) demo_out .pytest_cache hil/firmware/build hil/simavr/build
