# Fuzzing and the soak (docs/link.md). Included by the top Makefile.
#
#   make fuzz    build the core's line parser and upload decoder for the host with libFuzzer,
#                AddressSanitizer and UBSan (Debian: clang, libclang-rt-14-dev) and run each
#                target FUZZ_RUNS times (default 1,000,000) from the seed corpus in
#                tests/fuzz/corpus/; any crash, sanitizer report, leak or hang (> FUZZ_TIMEOUT_S
#                on one input) fails the target. New corpus entries go to build/fuzz/, never
#                into the committed seeds.
#   make soak    the 10,000-line UART soak in simavr while a schedule runs (tests/test_soak.py)

BUILD          ?= build
PY             ?= .venv/bin/python
OMNIGEN        ?= .venv/bin/omnigen
FUZZ_CC        ?= clang
FUZZ_RUNS      ?= 1000000
FUZZ_TIMEOUT_S ?= 5
SOAK_LINES     ?= 10000

FUZZ_DIR     := $(BUILD)/fuzz
FUZZ_CFLAGS  := -std=c11 -g -O1 -Wall -Wextra -Werror -fsanitize=fuzzer,address,undefined \
                -fno-sanitize-recover=all -Ifirmware/core -Itests/c -I$(FUZZ_DIR)/gen
FUZZ_CORE    := firmware/core/line.c firmware/core/upload.c firmware/core/rx.c firmware/core/sched.c \
                firmware/core/bytes.c firmware/core/kin.c $(FUZZ_DIR)/gen/tables.c
FUZZ_TARGETS := line upload

.PHONY: fuzz fuzz-build soak

# The tables the upload check reads (the wheel-speed limit): the paper robot's.
$(FUZZ_DIR)/gen/tables.c: robots/zheng2013.toml
	@mkdir -p $(FUZZ_DIR)
	$(OMNIGEN) tables --robot $< --out $(FUZZ_DIR)/gen > /dev/null

$(FUZZ_DIR)/fuzz_%: tests/fuzz/fuzz_%.c $(FUZZ_CORE) $(wildcard firmware/core/*.h)
	@mkdir -p $(@D)
	$(FUZZ_CC) $(FUZZ_CFLAGS) $< $(FUZZ_CORE) -o $@

fuzz-build: $(addprefix $(FUZZ_DIR)/fuzz_,$(FUZZ_TARGETS))

fuzz: fuzz-build
	@set -e; for t in $(FUZZ_TARGETS); do \
	  mkdir -p $(FUZZ_DIR)/corpus-$$t; \
	  echo "fuzz_$$t: $(FUZZ_RUNS) runs (log: $(FUZZ_DIR)/fuzz_$$t.log)"; \
	  rc=0; UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 \
	  $(FUZZ_DIR)/fuzz_$$t -runs=$(FUZZ_RUNS) -timeout=$(FUZZ_TIMEOUT_S) -max_len=1024 \
	    -artifact_prefix=$(FUZZ_DIR)/crash-$$t- -print_final_stats=1 \
	    $(FUZZ_DIR)/corpus-$$t tests/fuzz/corpus/$$t > $(FUZZ_DIR)/fuzz_$$t.log 2>&1 || rc=$$?; \
	  grep -E "^Done|number_of_executed_units|ERROR|SUMMARY|runtime error" $(FUZZ_DIR)/fuzz_$$t.log || true; \
	  if [ $$rc != 0 ] || ! grep -q "^Done $(FUZZ_RUNS) runs" $(FUZZ_DIR)/fuzz_$$t.log \
	     || grep -q "runtime error" $(FUZZ_DIR)/fuzz_$$t.log; then \
	    echo "error: fuzz_$$t failed (exit $$rc) before $(FUZZ_RUNS) clean runs: see $(FUZZ_DIR)/fuzz_$$t.log" >&2; \
	    exit 1; fi; \
	done

soak: | $(if $(VENV),setup)
	OMNIGEN_SOAK_LINES=$(SOAK_LINES) $(PY) -m pytest -q -s tests/test_soak.py
