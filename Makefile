# The two commands of the README: `make run` (set up, then the main job) and `make test` (set up, then the tests).
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
SCENARIO ?= challenging
METHOD ?= scout
PERCEPTION ?= embedded

.PHONY: setup run test lint snapshot bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup.sh scripts/system-packages.txt
	scripts/setup.sh $(VENV)
	@touch $@

run: setup
	$(BIN)/scout run --scenario $(SCENARIO) --method $(METHOD) --perception $(PERCEPTION)

test: setup
	$(BIN)/python -m pytest

lint: setup
	$(BIN)/ruff check common services tests bench

bench: setup
	$(BIN)/python bench/transport.py

clean:
	rm -rf $(VENV) out
