# quadpf: every target builds its own virtual environment from pyproject.toml.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
BUILD   := build
SEED    ?= 0
PARTICLES ?= 20000
# make sim: the rtl backend's simulator, verilator (the Verilog yosys writes) or amaranth
SIMULATOR ?= verilator
BOARD   ?= ulx3s-85f
# The top-level design built by `make bitstream` (TOP=hdl.smoke:SmokeTop: the flow's smoke design).
TOP     ?= hdl.top:make_top
# PRIOR=file.json: check that prior's noise model against the datapath's ranges (the noise
# model is run-time data: one bitstream serves every prior within them).
PRIOR   ?=
# LANES=n: datapath lanes of the board top (default hdl.top.DEFAULT_LANES)
LANES   ?=
# LANE=closed|general: the datapath (make lane-size; make bitstream has closed only so far);
# make lane-size also takes LANE=halley (one pass of the general quadrics' iterating root finder)
# and LANE=sign-step (one step of the sign bisection: docs/design/general-root-finder.md)
LANE    ?= closed
# CHAIN=c, II=k: make lane-size's lane timing (hdl.lane.Lanes: chain, ii; default 0 and 1)
CHAIN   ?=
II      ?=

.PHONY: venv test test-fast lint sim demo bench latency accept scenes results clean bitstream lane-size

venv: $(STAMP)
$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

# The layers (import-linter's contract in pyproject.toml), ruff, then the whole suite on
# every core (pytest-xdist).
test: $(STAMP) lint
	$(BIN)/python -m pytest -q -n auto

test-fast: $(STAMP) lint
	$(BIN)/python -m pytest -q -n auto -m "not slow"

lint: $(STAMP)
	$(BIN)/lint-imports
	$(BIN)/ruff check .

# The main job: the whole demonstration through the cycle-accurate simulation of the
# board's datapath (Verilator: built once, cached), beside float and fixed;
# SIMULATOR=amaranth runs Amaranth's simulator over the first 1,940 steps.
sim: $(STAMP)
	$(BIN)/python -m quadpf.simulate --out $(BUILD)/sim --particles $(PARTICLES) --simulator $(SIMULATOR)

demo: $(STAMP)
	mkdir -p $(BUILD)
	$(BIN)/quadpf demo $(BUILD)/demo.csv --prior-out $(BUILD)/prior.json --seed $(SEED)
	$(BIN)/quadpf run $(BUILD)/demo.csv --prior $(BUILD)/prior.json --out $(BUILD)/result.json \
	    --particles $(PARTICLES) --seed $(SEED) --plot $(BUILD)/fig7.png

bench: $(STAMP)
	mkdir -p $(BUILD)
	$(BIN)/python -m golden.bench --out $(BUILD)/bench.json
	$(BIN)/python -m sim.bench --out $(BUILD)/bench_datapath.json

# Live use: quadpf replay | quadpf stream at 100 Hz for float and fixed, the largest
# particle count within the budget (99th percentile 10 ms, none over 50 ms) and its
# results judged as make accept judges them; real time, minutes: a quiet machine.
latency: $(STAMP)
	mkdir -p $(BUILD)
	$(BIN)/python -m quadpf.latency --out $(BUILD)/latency.json

accept: $(STAMP)
	mkdir -p $(BUILD)
	$(BIN)/python -m golden.scenes.accept --particles 20000 --seeds 0 1 2 3 4 --out $(BUILD)/accept.json

# The seeded family of scenes (golden/scenes/family.py, 48 scenes of two generators) judged
# by golden/scenes/evaluate.py's criteria: the three noise settings at 20,000 and 4,096
# particles, filter seeds 0 and 1, and at 4,096 the fixed backend against float. Hours on
# two cores; JOBS=n runs n scenes at a time (default: every core).
JOBS    ?= $(shell nproc 2>/dev/null || echo 1)
scenes: $(STAMP)
	mkdir -p $(BUILD)
	$(BIN)/python -m golden.scenes.evaluate --setting sensor paper mixed --particles 20000 --seeds 0 1 \
	    --jobs $(JOBS) --out $(BUILD)/scenes.json
	$(BIN)/python -m golden.scenes.evaluate --setting sensor paper mixed --particles 4096 --seeds 0 1 \
	    --fixed --jobs $(JOBS) --out $(BUILD)/scenes_4096.json

# docs/results.md from the JSON the targets above wrote under build/ (each table names
# the command, the commit and the machine that measured it).
results: $(STAMP)
	$(BIN)/python -m quadpf.results --build $(BUILD) --out docs/results.md

# Bitstream for BOARD (constraints/$(BOARD).toml) with the YoWASP tools of the venv:
# $(BUILD)/$(BOARD)/top.bit (ECP5) or top.bin (iCE40) and report.json.
bitstream: $(STAMP)
	$(if $(filter-out closed,$(LANE)),$(error LANE=$(LANE): only the closed-form lane (LANE=closed) has a board configuration yet: the bisection lane with the engine does not fit the ECP5-85F at an initiation interval up to 8 (chain 2, ii 2: 215 MULT18X18D of 156, 96,431 LUT4 and 98,855 flip-flops of 83,640; ii 4: 78,150 and 78,204; ii 8: 68,171 and 69,957; the engine adds ~15,000 LUT4 and ~6,000 flip-flops; make lane-size LANE=general CHAIN=2 II=4; docs/design/bisection-lane.md)))
	$(BIN)/python -m quadpf.bitstream --board $(BOARD) --top $(TOP) --out $(BUILD)/$(BOARD) $(if $(PRIOR),--prior $(PRIOR)) $(if $(LANES),--lanes $(LANES))

# The board's datapath alone through yosys, no place and route (minutes, where a
# bitstream takes most of an hour): $(BUILD)/lane_size/lane_size.json; LANE=general for
# the bisection lane ($(BUILD)/lane_size-general/), LANE=halley for one pass of design D's
# root finder (golden/fixed/halley.py: $(BUILD)/lane_size-halley/), LANE=sign-step for one step
# of design B (golden/fixed/sign_bisection.py); CHAIN=c: hdl.lane's operation chaining
# (additions, casts and muxes in series between registers), II=k: a particle every k cycles,
# k products a multiplier (-chainC, -iiK appended to the directory).
lane-size: $(STAMP)
	$(if $(filter-out closed general halley sign-step,$(LANE)),$(error LANE must be closed, general, halley or sign-step, not '$(LANE)'))
	$(BIN)/python -m hdl.size --lane $(LANE) $(if $(CHAIN),--chain $(CHAIN)) $(if $(II),--ii $(II)) --out $(BUILD)/lane_size$(if $(filter-out closed,$(LANE)),-$(LANE))$(if $(CHAIN),-chain$(CHAIN))$(if $(II),-ii$(II))

clean:
	rm -rf $(VENV) $(BUILD) .pytest_cache
