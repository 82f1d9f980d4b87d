# softtrack: the README's two commands are `make demo` and `make test`; each sets itself up.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test test-slow bench assets clean-venv

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --disable-pip-version-check -q -e '.[test]'
	touch $(STAMP)

assets: $(STAMP)
	$(BIN)/softtrack assets --fetch

demo: assets
	$(BIN)/softtrack demo --force

# the suite's outcome as JUnit XML, for `softtrack study --tests-result .test-results/default.xml`
test: assets
	$(BIN)/ruff check src tests benchmarks scripts
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -m "not slow" -q --junitxml=.test-results/default.xml

test-slow: assets
	$(BIN)/python -m pytest -m slow -q --junitxml=.test-results/slow.xml

bench: assets
	$(BIN)/python benchmarks/run_all.py

clean-venv:
	rm -rf $(VENV)
