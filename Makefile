# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow lint bench clean

# (Re)create the venv when it is missing, or stale: older than pyproject.toml or built by another python.
# The build requirements go in first and the package builds without isolation, so that the compiled
# kernels link the very Pinocchio/coal libraries the venv runs (setup.py); editing the kernel rebuilds.
$(STAMP): pyproject.toml setup.py $(wildcard */_*_kernel.cpp */*/_*_kernel.cpp */*.hpp */*/*.hpp */*/*/*.hpp)
	@if [ ! -x $(PY) ] || ! $(PY) -c 'import sys; sys.exit(0)' 2>/dev/null || \
	   [ "$$($(PY) -c 'import sys; print(sys.version_info[:2])')" != "$$($(PYTHON) -c 'import sys; print(sys.version_info[:2])')" ]; then \
	  rm -rf $(VENV); $(PYTHON) -m venv $(VENV); fi
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet $$($(PY) -c 'import tomllib; print(" ".join(tomllib.load(open("pyproject.toml", "rb"))["build-system"]["requires"]))')
	$(PY) -m pip install --quiet --no-build-isolation -e ".[all]"
	@touch $(STAMP)

demo: $(STAMP)
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(VENV)/bin/teleop demo

# The default suite; the slow set (paced real-time runs, multi-process sessions, the browser test,
# long runs: the `slow` marker, pyproject.toml) is `make test-slow`. CI runs both (.ci/run).
# The default suite runs a test file per worker over every core (TEST_WORKERS=0: one process); the
# slow set runs in one process, because its paced runs need a core of their own each.
TEST_WORKERS ?= auto
test: $(STAMP)
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(PY) -m pytest -m "not slow" -n $(TEST_WORKERS) --dist loadfile

test-slow: $(STAMP)
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(PY) -m pytest -m slow

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

bench: $(STAMP)
	$(VENV)/bin/teleop bench ik
	$(VENV)/bin/teleop bench cycle
	$(VENV)/bin/teleop bench link

clean:
	rm -rf $(VENV) out .pytest_cache
