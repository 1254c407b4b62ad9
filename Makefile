# quadmpc: the user's verbs. Every target sets up .venv on a fresh machine first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
QUADMPC := $(VENV)/bin/quadmpc
STAMP := $(VENV)/.installed

.PHONY: setup demo design test clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,plots]'
	touch $(STAMP)

design: setup
	$(QUADMPC) design --out results/design

demo: setup
	$(QUADMPC) demo

test: setup
	$(PY) -m pytest -q

clean:
	rm -rf build results
