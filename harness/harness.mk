# Simulator harness (docs/harness.md): included by the top Makefile, or on its own:
#   make -f harness/harness.mk            # harness and its test fixture
# The flags are omnigen.run.toolchain's (`omnigen firmware-flags harness-cflags` ...), the ones
# omnigen.run.harness builds with too: defined once.

OMNIGEN ?= .venv/bin/omnigen

HARNESS_BIN     := build/harness/omnigen-sim
HARNESS_FIXTURE := build/harness/fixture.elf
HARNESS_SRC     := $(wildcard harness/*.c)
HARNESS_HDR     := $(wildcard harness/*.h)
# Asked once, when first used.
HARNESS_CC      = $(eval HARNESS_CC := $(shell $(OMNIGEN) firmware-flags harness-cc))$(HARNESS_CC)
HARNESS_CFLAGS  = $(eval HARNESS_CFLAGS := $(shell $(OMNIGEN) firmware-flags harness-cflags))$(HARNESS_CFLAGS)
HARNESS_LDLIBS  = $(eval HARNESS_LDLIBS := $(shell $(OMNIGEN) firmware-flags harness-ldlibs))$(HARNESS_LDLIBS)
HARNESS_AVR_CC  = $(eval HARNESS_AVR_CC := $(shell $(OMNIGEN) firmware-flags cc))$(HARNESS_AVR_CC)
FIXTURE_CFLAGS  = $(eval FIXTURE_CFLAGS := $(shell $(OMNIGEN) firmware-flags fixture-cflags))$(FIXTURE_CFLAGS)

.PHONY: harness harness-fixture
harness: $(HARNESS_BIN) $(HARNESS_FIXTURE)
harness-fixture: $(HARNESS_FIXTURE)

# Built aside and renamed into place: another build of the same file beside this one (the
# suite's workers, omnigen.run.harness.harness_binary) never runs or overwrites a half-written one.
$(HARNESS_BIN): $(HARNESS_SRC) $(HARNESS_HDR) harness/harness.mk
	@mkdir -p $(@D)
	$(HARNESS_CC) $(HARNESS_CFLAGS) -o $@.tmp$$$$ $(HARNESS_SRC) $(HARNESS_LDLIBS) \
	  && mv -f $@.tmp$$$$ $@

$(HARNESS_FIXTURE): tests/c/harness_fixture.c harness/harness.mk
	@mkdir -p $(@D)
	$(HARNESS_AVR_CC) $(FIXTURE_CFLAGS) -o $@.tmp$$$$ $< \
	  && mv -f $@.tmp$$$$ $@
