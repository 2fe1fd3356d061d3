# covio: one entry point for set-up, tests, lint and the demo.
# `make test` and `make demo` create .venv and install everything on a fresh clone.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.covio-installed

.PHONY: install test check demo lint format bench clean

install: $(STAMP)

# torch/torchvision are installed first, pinned to the releases that install from local files
# here; the project's own range admits them, so the second step installs no other torch.
# --no-compile: pip skips byte-compiling the 6 GB of packages (half the install's time here,
# 205 s against 110 s); Python compiles what it imports, once, on first use.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --no-compile torch==2.14.1 torchvision==0.29.1
	$(PY) -m pip install -q --no-compile -e '.[test]'
	touch $(STAMP)

# The whole suite, in parallel: one worker per core (pytest-xdist; each with its share of the
# cores as torch threads, tests/conftest.py), a test file per worker at a time (its module
# fixtures are built once), and the 15 slowest tests listed at the end.
# `make test PYTEST_WORKERS=0` runs it in this process.
PYTEST_WORKERS ?= auto
PYTEST_PARALLEL = -n $(PYTEST_WORKERS) --dist loadfile
test: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_PARALLEL) --durations=15

# The fast tier for the edit loop (about a minute): everything but the tests marked slow
# (trainings, subprocesses, compilation) or heavy (several seconds each).
check: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_PARALLEL) -m "not slow and not heavy" --durations=5

demo: $(STAMP)
	$(VENV)/bin/covio demo --out outputs/demo

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks
	$(VENV)/bin/mypy

format: $(STAMP)
	$(VENV)/bin/ruff check --fix src tests benchmarks
	$(VENV)/bin/ruff format src tests benchmarks

bench: $(STAMP)
	$(PY) benchmarks/synth_render.py

clean:
	rm -rf $(VENV) outputs build dist src/*.egg-info
