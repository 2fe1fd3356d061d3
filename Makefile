# covio: one entry point for set-up, tests, lint and the demo.
# `make test` and `make demo` create .venv and install everything on a fresh clone.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.covio-installed

.PHONY: install test demo lint format bench clean

install: $(STAMP)

# torch/torchvision are installed first, pinned to the releases that install from local files
# here; the project's own range admits them, so the second step installs no other torch.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q torch==2.14.1 torchvision==0.29.1
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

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
