# fgloc: `make demo` and `make test` set everything up on a fresh machine.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DEMO := demo-out
export MPLBACKEND := Agg

.PHONY: setup demo test bench clean sysdeps

setup: $(STAMP)

# Open3D's import needs libusb; install it when dpkg says it is missing (CI runs as root).
sysdeps:
	@dpkg -s libusb-1.0-0 >/dev/null 2>&1 || { \
	  echo "installing libusb-1.0-0 (needed by open3d)"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null; }

$(STAMP): pyproject.toml | sysdeps
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -e '.[test]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/fgloc simulate $(DEMO)/sim --world office --route loop --seed 0
	$(VENV)/bin/fgloc localize $(DEMO)/sim/bag --method odom --out $(DEMO)/odom.tum --timing $(DEMO)/odom.timing.json
	$(VENV)/bin/fgloc evaluate $(DEMO)/sim/groundtruth.tum $(DEMO)/odom.tum --json $(DEMO)/odom.eval.json
	$(VENV)/bin/fgloc report $(DEMO)/sim/groundtruth.tum $(DEMO)/odom.tum --map $(DEMO)/sim/map.yaml --out report
	@echo "report written to report/index.html"

test: $(STAMP)
	$(PY) -m pytest -q -x --durations=10

bench: $(STAMP)
	$(PY) benchmarks/run.py

clean:
	rm -rf $(DEMO) report .pytest_cache
