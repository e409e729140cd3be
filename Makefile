# windnav: the two commands of the README, plus the usual checks.
#   make demo   - set up .venv (first run) and fly the whole mission against the bundled emulator
#   make test   - set up .venv (first run) and run the test suite (what CI runs)
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test stress lint bench venv clean

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# CPU build of torch from local disk first: a plain "torch" pulls a multi-GB CUDA build.
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[gp,sysid,dev,campaign]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/companion demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/mypy
	# three workers on the two cores: the PX4 tests share one (xdist_group "px4"), which waits on
	# real time most of its 7 min, so two others keep both cores busy meanwhile
	$(BIN)/pytest -q -n 3 --dist loadgroup -m "not realtime_alone" --durations=25
	# the real-time MPCC lap on PX4 is scored on its clearance: alone, on a quiet machine
	$(BIN)/pytest -q -m realtime_alone

# The suite with a CPU hog on every core and SIGINT ignored (not in every CI run; must pass).
stress: $(STAMP)
	tests/stress_check.sh -q -n 2 --dist loadgroup

bench: $(STAMP)
	$(BIN)/python -m sim_autopilot.bench
	$(BIN)/python -m companion.bench
	$(BIN)/python -m companion.gp.bench
	$(BIN)/python -m companion.mpcc.bench

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
