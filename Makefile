# Two commands set up and run everything on a fresh machine:
#   make demo   - the main job: simulated vehicle, MQTT broker, agent, injected events
#   make test   - the whole test suite (installs mosquitto from apt if missing)
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: demo test install bench bench-agent clean

$(BIN)/umca: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(BIN)/umca

install: $(BIN)/umca

demo: install
	$(BIN)/umca demo

test: install
	@command -v mosquitto >/dev/null || ( apt-get update -qq && apt-get install -y -qq mosquitto )
	$(BIN)/python -m pytest -q

# The peer pipeline (extremitypathfinder pins numpy<2) lives in its own venv, never in ours.
PEERS ?= .venv-peers

bench: install
	@test -f $(PEERS)/.installed || ( $(PY) -m venv $(PEERS) \
	  && $(PEERS)/bin/pip install --quiet --upgrade pip \
	  && $(PEERS)/bin/pip install --quiet 'extremitypathfinder[numba]' 'numpy<2' shapely ortools pyyaml \
	  && touch $(PEERS)/.installed ) \
	  || echo "make bench: could not set up $(PEERS); the benchmark reports the peer pipeline as not run"
	$(BIN)/python benchmarks/planning_bench.py

# In-flight replanning (pure, ~10 s) and the real agent end to end (mosquitto + both simulated flavours, ~2.5 min).
bench-agent: install
	$(BIN)/python benchmarks/replan_bench.py && $(BIN)/python benchmarks/agent_bench.py

clean:
	rm -rf $(VENV) build *.egg-info
