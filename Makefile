# omnigen — `make` sets up, generates and builds the default robot's firmware; `make test`
# runs the whole suite. Both install what they need on a fresh Debian machine.

ROBOT      ?= robots/zheng2013.toml
BUILD      ?= build
VENV       := .venv
PY         := $(VENV)/bin/python
OMNIGEN    := $(VENV)/bin/omnigen
PYTEST_ARGS ?=
# The suite's workers (pytest-xdist): a test file stays on one worker, its fixtures built once.
PYTEST_WORKERS ?= auto

# Debian packages the targets need (apt-get, via sudo when not root).
APT_PACKAGES := gcc-avr avr-libc binutils-avr avrdude simavr libsimavr-dev gcc make clang libclang-rt-14-dev tmux
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.DEFAULT_GOAL := all
.PHONY: all setup system-packages test test-quick clean figures docs docs-robot docs-bringup docs-link docs-schedule-format golden docs-schedule \
        large-floor cell-directions \
        explore explore-rooms explore-odom explore-crab-margin explore-sensor-robots

# Rule fragments owned by their subsystems.
include firmware/firmware.mk harness/harness.mk bench/bench.mk tests/fuzz/fuzz.mk

# The main job: the default robot's angles and limits, then its firmware (generated, built,
# sized). ROBOT=path/to/robot.toml for another robot.
all: setup
	$(OMNIGEN) angles --robot $(ROBOT) --radius-mm inf --radius-mm 1000 --radius-mm 500 --radius-mm -500
	$(MAKE) --no-print-directory firmware

# ---- set-up -------------------------------------------------------------------------------
# Python writes no bytecode caches where PYTHONDONTWRITEBYTECODE is set: every start would
# compile omnigen's own modules again (`omnigen --help` 0.41-0.49 s instead of 0.28 s, measured
# under load). They are written here; a module edited since is compiled in memory, as before.
setup: system-packages $(VENV)/.installed
	@$(PY) -m compileall -q omnigen >/dev/null

system-packages:
	@missing=""; for p in $(APT_PACKAGES); do \
	  dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing; \
	fi

$(VENV)/.installed: pyproject.toml setup.py constraints.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test]'
	touch $@

# ---- tests --------------------------------------------------------------------------------
test: setup
	$(PY) -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile $(PYTEST_ARGS)

# The model-checked link (tests/test_link_model.py) at length: MODEL_EXAMPLES examples of up to
# MODEL_STEPS steps against the compiled firmware in simavr; MODEL_SEED=N for a random run (the
# suite's is derandomized), MODEL_CONTRACT=flag,... to check one firmware fix at a time.
MODEL_EXAMPLES ?= 2000
MODEL_STEPS ?= 15
.PHONY: model-check control-figures control-figures-closed gyro-turn-floors explore-gyro-turn gyro-bias-seeds
model-check: setup
	MODEL_EXAMPLES=$(MODEL_EXAMPLES) MODEL_STEPS=$(MODEL_STEPS) $(PY) -m pytest -q -p no:xdist -s tests/test_link_model.py

# Inner loop: everything but the simavr runs.
test-quick: setup
	$(PY) -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile -m 'not simavr' $(PYTEST_ARGS)

# The property tests over the input space (tests/test_schedule_inputs.py) with many examples:
# EXPLORE_EXAMPLES of the per-run seed (printed; OMNIGEN_SEED=N repeats a run).
EXPLORE_EXAMPLES ?= 2000
# EXPLORE_LOG=FILE logs one line per example (how far a background run got).
explore: setup
	OMNIGEN_EXPLORE=$(EXPLORE_EXAMPLES) OMNIGEN_EXPLORE_LOG=$(EXPLORE_LOG) $(PY) -m pytest -q -p no:xdist tests/test_schedule_inputs.py \
	  -k this_run --hypothesis-show-statistics $(PYTEST_ARGS)

# Random rooms through the loader and the planner (tests/test_rooms_random.py), fresh examples
# each run: ROOMS_EXAMPLES orthogonal rooms with furniture and as many general polygons with a
# hole (300 rooms by default; about an hour on one core).
ROOMS_EXAMPLES ?= 150
# ROOMS_STRUCTURE_EXAMPLES: random floor files through the loader (and a twentieth planned).
ROOMS_STRUCTURE_EXAMPLES ?= 2000
explore-rooms: setup
	ROOMS_EXAMPLES=$(ROOMS_EXAMPLES) ROOMS_STRUCTURE_EXAMPLES=$(ROOMS_STRUCTURE_EXAMPLES) $(PY) -m pytest -q -p no:xdist \
	  tests/test_rooms_random.py tests/test_cell_directions.py tests/test_rooms_structure.py tests/test_cover_schedule_size.py \
	  --hypothesis-show-statistics $(PYTEST_ARGS)

# The crab range a gyro robot's plans keep for the heading hold (tests/test_crab_margin.py),
# CRAB_MARGIN_EXAMPLES fresh robot files drawn over the schema (a few minutes).
CRAB_MARGIN_EXAMPLES ?= 1000
explore-crab-margin: setup
	CRAB_MARGIN_EXAMPLES=$(CRAB_MARGIN_EXAMPLES) $(PY) -m pytest -q -p no:xdist tests/test_crab_margin.py -k any_robots \
	  --hypothesis-show-statistics $(PYTEST_ARGS)

# The pose estimate in simavr against its twin (tests/test_odom_sim.py), ODOM_EXAMPLES random
# walks at random steerings (a second or so each).
ODOM_EXAMPLES ?= 300
explore-odom: setup
	ODOM_EXAMPLES=$(ODOM_EXAMPLES) $(PY) -m pytest -q -p no:xdist tests/test_odom_sim.py -k bit_for_bit \
	  --hypothesis-show-statistics $(PYTEST_ARGS)

# Robot files with [imu] and [encoders] anywhere in the schema through `omnigen generate`
# (tests/test_sensor_robots.py), SENSOR_ROBOT_EXAMPLES fresh ones (a second or two each).
SENSOR_ROBOT_EXAMPLES ?= 300
explore-sensor-robots: setup
	SENSOR_ROBOT_EXAMPLES=$(SENSOR_ROBOT_EXAMPLES) $(PY) -m pytest -q -p no:xdist tests/test_sensor_robots.py \
	  -k generate_a_sensor --hypothesis-show-statistics $(PYTEST_ARGS)

# The maths of `calibrate gyro --turn` (tests/test_calibrate_turn.py) over GYRO_TURN_EXAMPLES random
# radii, angles, side errors and gyro scales (the host only: about 2 s per thousand).
GYRO_TURN_EXAMPLES ?= 5000
explore-gyro-turn: setup
	GYRO_TURN_EXAMPLES=$(GYRO_TURN_EXAMPLES) $(PY) -m pytest -q -p no:xdist tests/test_calibrate_turn.py \
	  -k "side_distances or two_circles" --hypothesis-show-statistics $(PYTEST_ARGS)

# A floor bigger than the EEPROM's schedule area (tests/rooms_large/floor_10x8.geojson): planned
# as a compact image, uploaded with `omnigen upload` to the firmware in simavr, driven from the
# EEPROM to its end with no host; the figures go into docs/coverage.md. About 10 min on one core.
large-floor: setup
	$(PY) tools/large_floor.py robots/zheng2013.toml tests/rooms_large/floor_10x8.geojson docs/coverage.md \
	  --json build/large_floor.json

# Crab rows with a row direction per part of the floor against one direction per room, with the
# sensors' robot file (it has [imu]), on the corpus and the rooms with long arms; where the
# per-cell plan is taken it is driven by the firmware in simavr. The table goes into
# docs/coverage.md. About 2 min on one core.
cell-directions: setup
	$(PY) tools/cell_directions.py robots/zheng2013_sensors.toml docs/coverage.md --drive

# Committed figures: regenerated only by this target.
figures: setup
	$(PY) tools/kinematics_figure.py robots/zheng2013.toml docs/figures/kinematics.png
	$(OMNIGEN) sim --plot docs/figures/sim_spiral.png
	$(PY) tools/coverage_figures.py robots/zheng2013.toml docs/figures docs/coverage.md

# docs/control.md's table, open and closed loop: the firmware in simavr on the rooms, the figure-8
# and a 10 m live drive; open loop each run's pins through every disturbance of a real floor,
# closed loop the sensors robot's firmware co-simulated on each (tools/control_figures.py).
# About 12 min of CPU, so not part of `figures`; JOBS=2 runs two co-simulations at once.
control-figures: setup
	$(PY) tools/control_figures.py robots/zheng2013.toml robots/zheng2013_sensors.toml docs/control.md

# The closed-loop rows' cross-check: the control twin's heading hold on the physics, no simavr
# (tools/closed_loop_figures.py).
control-figures-closed: setup
	$(PY) tools/closed_loop_figures.py robots/zheng2013_sensors.toml docs/control.md

# The gyro bias estimate over the noise's seeds: the rooms co-simulated closed loop with `run`
# after REST_S more seconds at rest (tools/gyro_bias_seeds.py; docs/control.md). About 7 min.
SEEDS ?= 0-4
REST_S ?= 0,60
gyro-bias-seeds: setup
	$(PY) tools/gyro_bias_seeds.py --seeds $(SEEDS) --rest-s $(REST_S) --jobs $(or $(JOBS),2)

# Generated parts of docs/ (a test fails when one is stale): the robot keys from
# omnigen.model.robot.SCHEMA, the protocol tables from omnigen/link/protocol.py (firmware/firmware.mk), the
# settings table of docs/bringup.md from omnigen/twin/settings.py, docs/link.md's upload and
# EEPROM tables from omnigen/link/protocol.py, omnigen/twin/store.py and settings.py.
docs: docs-robot docs-protocol docs-bringup docs-schedule docs-link docs-schedule-format

docs-link: setup
	$(OMNIGEN) regen link-docs

# The schedule image's format: core/sched_format.h and docs/schedule.md's tables, from
# omnigen/twin/sched.py (HEADER_FIELDS, SEGMENT_FIELDS and the flag constants).
docs-schedule-format: setup
	$(OMNIGEN) regen sched-format
	$(OMNIGEN) regen schedule-format-docs

docs-robot:
	$(OMNIGEN) regen robot-docs

docs-bringup: setup
	$(OMNIGEN) regen bringup-docs
	$(PY) tools/calibration_measurement.py docs/bringup.md docs/figures

# What the floor does to `calibrate gyro --turn`'s angle: its two circles co-simulated on each
# floor of tools/gyro_turn_floors.py, the table in docs/bringup.md (~30 s).
gyro-turn-floors: setup
	$(PY) tools/gyro_turn_floors.py docs/bringup.md

# Golden files of the generated C (tests/golden/, compared by tests/test_golden.py): regenerate
# them in the same commit as any change of the generated code.
golden: setup
	$(PY) tools/golden.py

# The generated schedule matrix of docs/schedule.md (between its markers): robots x path kinds.
docs-schedule: setup
	$(PY) tools/schedule_matrix.py docs/schedule.md

clean:
	rm -rf $(BUILD)
