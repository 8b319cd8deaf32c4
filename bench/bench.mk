# Benchmark and results page (docs/benchmark.md). Included by the top Makefile after
# firmware/firmware.mk (whose rules build the firmware ELF timed here).
#
#   make bench     build the firmware (when stale), time kin_lookup, the float baseline and the
#                  control tick in simavr, measure flash/RAM/tables/schedule and the wall time of
#                  `omnigen generate`; write build/bench.json and build/bench-details.json, print
#                  the targets met/missed; then regenerate docs/results.md and its figures
#   make results   docs/results.md and docs/figures/{spiral,table_accuracy}.png from
#                  build/bench.json (benchmarking first when it is missing or older than the ELF)
#
# docs/results.md and its figures are committed and only ever written by these two targets.

_bench_saved_goal := $(.DEFAULT_GOAL)
_bench_top        := $(firstword $(MAKEFILE_LIST))

BUILD   ?= build
ROBOT   ?= robots/zheng2013.toml
PY      ?= .venv/bin/python

BENCH_FW_ELF    := $(BUILD)/omnigen.elf
BENCH_GEN       := $(BUILD)/gen
BENCH_JSON      := $(BUILD)/bench.json
RESULTS_MD      := docs/results.md
RESULTS_FIGURES := docs/figures

.PHONY: bench results

define _bench_run
	$(PY) -m omnigen.bench --robot $(ROBOT) --firmware $(BENCH_FW_ELF) --gen $(BENCH_GEN) \
	  --build $(BUILD) --out $(BENCH_JSON)
endef

define _bench_results
	$(PY) -m omnigen.results --robot $(ROBOT) --bench $(BENCH_JSON) --out $(RESULTS_MD) \
	  --figures $(RESULTS_FIGURES)
endef

# Set-up first (on a fresh machine it installs the toolchain the firmware needs), then the
# firmware, in that order: hence the sub-make rather than plain prerequisites.
bench: | $(if $(VENV),setup)
	@$(MAKE) --no-print-directory -f $(_bench_top) $(BENCH_FW_ELF)
	$(_bench_run)
	$(_bench_results)

$(BENCH_JSON): $(BENCH_FW_ELF)
	$(_bench_run)

results: | $(if $(VENV),setup)
	@$(MAKE) --no-print-directory -f $(_bench_top) $(BENCH_JSON)
	$(_bench_results)

# Included from another Makefile: do not take over its default goal.
ifneq ($(words $(MAKEFILE_LIST)),1)
.DEFAULT_GOAL := $(_bench_saved_goal)
endif
