# The two quick-start targets. Each creates/updates the virtual environment itself.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= results

.PHONY: run test setup setup-test clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

setup: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .

setup-test: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'

# main job: build the FMUs, run the paper's scenarios, write the V&V report
run: setup
	$(BIN)/scmil build
	$(BIN)/scmil run harness/scenarios/overtake_high_risk.toml harness/scenarios/overtake_low_risk.toml harness/scenarios/overtake_return.toml --out $(OUT)
	$(BIN)/scmil report $(OUT)

# tests: lint + the pytest suites (the suites build the FMUs they need)
test: setup-test
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

clean:
	rm -rf fmus/build controller/generated $(OUT)
