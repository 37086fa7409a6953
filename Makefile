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
	@# The fast engine's compiled Pinocchio calls (needs a C++ compiler; without one the
	@# engine calls Pinocchio from Python, same results, slower).
	-$(PY) -m cdm_arm.plant.native
	touch $(STAMP)

venv: $(STAMP)

# The suite is spread over the machine's cores (pytest-xdist): it takes about 5 min of CPU
# (4 min 55 s user time on 2026-12-14), so one process alone would pass 4 min of wall time.
# `make test PYTEST_ARGS=` runs it in one process.
PYTEST_ARGS ?= -n auto
test: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_ARGS)

# The main job: every controller on the paper's case, the report, then the web viewer on it
# (HEADLESS=1 stops after the report). --force: a rerun replaces the previous demo's folder
# (compare refuses a used folder otherwise; it clears only files cdm-arm writes).
demo: $(STAMP)
	$(VENV)/bin/cdm-arm compare benchmarks/paper_2dof.toml --out $(OUT) --force
	@echo "report: $(OUT)/report.md"
ifndef HEADLESS
	$(VENV)/bin/cdm-arm view $(OUT) --host $(or $(HOST),127.0.0.1) --port $(or $(PORT),8080)
endif

# Rewrites docs/benchmarks.md from the benchmark scripts' own output (quick mode: a few
# minutes; `make bench BENCH_ARGS=--full` runs every row, much longer).
BENCH_ARGS ?=
bench: $(STAMP)
	$(PY) benchmarks/make_docs.py $(BENCH_ARGS)

clean:
	rm -rf $(VENV) out
