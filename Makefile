# Quick start (see README.md): `make demo` and `make test` each set up .venv first.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test setup lint docs clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/rig demo --out out/demo

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

# The checks .ci/run makes after the tests: style, formatting, the import contracts and the types
# (all configured in pyproject.toml), and that docs/cli.md's reference matches the parsers.
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports
	$(VENV)/bin/mypy
	$(VENV)/bin/python docs/cli_reference.py --check

# Regenerate the reference part of docs/cli.md from the command's parsers.
docs: $(STAMP)
	$(VENV)/bin/python docs/cli_reference.py

clean:
	rm -rf out build *.egg-info
