# Two commands set up and run everything on a fresh machine:
#   make demo   - the main job: simulated vehicle, MQTT broker, agent, injected events
#   make test   - the whole test suite (installs mosquitto, and chromium for the console's browser tests,
#                 from apt if missing)
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# Test processes in parallel (pytest-xdist): two per CPU, each test handed to whichever worker is free
# (worksteal). Most of the suite waits on simulated flights at wall-clock pace: with one worker per CPU the
# 2-core machine stayed ~2/3 idle and the long flights bunched at the end (935 s); two per CPU with
# worksteal: 356 s, the flights' own durations unchanged (2026-12-22). TEST_JOBS=0: serial.
TEST_JOBS ?= $(shell echo $$(( 2 * $$(nproc 2>/dev/null || echo 1) )))
TEST_DIST ?= worksteal

.PHONY: demo test test-fast lint install wheel-check bench bench-agent bench-console bench-cli bench-coverage clean

$(BIN)/umca: pyproject.toml ground/pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ./ground -e '.[test]'
	touch $(BIN)/umca

install: $(BIN)/umca

demo: install
	$(BIN)/umca demo

test: install lint
	@command -v mosquitto >/dev/null || ( apt-get update -qq && apt-get install -y -qq mosquitto )
	@command -v chromium >/dev/null || ( apt-get update -qq && apt-get install -y -qq chromium chromium-driver )
	$(BIN)/python -m pytest -q -n $(TEST_JOBS) --dist $(TEST_DIST) --durations=15
	$(MAKE) --no-print-directory wheel-check

# The pure modules, fuzzing, the shell with fakes, the console's server and CLI: no flight, no browser.
test-fast: install lint
	@command -v mosquitto >/dev/null || ( apt-get update -qq && apt-get install -y -qq mosquitto )
	$(BIN)/python -m pytest -q -n $(TEST_JOBS) --dist $(TEST_DIST) -m "not e2e and not slow" --durations=10

# ruff under the project's configuration (pyproject.toml), at the version it is clean with (a newer
# ruff brings new rules: upgrade on purpose, not by a fresh install).
RUFF_VERSION ?= 0.17.8
lint: install
	@$(BIN)/ruff --version 2>/dev/null | grep -qx 'ruff $(RUFF_VERSION)' || $(BIN)/pip install --quiet 'ruff==$(RUFF_VERSION)'
	$(BIN)/ruff check .

# As a stranger would: the built wheels (not editable) in fresh venvs, run from an empty directory.
# The base wheel alone, as on a companion computer: the agent, nothing of the ground side, and a ground
# command says what to install. Then umca[demo] (umca-ground from the wheel built beside it): the demo.
WHEEL_CHECK ?= /tmp/umca-wheel-check
wheel-check: install
	rm -rf $(WHEEL_CHECK) && mkdir -p $(WHEEL_CHECK)/dist $(WHEEL_CHECK)/run
	$(BIN)/pip wheel --quiet --no-deps -w $(WHEEL_CHECK)/dist . ./ground
	$(BIN)/python tests/wheel_contents.py $(WHEEL_CHECK)/dist/umca-*.whl $(WHEEL_CHECK)/dist/umca_ground-*.whl
	$(PY) -m venv $(WHEEL_CHECK)/base
	$(WHEEL_CHECK)/base/bin/pip install --quiet "$$(ls $(WHEEL_CHECK)/dist/umca-*.whl)"
	cd $(WHEEL_CHECK)/run && $(WHEEL_CHECK)/base/bin/umca run --help >/dev/null \
	  && ! $(WHEEL_CHECK)/base/bin/python -c "import umca.ground" 2>/dev/null \
	  && { out="$$($(WHEEL_CHECK)/base/bin/umca console 2>&1)"; test $$? -eq 2; } \
	  && test "$$out" = "umca console: umca.ground is not installed here: pip install 'umca[console]'" \
	  && echo "wheel-check: the base wheel runs the agent and carries no ground side"
	$(PY) -m venv $(WHEEL_CHECK)/venv
	$(WHEEL_CHECK)/venv/bin/pip install --quiet --find-links $(WHEEL_CHECK)/dist "$$(ls $(WHEEL_CHECK)/dist/umca-*.whl)[demo]"
	cd $(WHEEL_CHECK)/run && ! $(WHEEL_CHECK)/venv/bin/python -c "import agent" 2>/dev/null \
	  && ! $(WHEEL_CHECK)/venv/bin/python -c "import modules" 2>/dev/null \
	  && ! $(WHEEL_CHECK)/venv/bin/python -c "import ground" 2>/dev/null \
	  && $(WHEEL_CHECK)/venv/bin/umca plan "$$($(WHEEL_CHECK)/venv/bin/python -c \
	     'import importlib.resources as r; print(r.files("umca.config") / "missions" / "complex.yaml")')" --out plan \
	  && $(WHEEL_CHECK)/venv/bin/umca demo --out out \
	  && test -s out/report.md && test -s plan/mission.plan && test -s plan/map.png \
	  && $(WHEEL_CHECK)/venv/bin/python $(CURDIR)/tests/console/wheel_check.py \
	  && echo "wheel-check: ok (umca and umca-ground from wheels, run in $(WHEEL_CHECK)/run)"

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

# Command-line start-up: cold `umca plan` over 24 seeded missions beside `python -c pass` (~1.5 min), run from
# an empty directory as a user would.
bench-cli: install
	mkdir -p /tmp/umca-bench-cli && cd /tmp/umca-bench-cli && $(CURDIR)/$(BIN)/python $(CURDIR)/benchmarks/cli_bench.py

# The operator console: page load with 2 vehicles and 100-stop plans, server CPU with 20 open pages (~1 min);
# then against a hostile network and broker: guessing rate, slowloris, memory (~1 min).
bench-console: install
	$(BIN)/python benchmarks/console_bench.py && $(BIN)/python benchmarks/console_hostile_bench.py

# Coverage planning (issue 23): 12 seeded 1 km² surveys at 2 cm/px, plan and in-flight replan times, and
# Fields2Cover on the same areas where `import fields2cover` works (~7 s without it, ~30 s with).
bench-coverage: install
	$(BIN)/python benchmarks/coverage_bench.py

clean:
	rm -rf $(VENV) build *.egg-info
