# Two entry points, each doing its own set-up on a fresh machine:
#   make paper   -- the paper scenario: RH-LF rollout, figures, metrics, comparison
#   make test    -- lint, type check and the whole test suite, in both venvs
# Ray RLlib pins gymnasium 1.2.x, so it has a venv of its own (.venv-rllib),
# where the whole suite runs again, with every extra: the project is tested
# under the main venv's gymnasium and under RLlib's.
#   make test-rllib -- create/update .venv-rllib and run the whole suite there
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
RLLIB_VENV ?= .venv-rllib
RLLIB_PY := $(RLLIB_VENV)/bin/python
RLLIB_STAMP := $(RLLIB_VENV)/.installed

.PHONY: paper test test-main test-rllib lint bench clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "torch==2.13.0"
	$(PY) -m pip install -q -e ".[render,plots,rl,torchrl,mpc,test]"
	touch $(STAMP)

$(RLLIB_STAMP): pyproject.toml
	python3 -m venv $(RLLIB_VENV)
	$(RLLIB_PY) -m pip install -q --upgrade pip
	$(RLLIB_PY) -m pip install -q "torch==2.13.0"
	$(RLLIB_PY) -m pip install -q -e ".[render,plots,rl,torchrl,rllib,mpc,test]"
	touch $(RLLIB_STAMP)

paper: $(STAMP)
	$(VENV)/bin/formation run --policy rhlf --scenario paper --out runs/paper --figures-dir docs/figures

lint: $(STAMP)
	$(VENV)/bin/ruff check formation_env baselines agents tests scripts
	$(VENV)/bin/mypy

# The main venv has no Ray: tests/test_rllib.py runs in the RLlib venv only.
test-main: $(STAMP)
	MPLBACKEND=Agg $(PY) -m pytest -q --ignore=tests/test_rllib.py

test-rllib: $(RLLIB_STAMP)
	MPLBACKEND=Agg $(RLLIB_PY) -m pytest -q

test: lint test-main test-rllib

# The peers (MPE2, VMAS) are the optional `bench` extra, installed on first use.
$(VENV)/.bench-installed: $(STAMP)
	$(PY) -m pip install -q "torch==2.13.0" -e ".[bench]"
	touch $@

bench: $(VENV)/.bench-installed
	$(PY) scripts/benchmark.py

clean:
	rm -rf $(VENV) $(RLLIB_VENV) runs
