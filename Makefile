# The README's two commands: `make train` and `make test`.
# Each creates .venv with the pinned stack (constraints.txt) when it is missing.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install test lint train bench clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check --no-input torch==2.13.0
	$(PY) -m pip install --quiet --disable-pip-version-check --no-input -c constraints.txt -e ".[test,cluster,ray]"
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(PY) -m pytest -q tests

lint: $(STAMP)
	$(PY) -m ruff format --check .
	$(PY) -m ruff check .

train: $(STAMP)
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(PY) examples/train.py

bench: $(STAMP)
	$(PY) benchmarks/env_throughput.py
	$(PY) benchmarks/policy_throughput.py
	$(PY) benchmarks/train_throughput.py

clean:
	rm -rf $(VENV) outputs
