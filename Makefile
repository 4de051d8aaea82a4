# Each target creates .venv and installs what it needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench lint clean data docs

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/mrba-tune study studies/paper.yaml

test: $(STAMP)
	$(BIN)/ruff check mrba_tune tests benchmarks docs/hooks
	$(BIN)/ruff format --check mrba_tune tests benchmarks docs/hooks
	$(BIN)/mypy
	$(BIN)/pytest -q

lint: $(STAMP)
	$(BIN)/ruff check --fix mrba_tune tests benchmarks docs/hooks
	$(BIN)/ruff format mrba_tune tests benchmarks docs/hooks

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py

# The documentation site, strictly (a warning or a broken link fails), into site/ (not committed).
DOCS_STAMP := $(VENV)/.docs-installed

$(DOCS_STAMP): $(STAMP)
	$(BIN)/pip install -q -e ".[docs]"
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site
	@echo "documentation site written to site/index.html"

data: $(STAMP)
	$(BIN)/mrba-tune make-drive-logs --out datasets/drive/synthetic --seed 20261213

clean:
	rm -rf $(VENV) build site *.egg-info .pytest_cache .mypy_cache .ruff_cache
