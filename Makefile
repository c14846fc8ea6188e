# Set-up and the two entry points of README.md. Each target installs what it needs first.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
# Foxglove's own WebSocket client, for tests/percept/test_view_node.py (Node.js and npm)
NODE_STAMP := tests/foxglove_node/node_modules/.installed-stamp

.PHONY: run test lint bench

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

$(NODE_STAMP): tests/foxglove_node/package-lock.json
	cd tests/foxglove_node && npm ci --no-audit --no-fund --loglevel=error
	touch $(NODE_STAMP)

run: $(STAMP)
	$(VENV)/bin/percept run --workers

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: $(STAMP) $(NODE_STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -n 2

bench: $(STAMP)
	$(PY) bench/run_all.py
