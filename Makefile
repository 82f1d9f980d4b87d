# softtrack: the README's two commands are `make demo` and `make test`; each sets itself up.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
DEVICE ?= cpu

.PHONY: demo test coverage test-slow bench leaderboard mutate retarget assets system-deps clean-venv

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --disable-pip-version-check -q -e '.[test]'
	touch $(STAMP)

assets: $(STAMP) system-deps
	$(BIN)/softtrack assets --fetch

# Debian packages: Mesa's EGL (offscreen video rendering) and Chromium (the browser tests). Installed
# with apt-get where missing and where this user may (root); elsewhere a note, and the tests that
# need them skip with their reason.
system-deps:
	@missing=""; \
	[ -e /usr/lib/x86_64-linux-gnu/libEGL.so.1 ] || [ -n "$$(ldconfig -p 2>/dev/null | grep libEGL.so.1)" ] || missing="$$missing libegl1 libgl1-mesa-dri"; \
	command -v chromium >/dev/null 2>&1 || missing="$$missing chromium"; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing Debian packages:$$missing"; \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing) >/dev/null; \
	  else echo "note: missing Debian packages$$missing (videos or browser tests will say so)"; fi; \
	fi

demo: assets
	$(BIN)/softtrack demo --force

# Two pytest-xdist workers (tests that share an expensive fixture stay on one worker: tests/conftest.py),
# the ten slowest tests, and the suite's outcome as JUnit XML for `softtrack study --tests-result
# .test-results/default.xml`. Line coverage is `make coverage` (the same suite under pytest-cov, which
# slows it by about 40 % here, so the everyday check runs without it).
PYTEST_WORKERS ?= 2
PYTEST_DEFAULT = $(BIN)/python -m pytest -m "not slow" -q -n $(PYTEST_WORKERS) --dist loadgroup --durations=10
test: assets
	$(BIN)/ruff check src tests benchmarks scripts experiments
	$(BIN)/lint-imports
	$(PYTEST_DEFAULT) --junitxml=.test-results/default.xml

coverage: assets
	$(PYTEST_DEFAULT) --cov --cov-report= --junitxml=.test-results/coverage-run.xml
	@$(BIN)/python -m coverage json -q -o .test-results/coverage.json && \
	  echo "line coverage of src/softtrack: $$($(BIN)/python -m coverage report --format=total)% (.test-results/coverage.json)"

# The slow checks; holosoma-inference's loader runs in its own venv (.venv-holosoma): it is not in .[test]
# because it brings the robot side's pin, wandb, evdev, netifaces and zmq (docs/ecosystem.md); the retargeter in
# .venv-retarget (below: its mujoco pin differs from ours).
HOLOSOMA_VENV := .venv-holosoma
RETARGET_VENV := .venv-retarget
$(HOLOSOMA_VENV)/.installed-stamp:
	$(PYTHON) -m venv $(HOLOSOMA_VENV)
	$(HOLOSOMA_VENV)/bin/python -m pip install --disable-pip-version-check -q holosoma-inference==0.1.3
	touch $@

test-slow: assets $(HOLOSOMA_VENV)/.installed-stamp $(RETARGET_VENV)/.installed-stamp
	SOFTTRACK_HOLOSOMA_PYTHON=$(HOLOSOMA_VENV)/bin/python SOFTTRACK_RETARGET_VENV=$(CURDIR)/$(RETARGET_VENV) \
	  $(BIN)/python -m pytest -m slow -q -n $(PYTEST_WORKERS) \
	  --dist loadgroup --durations=10 --junitxml=.test-results/slow.xml

bench: assets
	$(BIN)/python benchmarks/run_all.py --device $(DEVICE)

# docs/leaderboard.md through `softtrack compare` over seeds 24-31, the planner too (WORKERS side by side); the
# evaluations stay in runs/leaderboard, so a second run only adds what is missing. The planner row takes
# 15-20 minutes per seed on one core here (about 2.3 hours for eight), the others seconds.
WORKERS ?= 1
leaderboard: assets
	$(BIN)/python scripts/leaderboard.py --workers $(WORKERS)

# Mutation testing of the modules that decide results (scripts/mutate.py, cosmic-ray; docs/testing.md): a fixed
# draw of PER_MODULE mutants per module, each against its module's own tests, in scratch copies side by side.
# About 45 minutes here with the defaults; run it before a change to those modules lands.
PER_MODULE ?= 40
MUTATE_WORKERS ?= 2
mutate: assets
	$(BIN)/python -m pip install --disable-pip-version-check -q -e '.[test,mutate]'
	$(BIN)/python scripts/mutate.py --per-module $(PER_MODULE) --workers $(MUTATE_WORKERS)

# A G1 motion retargeted from human motion by holosoma-retargeting, in its own venv (.venv-retarget: torch 2.13.0
# CPU, the package, mujoco 3.11.0: newer mujoco leaves its joints at zero), written as a clip under runs/retarget
# (scripts/retarget_holosoma.py; about 5 minutes on one core, 2 GB of venv).
$(RETARGET_VENV)/.installed-stamp:
	$(PYTHON) -m venv $(RETARGET_VENV)
	$(RETARGET_VENV)/bin/python -m pip install --disable-pip-version-check -q torch==2.13.0
	$(RETARGET_VENV)/bin/python -m pip install --disable-pip-version-check -q holosoma-retargeting==0.1.0 mujoco==3.11.0
	touch $@

retarget: assets $(RETARGET_VENV)/.installed-stamp
	$(BIN)/python scripts/retarget_holosoma.py

clean-venv:
	rm -rf $(VENV)
