# ins_gnss_fusion: the two commands a user needs are `make demo` and `make test`.
# Both create $(VENV) when it is missing and install the package into it (editable, with the
# ros-jazzy-* wheels from PyPI as the `ros` extra), then run.

VENV ?= .venv
PYTHON ?= python3

# Every command that starts DDS stays on this machine. Unless the caller chose a domain
# (`ROS_DOMAIN_ID=7 make test`), the tests and `ins-gnss-fusion replay` each pick their own
# from their process id, so parallel runs do not see each other.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST

INSTALLED := $(VENV)/.installed

.PHONY: all setup test check demo bench clean distclean

all: test

setup: $(INSTALLED)

$(INSTALLED): setup.py setup.cfg package.xml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --upgrade pip
	$(VENV)/bin/python -m pip install -e '.[ros,test]'
	touch $@

# make test: the whole suite (the one CI runs), spread over the machine's cores by
# pytest-xdist (each worker on a DDS domain of its own, test/conftest.py). make check: the
# fast tier for the edit loop, unit and engine tests without a ROS graph (marker graph) or a
# whole-drive run (marker slow).
PYTEST_WORKERS ?= auto

test: $(INSTALLED)
	$(VENV)/bin/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile

check: $(INSTALLED)
	$(VENV)/bin/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile -m "not graph and not slow"

# The main job: convert the Turin dataset to a bag, replay it through the live ROS 2 graph
# with the paper's seven GNSS outages and write results/turin/.
demo: $(INSTALLED)
	$(VENV)/bin/ins-gnss-fusion demo --out results/turin --force

# Benchmarks print figures; they are not part of the pass/fail suite.
bench: $(INSTALLED)
	@set -e; found=0; \
	for f in bench/*.py; do \
	  [ -e "$$f" ] || continue; \
	  case "$$(basename "$$f")" in __init__.py|_*) continue;; esac; \
	  found=1; echo "== $$f"; $(VENV)/bin/python "$$f"; \
	done; \
	[ "$$found" = 1 ] || echo "no benchmarks in bench/"

clean:
	rm -rf build dist results .pytest_cache *.egg-info
	find . -path ./$(VENV) -prune -o -type d -name __pycache__ -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
