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

# main job: build the FMUs, run the paper's scenarios (S1-S3, the manual baseline of S2, lane keeping),
# validate the toolchain, compare with the baselines, then write the V&V report (HTML + PDF)
# with that evidence inside, even when something failed; the exit status is the first failure's.
SCENARIOS := overtake_high_risk overtake_low_risk overtake_return overtake_low_risk_manual lane_keep_curve \
             hands_off_lane_keep
run: setup
	$(BIN)/scmil build
	status=0; $(BIN)/scmil run $(SCENARIOS) --out $(OUT) || status=$$?; \
	$(BIN)/scmil validate --out $(OUT)/validation --results $(OUT) || { s=$$?; [ $$status -ne 0 ] || status=$$s; }; \
	$(BIN)/scmil regress $(OUT) --junit $(OUT)/regress.xml || { s=$$?; [ $$status -ne 0 ] || status=$$s; }; \
	$(BIN)/scmil report $(OUT) --pdf && exit $$status

# tests: lint + the pytest suites (the suites build the FMUs they need)
test: setup-test
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

clean:
	rm -rf fmus/build controller/generated $(OUT)
