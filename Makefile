# Both targets bootstrap .venv from nothing: they need only python3.11 and PyPI.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP_RUN := $(VENV)/.installed-run
STAMP_TEST := $(VENV)/.installed-test

.PHONY: run test warm lint bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip

$(STAMP_RUN): pyproject.toml | $(PY)
	$(PY) -m pip install -e .
	touch $@

$(STAMP_TEST): pyproject.toml | $(PY)
	$(PY) -m pip install -e '.[test]'
	touch $@ $(STAMP_RUN)

# A 0.2 s flight compiles numba's kernels (estimator, twin, MPSP) into its on-disk cache once,
# before several processes would each compile them at the same time.
warm: $(STAMP_RUN)
	$(VENV)/bin/hfv sim --duration 0.2 --json > /dev/null

run: $(STAMP_RUN) warm
	$(VENV)/bin/hfv run --compare

test: $(STAMP_TEST) warm
	$(PY) -m pytest -n auto --dist loadfile

lint: $(STAMP_TEST)
	$(VENV)/bin/ruff check .

bench: $(STAMP_TEST)
	$(PY) tools/bench_plant.py

clean:
	rm -rf $(VENV) build *.egg-info
