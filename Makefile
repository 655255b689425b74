# Two entry points (see README): `make demo` runs a live session, `make test` runs the tests.
# Both create the virtual environment from the lock file on first use.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow lint bench clean system-tools

$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.lock
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/flexmlfd up world_sim/tasks/ballsort/scenarios/task1.toml

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports

# System tools the tests drive: tmux (the terminal UI test), iproute2 and openssl (network
# namespaces, TLS); installed with apt-get when missing (the tests need root anyway).
SYSTEM_TOOLS := tmux:tmux ip:iproute2 openssl:openssl

system-tools:
	@for pair in $(SYSTEM_TOOLS); do \
	  tool=$${pair%%:*}; pkg=$${pair#*:}; \
	  command -v $$tool >/dev/null 2>&1 || { apt-get update -qq && apt-get install -y -qq $$pkg; }; \
	done

test: $(STAMP) system-tools
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -m "not slow" --durations=20
	$(MAKE) test-slow

# Long end-to-end tests; pytest's exit code 5 means none are collected, which is fine.
test-slow: $(STAMP) system-tools
	$(BIN)/python -m pytest -m slow --durations=0; rc=$$?; [ $$rc -eq 0 ] || [ $$rc -eq 5 ]

# Every figure of docs/performance.md, each beside its baseline (several minutes).
bench: $(STAMP)
	$(BIN)/python benchmarks/learner_bench.py
	$(BIN)/python benchmarks/fit_bench.py
	$(BIN)/python benchmarks/messaging_bench.py
	$(BIN)/python benchmarks/hub_bench.py
	$(BIN)/python benchmarks/viewer_bench.py
	$(BIN)/python benchmarks/scale_bench.py
	$(BIN)/python benchmarks/decision_bench.py
	$(BIN)/python benchmarks/mesh_bench.py --plot docs/img/performance_mesh.png

clean:
	rm -rf $(VENV) .pytest_cache
