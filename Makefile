# geoloss: `make book` builds the HTML book on the synthetic default; `make test` runs the tests.
# Both create .venv and install the pinned requirements (and open3d's system libraries) first.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
PROFILE ?= book
STAMP  := $(VENV)/.installed

.PHONY: all install book lab test test-fast lint smoke clean distclean

all: book

$(STAMP): requirements.txt constraints.txt pyproject.toml scripts/system-deps.sh
	@bash scripts/system-deps.sh
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q -r requirements.txt -c constraints.txt
	$(BIN)/python -m pip install -q --no-deps --no-build-isolation -e .
	@touch $@

install: $(STAMP)

## make book: execute every notebook at $(PROFILE) (papermill) and build book/_build/html
book: install
	$(BIN)/geoloss book --profile $(PROFILE)

## make lab: JupyterLab on notebooks/ with the project's kernel (the .venv's python3); the
## chapters run at $$GEOLOSS_PROFILE (default smoke). LAB_ARGS: e.g. --no-browser --port 8890
GEOLOSS_PROFILE ?= smoke
LAB_ARGS ?=
lab: install
	GEOLOSS_PROFILE=$(GEOLOSS_PROFILE) $(BIN)/jupyter lab --notebook-dir=notebooks \
	    $(if $(filter 0,$(shell id -u)),--allow-root) $(LAB_ARGS)

## make test: lint, unit tests, every notebook at the smoke profile, a book build and a headless
## browser reading it (Debian's chromium, installed here). The test files run on TEST_WORKERS
## processes (pytest-xdist, a file's tests on one of them: the smoke chapters' module fixture
## is computed once), so the other tests run beside the smoke chapters: 16.0 min against about
## 20.4 on this 2-core machine (README, Performance). TEST_WORKERS=0: one process.
TEST_WORKERS ?= 2
test: install
	@bash scripts/system-deps.sh chromium
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/python -m pytest $(if $(filter-out 0,$(TEST_WORKERS)),-n $(TEST_WORKERS) --dist loadfile)

## make test-fast: lint and the tests not marked slow (the inner loop, under a minute)
test-fast: install
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/python -m pytest -m "not slow" -q

lint: install
	$(BIN)/ruff check src tests benchmarks

clean:
	rm -rf book/_build book/chapters

distclean: clean
	rm -rf $(VENV) data/cache
