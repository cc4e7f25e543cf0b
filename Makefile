# Two entry points, both self-contained on a fresh machine:
#   make demo  -> venv + install + the main job (M-DeMoRL on a small task)
#   make test  -> venv + install + the whole suite (pytest incl. doctests, ruff)
# and: make notebooks -> execute the tutorials, write notebooks/rendered/ (markdown + PNGs)
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
STAMP := $(VENV)/.installed

.PHONY: install demo test test-slow lint bench notebooks device-check clean

$(PY):
	python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip

# torch is pinned first: the CPU wheel lies on disk, an unpinned torch pulls a CUDA build.
$(STAMP): $(PY) pyproject.toml
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) recipes/demorl.py task=pendulum preset=demorl scale=demo run_dir=outputs/demo overwrite=true

test: $(STAMP)
	$(VENV)/bin/ruff check torchrl_demorl recipes tests benchmarks notebooks
	$(VENV)/bin/ruff format --check torchrl_demorl recipes tests benchmarks notebooks
	WANDB_MODE=offline OMP_NUM_THREADS=1 $(PY) -m pytest -n auto --durations=20

test-slow: $(STAMP)
	WANDB_MODE=offline $(PY) -m pytest -m slow

# The rendered copies that readers see (full budget: a few minutes on 2 CPU cores);
# tests/test_notebooks.py checks they are in sync with notebooks/*.py.
notebooks: $(STAMP)
	$(PY) notebooks/render.py

bench: $(STAMP)
	$(PY) benchmarks/world_model.py

# The GPU check (issue 34): <= 8 min on one H100, one JSON ($$OUT/ or outputs/device_check.json).
# DEVICE=cpu BUDGET=ci make device-check is what CI runs (< 2 min).
device-check: $(STAMP)
	PY=$(PY) benchmarks/device_check.sh

clean:
	rm -rf $(VENV) outputs .pytest_cache
