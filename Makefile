# rigcal — `make demo` and `make test` work on a fresh machine: they create
# .venv/ on first use (and install the system library Open3D needs).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.rigcal-installed

.PHONY: demo test bench clean setup

demo: $(STAMP)
	$(BIN)/rigcal demo

test: $(STAMP)
	@sh tools/ensure-chromium.sh
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/run.py

setup: $(STAMP)

$(STAMP): pyproject.toml tools/bootstrap.sh
	@PYTHON=$(PYTHON) VENV=$(VENV) sh tools/bootstrap.sh
	@touch $(STAMP)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
