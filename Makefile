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
	$(BIN)/softtrack demo

test: assets
	$(BIN)/python -m pytest -m "not slow" -q

test-slow: assets
	$(BIN)/python -m pytest -m slow -q

bench: assets
	$(BIN)/python benchmarks/run_all.py

clean-venv:
	rm -rf $(VENV)
