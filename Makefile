# The two commands of the README: `make run` (set up, then the main job) and `make test` (set up, then the tests).
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
SCENARIO ?= challenging
METHOD ?= scout
PERCEPTION ?= embedded

TRIALS ?= 0,1,2

.PHONY: setup run mission smoke test compose-test lint snapshot bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup.sh scripts/system-packages.txt
	scripts/setup.sh $(VENV)
	@touch $@

# The main job: the paper's experiment (Table I), both scenes x both methods x 3 trials.
run: setup
	$(BIN)/scout eval --perception $(PERCEPTION) --seeds $(TRIALS) --port 0 --out out/eval-$(PERCEPTION)

# One mission, with progress in the terminal.
mission: setup
	$(BIN)/scout run --scenario $(SCENARIO) --method $(METHOD) --perception $(PERCEPTION) --port 0

# A 4-observation mission with the simulated sensor: checks the whole loop in under a minute.
smoke: setup
	$(BIN)/scout run --scenario simple --perception simulated --max-observations 4 --port 0 --out out/smoke

snapshot: setup
	$(BIN)/scout sim snapshot --scenario $(SCENARIO) --out out/snapshot-$(SCENARIO)

test: setup
	$(BIN)/python -m pytest

# The compose deployment on a real Docker Engine (../shared/tools/container-engine; minutes): build, a mission, the
# secured profile, each service killed and restarted. Needs no venv: every check runs inside the images it builds.
compose-test:
	scripts/compose_test.sh

lint: setup
	$(BIN)/ruff check common services scout tests bench deploy
	$(BIN)/mypy common scout

bench: setup
	for b in transport sim perception graph planner mission scenes fleet; do $(BIN)/python bench/$$b.py || exit 1; done

clean:
	rm -rf $(VENV) out
