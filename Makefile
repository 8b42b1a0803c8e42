# Quick start: `make demo` flies the default formation, `make test` runs the test suite.
# Both create .venv with the machine's python3 and install the project on first use.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/gcs demo

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/python -m pytest

bench: $(STAMP)
	$(VENV)/bin/python bench/bench_vehicle.py
	$(VENV)/bin/python bench/bench_prediction.py
	$(VENV)/bin/python bench/bench_planning_cycle.py
	$(VENV)/bin/python bench/bench_mopso.py
	$(VENV)/bin/python bench/planning_generality.py
	$(VENV)/bin/python bench/table6.py
	$(VENV)/bin/python bench/bench_sim_bridge.py

clean:
	rm -rf $(VENV) out bench/results .pytest_cache
