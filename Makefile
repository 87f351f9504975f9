# Thin wrappers over the abcdepth CLI.  A fresh clone needs only `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
OUT    ?= out

.PHONY: setup demo test bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@

ABCDEPTH := $(VENV)/bin/abcdepth

demo: setup
	$(ABCDEPTH) generate --profile paper --out $(OUT)/generated
	$(ABCDEPTH) verify --profile paper --steps 4000
	$(ABCDEPTH) experiments --controller c --out $(OUT)/experiments_c
	$(ABCDEPTH) experiments --out $(OUT)/experiments

test: setup
	$(PY) -m pytest

bench: setup
	$(PY) bench/run_all.py

clean:
	rm -rf $(OUT) build .pytest_cache .hypothesis *.egg-info
