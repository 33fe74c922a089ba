# Every target bootstraps .venv from the project's own files (requirements.lock + pyproject.toml).
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-long bench bench-peers clean warm

# The editable install of the project itself: setuptools prints an informational banner there ("be careful
# with folders in your working directory with the same name as your package"): here they are the package,
# so that build's Python warnings are silenced, for that one command only.
$(STAMP): requirements.lock pyproject.toml
	@command -v $(PY) >/dev/null 2>&1 || { echo "need $(PY) on PATH"; exit 2; }
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -r requirements.lock
	PYTHONWARNINGS=ignore $(BIN)/pip install -q --no-deps -e .
	touch $(STAMP)

# The numba kernels compile once into their on-disk cache (planner/kernels/__init__.py), so no
# user and no test pays the JIT; with the cache warm this takes about a second.
warm: $(STAMP)
	$(BIN)/python -m planner.kernels

demo: warm
	$(BIN)/adl-motion demo

test: warm
	$(BIN)/python -m pytest -m "not slow"

# Long suites (issue 8): the `slow` pytest marker (10,000 ruckig stop/connection streams, 200 random
# plans re-checked by the independent monitor, ...), then the reliability bench: >= 10,000 ruckig
# cases + 1,000 full plans, 10,000 bad requests with the service's RSS, 16 clients x 100 requests
# while an execution streams -> bench/results/reliability.json (figures in docs/RELIABILITY.md).
test-long: $(STAMP)
	$(BIN)/python -m pytest -m slow
	OMP_NUM_THREADS=1 PYTHONPATH=. $(BIN)/python -m bench.bench_reliability

bench: warm
	$(BIN)/python -m bench.run_all

clean:
	rm -rf $(VENV) demo-out
	rm -rf .venv-peers

# Side-by-side comparison with mplib and pyroboplan (issue 9): the peers live in .venv-peers, one
# environment each (mplib 0.2.1 needs numpy < 2; pyroboplan 1.3.1's pin 4.0.0 needs numpy >= 2).
PEERS := .venv-peers
PEERS_STAMP := $(PEERS)/.installed
$(PEERS_STAMP): bench/peers/requirements.txt bench/peers/requirements-pyroboplan.txt bench/peers/requirements-pyroboplan-nodeps.txt
	@command -v $(PY) >/dev/null 2>&1 || { echo "need $(PY) on PATH"; exit 2; }
	$(PY) -m venv $(PEERS)/mplib
	$(PEERS)/mplib/bin/pip install -q --upgrade pip
	$(PEERS)/mplib/bin/pip install -q -r bench/peers/requirements.txt
	$(PY) -m venv $(PEERS)/pyroboplan
	$(PEERS)/pyroboplan/bin/pip install -q --upgrade pip
	$(PEERS)/pyroboplan/bin/pip install -q -r bench/peers/requirements-pyroboplan.txt
	$(PEERS)/pyroboplan/bin/pip install -q --no-deps -r bench/peers/requirements-pyroboplan-nodeps.txt
	echo "*" > $(PEERS)/.gitignore
	touch $(PEERS_STAMP)

bench-peers: $(STAMP) $(PEERS_STAMP)
	OMP_NUM_THREADS=1 PYTHONPATH=. $(BIN)/python -m bench.peers.run
