# Two commands do all the set-up on a fresh machine with Python >= 3.11 and make:
#   make run    creates .venv, installs the project, drives scenarios/default.toml
#   make test   creates .venv, installs the project, runs the test suite
# Two more regenerate what docs/ shows:
#   make docs     the default drive's pictures and figures (docs/drive.png, docs/*.metrics.json,
#                 docs/schedules/ from drive-sim schedules,
#                 docs/recording.png where Chromium is), docs/REPORT.md from the committed sweep
#                 data, the generated figures of README.md and docs/*.md; about 4 minutes
#   make sweeps   every sweep of the paper's evaluation and beyond, full size, each publishing
#                 its summary into docs/sweeps/NAME/, then docs/REPORT.md: hours on 2 cores
#                 (an interrupted sweep resumes); `make sweeps QUICK=1`: the --quick versions
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export RERUN_ANALYTICS := 0

.PHONY: venv run test bench docs sweeps clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,compare]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/drive-sim run scenarios/default.toml --out recordings/default.rrd --metrics recordings/default.metrics.json

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

bench: $(STAMP)
	$(BIN)/drive-sim bench

docs: $(STAMP)
	$(BIN)/drive-sim run scenarios/default.toml --out recordings/default.rrd --metrics docs/default.metrics.json --quiet
	cp recordings/default.png docs/drive.png
	$(BIN)/drive-sim run docs/default_truth.toml --no-record --metrics docs/default_truth.metrics.json --quiet
	$(BIN)/drive-sim run scenarios/exposure_schedule.toml --no-record --metrics docs/exposure_schedule.metrics.json --quiet
	$(BIN)/drive-sim schedules --out docs/schedules --quiet > /dev/null
	@# (a first Chromium start can settle before the recording is drawn: one more try)
	@if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then \
		$(BIN)/python docs/screenshot.py recordings/default.rrd docs/recording.png || \
		$(BIN)/python docs/screenshot.py recordings/default.rrd docs/recording.png; \
	else echo "docs/recording.png kept: no chromium and chromedriver here (docs/README.md)"; fi
	$(BIN)/drive-sim sweep report
	$(BIN)/python docs/readme_figures.py

sweeps: $(STAMP)
	for name in $$($(BIN)/python -c 'from drive_sim.studies.sweep import SWEEPS; print(*SWEEPS)'); do \
		$(BIN)/drive-sim sweep $$name $(if $(QUICK),--quick --publish docs/sweeps) --quiet || exit $$?; \
	done
	$(BIN)/drive-sim sweep report
	$(BIN)/python docs/readme_figures.py

clean:
	rm -rf $(VENV) recordings/*.rrd
