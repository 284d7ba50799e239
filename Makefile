# lbl — landmark-based mapping and localisation.  `make help` lists the targets.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out/demo
SHARED ?= ../shared

.DEFAULT_GOAL := help
.PHONY: help install lock demo test lint type bench golden clean check

help: ## show this list of targets
	@grep -E '^[a-z]+:.*## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*## "}; {printf "  make %-8s %s\n", $$1, $$2}'

# Every dependency, the build tools and pip itself come from the exact pins in constraints.txt,
# so a fresh machine installs what CI tested; `make lock` refreshes the pins on purpose.
$(STAMP): setup.cfg pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -c constraints.txt pip setuptools wheel
	$(BIN)/pip install --quiet --no-build-isolation -c constraints.txt -e '.[dev]'
	@touch $(STAMP)

install: $(STAMP) ## create .venv and install lbl with its dev tools, from the pins in constraints.txt

lock: ## re-resolve the newest versions setup.cfg admits and pin them all in constraints.txt
	PYTHON=$(PYTHON) bash scripts/lock.sh

demo: $(STAMP) ## install, then run the bundled example end to end (writes into out/demo)
	OUT=$(OUT) BIN=$(BIN) bash scripts/demo.sh

test: $(STAMP) ## install, then run lint, type checks and the test suite
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/pytest -q -n auto --maxprocesses 4

lint: $(STAMP) ## ruff lint and format check
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

type: $(STAMP) ## mypy --strict over all packages and tests
	$(BIN)/mypy

bench: $(STAMP) ## print the benchmark figures the issues ask for (ratios measured in one run)
	$(BIN)/python -m benchmarks

golden: $(STAMP) ## regenerate golden outputs of the tests
	LBL_REGEN_GOLDEN=1 $(BIN)/pytest -q -k golden

clean: ## remove the venv, caches and outputs
	rm -rf $(VENV) build *.egg-info .mypy_cache .ruff_cache .pytest_cache .hypothesis out
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
