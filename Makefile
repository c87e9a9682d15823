# zenswarm: `make demo` runs the main job, `make test` the whole suite. Both set themselves up.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

.PHONY: demo test lint format bench baselines clean

$(BIN)/python:
	$(PY) -m venv $(VENV)

# torch is pinned to the 2.13.0 CPU wheel on disk; it is installed first and alone so that pip
# never resolves another torch build.
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet --disable-pip-version-check torch==2.13.0
	$(BIN)/pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/zenswarm demo --out runs/demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/pytest -q
	$(BIN)/pytest -q -m slow || [ $$? -eq 5 ]

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/python -m benchmarks.sim_speed

baselines: $(STAMP)
	$(BIN)/python -m benchmarks.baselines

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
