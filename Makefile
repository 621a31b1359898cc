# Two entry points, each doing its own set-up on a fresh machine:
#   make paper   -- the paper scenario: RH-LF rollout, figures, metrics, comparison
#   make test    -- lint, type check and the whole test suite
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: paper test lint bench clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "torch==2.13.0"
	$(PY) -m pip install -q -e ".[render,plots,rl,test]"
	touch $(STAMP)

paper: $(STAMP)
	$(VENV)/bin/formation run --policy rhlf --scenario paper --out runs/paper --figures-dir docs/figures

lint: $(STAMP)
	$(VENV)/bin/ruff check formation_env baselines agents tests scripts
	$(VENV)/bin/mypy

test: lint
	MPLBACKEND=Agg $(PY) -m pytest -q

bench: $(STAMP)
	$(PY) scripts/benchmark.py

clean:
	rm -rf $(VENV) runs
