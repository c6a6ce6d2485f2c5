# Two commands do all the set-up on a fresh machine with Python >= 3.11 and make:
#   make run    creates .venv, installs the project, drives scenarios/default.toml
#   make test   creates .venv, installs the project, runs the test suite
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export RERUN_ANALYTICS := 0

.PHONY: venv run test bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,compare]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/drive-sim run scenarios/default.toml --out recordings/default.rrd --metrics recordings/default.metrics.json

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/drive-sim bench

clean:
	rm -rf $(VENV) recordings/*.rrd
