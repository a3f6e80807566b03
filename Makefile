# The venv is rebuilt only when pyproject.toml changes, so `make install` is quick when done.
PY ?= python3.11
VENV := .venv
STAMP := $(VENV)/.installed
GRANP := $(VENV)/bin/granp
DEMO := runs/demo
DEMO_MINUTES ?= 6

.PHONY: install demo test bench lint docs clean

install: $(STAMP)

# Exact pins live in constraints.txt; torch first, so pip takes the CPU build and never pulls CUDA.
$(STAMP): pyproject.toml constraints.txt
	test -x $(VENV)/bin/python || $(PY) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -c constraints.txt torch
	$(VENV)/bin/pip install --quiet -c constraints.txt -e '.[sim,test]'
	touch $(STAMP)

# Simulate, prepare, train for a bounded time, evaluate GRANP and constant velocity, report.
demo: install
	$(GRANP) simulate --out $(DEMO)/highd --count 4 --minutes 8 --seed 0 --profile mixed
	$(GRANP) inspect --recordings $(DEMO)/highd
	$(GRANP) prepare --recordings $(DEMO)/highd --out $(DEMO)/prepared --workers 2
	test -f $(DEMO)/checkpoints/best.ckpt || $(GRANP) train --data $(DEMO)/prepared --out $(DEMO) --max-minutes $(DEMO_MINUTES) --seed 0
	$(GRANP) evaluate --model cv --data $(DEMO)/prepared --json $(DEMO)/eval_cv.json
	$(GRANP) evaluate --ckpt $(DEMO)/checkpoints/best.ckpt --data $(DEMO)/prepared --json $(DEMO)/eval_granp.json
	$(GRANP) report --run $(DEMO)

# Two workers, one thread each: a 2-core machine runs the suite in half the time; a module's tests stay on one
# worker (--dist loadfile), so its fixtures are built once.
test: install
	OMP_NUM_THREADS=1 $(VENV)/bin/python -m pytest -n 2 --dist loadfile

bench: install
	$(VENV)/bin/python benchmarks/bench_simulate.py
	$(VENV)/bin/python benchmarks/bench_prepare.py

clean:
	rm -rf $(VENV) runs

# The formatter and linter the tree is kept clean with (configuration in pyproject.toml).
lint: install
	$(VENV)/bin/pip install --quiet -c constraints.txt ruff
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks

# The documentation site (mkdocs.yml, docs/) built into site/; --strict fails on any warning (a broken link or reference).
DOCS_STAMP := $(VENV)/.docs-installed

docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --site-dir site

$(DOCS_STAMP): $(STAMP)
	$(VENV)/bin/pip install --quiet -c constraints.txt -e '.[docs]'
	touch $(DOCS_STAMP)
