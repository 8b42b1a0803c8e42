# Quick start: `make demo` flies the default formation, `make test` runs the test suite (what CI runs),
# `make check` lint and the fast tier (no wall-clock flights, no child processes, no browser) on every change.
# Each creates .venv with the machine's python3 on first use, installs the project there and compiles its numba
# kernels into the user's cache (`gcs warmup`); check, test and bench add the tests' tools to the venv. Only
# `make test` installs anything outside them (chromium, for the browser tests).
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
DEV_STAMP := $(VENV)/.installed-dev

.PHONY: demo check test bench clean

# the web console's browser tests drive Debian's chromium through Playwright (never a downloaded browser):
# `make test` installs it when missing and we are root with apt-get; otherwise a note, and those tests skip saying why
define CHROMIUM
if [ ! -x /usr/bin/chromium ]; then \
  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
    echo "installing Debian's chromium for the web console's browser tests (tests/test_console_*.py)"; \
    apt-get install -y chromium >/dev/null 2>&1 || \
      (apt-get update >/dev/null && apt-get install -y chromium >/dev/null); \
  else \
    echo "NOTE: /usr/bin/chromium is missing and this is not root with apt-get: install Debian's chromium" \
         "package (apt-get install chromium), or the browser tests tests/test_console_*.py skip"; \
  fi; \
fi
endef

# --no-compile: Python compiles a module's bytecode when it is first imported, so the install leaves the thousands of
# modules of torch and ray that nothing imports uncompiled (compiling them is much of an install's time)
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --no-compile -e .
	$(VENV)/bin/gcs warmup
	touch $(STAMP)

# what the tests and benchmarks use besides (Ray, MAVSDK, Playwright, ...), installed by the targets that run them
$(DEV_STAMP): $(STAMP)
	PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 $(VENV)/bin/python -m pip install --quiet --no-compile -e '.[dev]'
	touch $(DEV_STAMP)

demo: $(STAMP)
	$(VENV)/bin/gcs demo

FAST := not realtime and not subprocess and not browser and not slow and not px4
CORES := $(shell nproc)

# the tests off the wall clock run on every core; the real-time ones after them, alone, so that no other test's
# load delays their flights; last the PX4 SITL tier, alone and serially (its tests share PX4 instance numbers),
# against the PX4 build named by PX4_SITL_DIR (each of its tests skips saying so when there is none)
check: $(DEV_STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/python -m pytest -n $(CORES) -m "$(FAST)"

test: $(DEV_STAMP)
	@$(CHROMIUM)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/python -m pytest -n $(CORES) -m "not realtime and not px4"
	$(VENV)/bin/python -m pytest -m "realtime and not px4"
	$(VENV)/bin/python -m pytest -m px4

bench: $(DEV_STAMP)
	$(VENV)/bin/python bench/cold_start.py
	$(VENV)/bin/python bench/bench_vehicle.py
	$(VENV)/bin/python bench/bench_prediction.py
	$(VENV)/bin/python bench/bench_planning_cycle.py
	$(VENV)/bin/python bench/bench_mopso.py
	$(VENV)/bin/python bench/planning_generality.py
	$(VENV)/bin/python bench/table6.py
	$(VENV)/bin/python bench/bench_sim_bridge.py
	$(VENV)/bin/python bench/mavlink_path.py --repeats 3

clean:
	rm -rf $(VENV) out bench/results .pytest_cache
