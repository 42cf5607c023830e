# Two commands on a fresh clone: `make demo` and `make test`. Each creates .venv when missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test quick measure lint diagrams models bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev,ray]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/drake-swing simulate --output results/

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -n 2 --dist loadgroup -m "not measurement" --durations=20

# The fast tier: no rendering, closed loop or emulator (about a minute).
quick: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -m "not slow"

# Long measurements kept out of `make test` (README "Rendering"): minutes of a core each.
measure: $(STAMP)
	$(BIN)/python -m pytest -m measurement -s

lint: $(STAMP)
	$(BIN)/ruff check .

diagrams: $(STAMP)
	$(BIN)/drake-swing diagram --output diagrams/

models: $(STAMP)
	$(BIN)/drake-swing models

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_estimator.py

clean:
	rm -rf $(VENV) results
