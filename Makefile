# Two entry points for a fresh machine: `make test` and `make demo`.
# Both create .venv when it is missing (torch==2.13.0 first, the CPU build on disk),
# then install the package with its test extras; both are idempotent.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= out

.PHONY: venv test demo demo-assets clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[test,export]'
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q --durations=15

demo: $(STAMP)
	$(BIN)/latitude-edge demo --report $(OUT)/demo

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
