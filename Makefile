# The two commands of the quick start: `make demo` and `make test`. Each creates .venv with
# Python 3.12 when it is missing or older than pyproject.toml / requirements.lock, installs arfm
# into it with the benchmark's simulator (the bench extra) and the test tools (dev), every
# dependency at the version of requirements.lock, and runs.

VENV := .venv
STAMP := $(VENV)/.installed
BIN := $(VENV)/bin

# python3.12 may be a pyenv shim that is not active; fall back to pyenv's own 3.12 install.
PYTHON312 ?= $(shell \
	for p in python3.12 $$HOME/.pyenv/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.12; do \
		if "$$p" -c 'import sys; assert sys.version_info[:2] == (3, 12)' >/dev/null 2>&1; then echo "$$p"; break; fi; \
	done)

# The installer of the environment: uv (fetched with pip into the environment; it installs the
# locked set several times faster than pip), falling back to pip when uv cannot install it, e.g.
# behind a package index that only pip is configured for. `make INSTALLER=pip test` uses pip.
INSTALLER ?= uv

export HF_HUB_OFFLINE := 1
export MUJOCO_GL ?= egl

.PHONY: demo test test-fast lint env lock clean

$(STAMP): pyproject.toml requirements.lock
	@if [ -z "$(PYTHON312)" ]; then \
		echo "error: arfm needs Python 3.12 (lerobot 0.6 requires it) and none was found." >&2; \
		echo "Install it (e.g. 'pyenv install 3.12' or your distribution's python3.12) or run" >&2; \
		echo "'make PYTHON312=/path/to/python3.12 test'." >&2; \
		exit 1; \
	fi
	@if [ ! -x $(BIN)/python ]; then \
		echo "Creating $(VENV) with $(PYTHON312)"; \
		"$(PYTHON312)" -m venv $(VENV); \
	fi
	@if [ "$(INSTALLER)" = uv ] && $(BIN)/python -m pip install -qq "uv>=0.5" \
		&& $(BIN)/uv pip install -q --compile-bytecode --python $(BIN)/python -c requirements.lock -e ".[bench,dev]"; then \
		echo "Installed with uv"; \
	else \
		[ "$(INSTALLER)" = pip ] || echo "uv did not install the environment; installing with pip"; \
		$(BIN)/python -m pip install -qq --upgrade pip && \
		$(BIN)/python -m pip install -qq -c requirements.lock -e ".[bench,dev]"; \
	fi
	@touch $(STAMP)

env: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks tools
	$(BIN)/ruff format --check src tests benchmarks tools

# The suite in one process per core (pytest-xdist), at most 4, since every process builds the
# session fixtures it needs (collected datasets, tiny models) for itself; the tests on one
# collected bench dataset share a process (tests/conftest.py), so that one builds it.
test: lint
	$(BIN)/python -m pytest -n auto --maxprocesses 4 --dist loadgroup

# The inner loop: the tests that need no simulator, no LeRobot model, no second process and are
# not marked slow (the maths, configurations, data, labels, CLI); CI runs everything (make test).
test-fast: $(STAMP)
	$(BIN)/python -m pytest -n auto --maxprocesses 4 --dist loadgroup -q \
		-m "not slow and not sim and not lerobot and not distributed"

demo: $(STAMP)
	$(BIN)/arfm demo

# Re-resolve pyproject.toml's dependencies to their newest allowed versions and pin them all.
lock: $(STAMP)
	$(BIN)/python tools/lock_requirements.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
