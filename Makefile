# agile: two set-up commands for a fresh machine (see README):
#   make demo   installs everything and runs the main job on the default preset
#   make test   installs everything and runs the test suite
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
AGILE  := $(VENV)/bin/agile
STAMP  := $(VENV)/.installed

.PHONY: install demo test bench-env bench-physics bench-train bench-pipeline reproduce-fig6 clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch pinned exactly: this machine's pip takes the local CPU build for 2.13.0
	$(PY) -m pip install --quiet "torch==2.13.0"
	$(PY) -m pip install --quiet -e ".[test,export,ray]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(AGILE) train --seed 3

test: $(STAMP)
	$(PY) -m pytest -q

bench-env: $(STAMP)
	$(AGILE) bench env --envs 2048

bench-physics: $(STAMP)
	$(AGILE) bench physics

bench-train: $(STAMP)
	$(AGILE) bench train

# the default pipeline (train .. export) in a fresh run dir: time per stage, strength targets
bench-pipeline: $(STAMP)
	$(AGILE) bench pipeline experiments/pipeline.toml

# RAY_ADDRESS=host:port: the trainings as Ray tasks on that running cluster (docs/cluster.md)
RAY_ADDRESS ?=
reproduce-fig6: $(STAMP)
	$(AGILE) sweep experiments/fig6.toml $(if $(RAY_ADDRESS),--ray-address $(RAY_ADDRESS))
	$(AGILE) symmetry-report runs/fig6/* --group-by name --out figures --csv figures/fig6.csv

clean:
	rm -rf $(VENV) build *.egg-info
