# Two commands set up and run everything on a fresh machine:
#   make demo   - the main job: simulated vehicle, MQTT broker, agent, injected events
#   make test   - the whole test suite (installs mosquitto from apt if missing)
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: demo test install bench clean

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

bench: install
	$(BIN)/python benchmarks/planning_bench.py

clean:
	rm -rf $(VENV) build *.egg-info
