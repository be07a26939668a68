# One command each: `make eval` (set up + run the main job), `make test` (set up + test suite).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: eval test setup preview clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

eval: $(STAMP)
	$(PY) run_eval.py --out results/default --workers 2

preview: $(STAMP)
	$(PY) -m clgo_env.preview --out results/preview.png

test: $(STAMP)
	$(PY) -m pytest

clean:
	rm -rf $(VENV) results
