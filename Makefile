# Two entry points, each doing its own set-up on a fresh machine:
#   make paper   -- the paper scenario: RH-LF rollout, figures, metrics, comparison
#   make test    -- lint, type check, the docs site and the whole test suite, in both venvs,
#                   and the golden episodes again under another CPU's kernels; every part
#                   runs even when one fails, and the last lines say which failed
# Ray RLlib pins gymnasium 1.2.x, so it has a venv of its own (.venv-rllib),
# where the whole suite runs again, with every extra: the project is tested
# under the main venv's gymnasium and under RLlib's.
#   make test-rllib -- create/update .venv-rllib and run the whole suite there
#   make test-core  -- a wheel of this tree in a venv of its own (.venv-core), with
#                      the core dependencies only: tests/core_install.py there
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
RLLIB_VENV ?= .venv-rllib
RLLIB_PY := $(RLLIB_VENV)/bin/python
RLLIB_STAMP := $(RLLIB_VENV)/.installed

.PHONY: paper test test-main test-emulated test-rllib test-core lint docs docs-check bench clean \
	example-benchmarl example-agilerl example-tianshou rl-clients-numbers

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "torch==2.13.0"
	$(PY) -m pip install -q -e ".[render,plots,rl,torchrl,mpc,onnx,skrl,supersuit,dataset,stats,test]"
	touch $(STAMP)

$(RLLIB_STAMP): pyproject.toml
	python3 -m venv $(RLLIB_VENV)
	$(RLLIB_PY) -m pip install -q --upgrade pip
	$(RLLIB_PY) -m pip install -q "torch==2.13.0"
	$(RLLIB_PY) -m pip install -q -e ".[render,plots,rl,torchrl,rllib,mpc,onnx,dataset,stats,test]"
	touch $(RLLIB_STAMP)

paper: $(STAMP)
	$(VENV)/bin/formation run --policy rhlf --scenario paper --out runs/paper --figures-dir docs/figures

lint: $(STAMP)
	$(VENV)/bin/ruff check formation_env baselines agents tests scripts
	$(VENV)/bin/mypy

# The main venv has no Ray: tests/test_rllib.py runs in the RLlib venv only.
# The suite runs on every core (pytest-xdist; PYTEST_WORKERS=0 runs it in one process).
PYTEST_WORKERS ?= auto
PYTEST := -m pytest -q -n $(PYTEST_WORKERS)
test-main: $(STAMP)
	MPLBACKEND=Agg $(PY) $(PYTEST) --ignore=tests/test_rllib.py

test-rllib: $(RLLIB_STAMP)
	MPLBACKEND=Agg $(RLLIB_PY) $(PYTEST)

# The base install as a user gets it (pip install formation-env): a wheel built
# from a copy of this tree's files (git's tracked and untracked, not ignored:
# no stale build/ folder), installed alone in .venv-core (its dependencies
# from the index, no extra, no pytest); tests/core_install.py checks there that
# Gymnasium's check_env (with its render check) and PettingZoo's render_test
# pass, that the install hints are the wheel's, that formation train is refused
# at once, and that the shipped gain-schedule and nmpc-distill agents evaluate
# without torch.
CORE_VENV ?= .venv-core
CORE_PY := $(CORE_VENV)/bin/python
test-core: $(STAMP)
	@test -x $(CORE_PY) || python3 -m venv $(CORE_VENV)
	rm -rf $(CORE_VENV)/wheel
	@tree=$$(mktemp -d) && \
	  { git ls-files -z --cached --others --exclude-standard | tar -cf - --null -T - | tar -xf - -C $$tree; } && \
	  $(PY) -m pip wheel -q --no-deps --no-build-isolation -w $(CORE_VENV)/wheel $$tree; \
	  status=$$?; rm -rf $$tree; exit $$status
	$(CORE_PY) -m pip uninstall -q -y formation-env
	$(CORE_PY) -m pip install -q $(CORE_VENV)/wheel/formation_env-*.whl
	cd $(CORE_VENV) && bin/python $(CURDIR)/tests/core_install.py

# The golden episodes and the reproducibility tests again, as another computer
# would compute them: conservative BLAS, numpy, libm, numba and MKL kernels and one
# thread (tests/golden/emulation.py says which variables and why). The recording
# was made with this machine's own kernels, so this is the cross-machine check.
EMULATED_TESTS := tests/test_golden.py tests/test_reproducibility.py tests/test_pipeline.py
test-emulated: $(STAMP)
	env $$($(PY) tests/golden/emulation.py) MPLBACKEND=Agg $(PY) $(PYTEST) $(EMULATED_TESTS)

# The docs site (mkdocs.yml, docs/): built strictly, so a broken link, a page
# missing from the nav or a public name without a docstring fails; `make docs`
# installs the docs extra on first use. `.venv/bin/mkdocs serve` serves it.
$(VENV)/.docs-installed: $(STAMP)
	$(PY) -m pip install -q -e ".[docs]"
	touch $@

docs: $(VENV)/.docs-installed
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

# The built site in a real headless browser (scripts/docs_check.py): every page
# loads, every image shows, every internal link and anchor exists, no console
# error, nothing fetched from outside; then the script's own tests. Chromium is
# Debian's package, installed here when absent (as root; ~3 min), Playwright
# (the docs-check extra) drives it. A part of `make test`: about 30 s with
# Chromium installed, plus about 3 min for its install on a fresh machine.
$(VENV)/.docs-check-installed: $(VENV)/.docs-installed
	$(PY) -m pip install -q -e ".[docs-check]"
	touch $@

docs-check: docs $(VENV)/.docs-check-installed
	@command -v chromium >/dev/null || { \
	  if [ "$$(id -u)" = 0 ]; then \
	    apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium; \
	  else echo "make docs-check: needs Chromium (sudo apt-get install chromium)"; exit 1; fi; }
	$(PY) scripts/docs_check.py --site site
	MPLBACKEND=Agg $(PY) -m pytest -q tests/test_docs_check.py

TEST_PARTS := lint docs docs-check test-main test-emulated test-rllib test-core
test:
	@failed=""; for part in $(TEST_PARTS); do \
	  echo "== make $$part"; \
	  $(MAKE) --no-print-directory $$part || failed="$$failed $$part"; \
	done; \
	if [ -n "$$failed" ]; then echo "make test: FAILED:$$failed (of $(TEST_PARTS))"; exit 1; fi; \
	echo "make test: every part passed ($(TEST_PARTS))"

# The peers (MPE2, VMAS) are the optional `bench` extra, installed on first use.
$(VENV)/.bench-installed: $(STAMP)
	$(PY) -m pip install -q "torch==2.13.0" -e ".[bench]"
	touch $@

bench: $(VENV)/.bench-installed
	$(PY) scripts/benchmark.py

# RL clients whose pins clash with the main venv (examples/, docs/rl_clients.md):
# each gets a venv of its own, .venv-<client>, and runs its example (not in
# CI). torch==2.13.0 goes on the same pip line as the client, or the resolver
# upgrades torch to a CUDA build. EXAMPLE_ARGS="--timesteps N" for a real run.
#   make example-benchmarl | example-agilerl | example-tianshou
EXAMPLE_CLIENTS := benchmarl agilerl tianshou
CLIENT_PKGS_benchmarl := "benchmarl==1.5.2" "torchrl<0.12"
CLIENT_PKGS_agilerl := "agilerl==2.58.0" "peft==0.22.0"
CLIENT_PKGS_tianshou := "tianshou==2.1.0"
EXAMPLE_SCRIPT_benchmarl := examples/benchmarl_mappo.py
EXAMPLE_SCRIPT_agilerl := examples/agilerl_matd3.py
EXAMPLE_SCRIPT_tianshou := examples/tianshou_ppo.py
EXAMPLE_ARGS ?=

$(EXAMPLE_CLIENTS:%=.venv-%/.installed): .venv-%/.installed: pyproject.toml
	python3 -m venv .venv-$*
	.venv-$*/bin/python -m pip install -q --upgrade pip
	.venv-$*/bin/python -m pip install -q "torch==2.13.0" $(CLIENT_PKGS_$*) -e .
	touch $@

$(EXAMPLE_CLIENTS:%=example-%): example-%: .venv-%/.installed
	.venv-$*/bin/python $(EXAMPLE_SCRIPT_$*) $(EXAMPLE_ARGS)

# Every number of docs/rl_clients.md's client table, from seeded runs of every
# example in its venv (the client venvs built first); RL_CLIENTS_ARGS="--budget
# tiny" for the smoke budgets only (a few minutes), the default runs 100,000 steps too.
RL_CLIENTS_ARGS ?=
rl-clients-numbers: $(STAMP) $(EXAMPLE_CLIENTS:%=.venv-%/.installed)
	$(PY) scripts/rl_client_numbers.py $(RL_CLIENTS_ARGS)

clean:
	rm -rf $(VENV) $(RLLIB_VENV) $(CORE_VENV) $(EXAMPLE_CLIENTS:%=.venv-%) runs site
