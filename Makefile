# cdm_arm: `make demo` runs the main job, `make test` the full test suite.
# Each creates .venv (and installs the project into it) when it is missing.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= out/paper_2dof

.PHONY: demo test venv clean bench

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,viewer]'
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q

demo: $(STAMP)
	$(VENV)/bin/cdm-arm demo --out $(OUT) $(if $(HEADLESS),--headless,)

bench: $(STAMP)
	$(PY) benchmarks/plant_speed.py
	$(PY) benchmarks/integrator_accuracy.py

clean:
	rm -rf $(VENV) out
