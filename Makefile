# hibridge: two commands on a fresh machine.
#   make demo   simulate the default data and run the main job
#   make test   run every test
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first, pinned: this wheel is on the machine's disk; anything else is a multi-GB download
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/hibridge demo

# One pytest-xdist worker per core (at most 4), whole test files per worker so a module's
# fixtures are built once. The schemathesis fuzz runs in its own process afterwards: its seven
# cases share one node id, which xdist would run once instead of seven times (pytest 9.2 builds
# an item's id from its callspec, and schemathesis 4.32's items have none; their names differ).
FUZZ := tests/test_service_fuzz.py
test: $(STAMP)
	$(PY) -m pytest -q -n auto --maxprocesses 4 --dist loadfile --no-loadscope-reorder --ignore=$(FUZZ)
	$(PY) -m pytest -q $(FUZZ)

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks

bench: $(STAMP)
	for b in features data_io models baselines runtime service explain_latency protocol; do \
		echo "== benchmarks/$$b.py"; $(PY) benchmarks/$$b.py || exit 1; done

clean-venv:
	rm -rf $(VENV)
