# The two commands a new user needs: `make demo` and `make test`. Both set up .venv/ first.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
SITE ?= demo
CONFIG ?= config/sites/$(SITE).yaml
ARGS ?=
export SCANFLOW_DATA ?= $(abspath ../shared/data)

.PHONY: setup system-deps demo run site test test-slow test-all lint clean

setup: system-deps $(VENV)/.installed viewer/node_modules/.installed

# open3d needs libusb-1.0 even headless; a new Debian machine lacks it (CONVENTIONS.md).
system-deps:
	@if ! /sbin/ldconfig -p | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0; \
	  else \
	    echo "scanflow: install the system package libusb-1.0-0 (sudo apt-get install libusb-1.0-0), then rerun"; exit 1; \
	  fi; \
	fi

$(VENV)/.installed: pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade "pip==26.3"
	$(BIN)/pip install --quiet -r requirements.lock
	$(BIN)/pip install --quiet --no-deps -e .
	touch $@

# The deposit's web viewer ships three.js from the npm registry (viewer/package-lock.json pins it;
# docs/viewer.md says why 0.147.0); `npm ci` installs exactly the locked version.
viewer/node_modules/.installed: viewer/package.json viewer/package-lock.json
	@command -v npm >/dev/null || { \
	  echo "scanflow: npm not found: install Node.js 18+ with npm (Debian: apt-get install nodejs npm), then rerun"; \
	  exit 1; }
	npm ci --prefix viewer --no-audit --no-fund --loglevel=error
	touch $@

demo: setup
	$(MAKE) --no-print-directory run SITE=demo

# CONFIG: a site file kept anywhere (with the team's data, say); results still go to results/<site id>/.
run: setup
	@test -f "$(CONFIG)" || { echo "scanflow: no site config $(CONFIG)"; exit 1; }
	@# scanflow's safe loader first: Snakemake would run the Python of a `__use_yte__` template (docs/reliability.md)
	$(BIN)/python -m scanflow.config "$(CONFIG)"
	$(BIN)/snakemake --configfile "$(CONFIG)" $(ARGS)

# A site file from a folder of raw files: make site FROM=/data/villa SITE=villa -> config/sites/villa.yaml
site: setup
	@test -n "$(FROM)" || { echo "scanflow: give the folder: make site FROM=<folder> SITE=<id>"; exit 1; }
	$(BIN)/python -m scanflow.site_folder "$(FROM)" --site "$(SITE)"

# `make test`: the fast suite a newcomer runs (target: 12 minutes after set-up on 2 cores). Markers decide
# what is slow (pyproject.toml), so a test keeps living beside the code it tests. `make test-slow` runs
# the rest (SLURM, the stage image, kill-and-resume, determinism, fuzzing, the big simulated sites);
# `make test-all` runs both in one session. The 25 slowest tests are listed at the end: the time is watched.
test: setup
	$(BIN)/pytest -m "not slow" --durations=25

test-slow: setup
	$(BIN)/pytest -m slow --durations=25

test-all: setup
	$(BIN)/pytest --durations=25

lint: setup
	$(BIN)/snakefmt --check Snakefile stages/rules
	$(BIN)/snakemake --lint --configfile config/sites/demo.yaml

clean:
	rm -rf results .snakemake
