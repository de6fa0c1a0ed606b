# zenfleet: `make demo` runs the main job, `make test` the tests; both create .venv on first use.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.zenfleet-installed

.PHONY: demo test test-slow test-all bench bench-smoke lint clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python -m zenfleet.robot_agent  # compile the robot core's kernels into numba's cache, once
	$(BIN)/python -m zenfleet.world_server  # and the world's (ray casting)
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/zenfleet run

test: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" -q

# Exit status 5 means "no tests selected": not a failure.
test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow -q || [ $$? -eq 5 ]

test-all: test test-slow

bench: $(STAMP)
	$(BIN)/python bench/world_step.py
	$(BIN)/python bench/episode_inprocess.py
	$(BIN)/python bench/fleet_episode.py
	$(BIN)/python bench/faults.py
	$(BIN)/python bench/viz_cost.py
	$(BIN)/python bench/train_throughput.py
	$(BIN)/python bench/grid.py
	$(BIN)/python bench/scale.py

# Every bench/*.py --quick, each checked for the JSON keys it declares (a few minutes; CI runs it).
bench-smoke: $(STAMP)
	$(BIN)/python bench/smoke.py

lint: $(STAMP)
	$(BIN)/ruff check zenfleet tests bench

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache *.egg-info
