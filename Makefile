# The README's two commands: `make train` and `make test`.
# Each creates .venv with the pinned stack (constraints.txt) when it is missing.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install test lint train bench figures clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check --no-input torch==2.13.0
	$(PY) -m pip install --quiet --disable-pip-version-check --no-input -c constraints.txt -e ".[test,cluster,ray,tensorboard]"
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

# Every figure of docs/results.md, and the suite's tables and claims.md, from the logs in docs/runs/.
figures: $(STAMP)
	$(PY) examples/figures.py root=docs/runs out=docs/figures

clean:
	rm -rf $(VENV) outputs
