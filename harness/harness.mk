# Simulator harness (docs/harness.md): included by the top Makefile, or on its own:
#   make -f harness/harness.mk            # harness and its test fixture
# libsimavr has no usable pkg-config file (missing libelf.pc), hence the explicit flags.

HARNESS_BIN     := build/harness/omnigen-sim
HARNESS_FIXTURE := build/harness/fixture.elf
HARNESS_SRC     := $(wildcard harness/*.c)
HARNESS_HDR     := $(wildcard harness/*.h)
HARNESS_CC      ?= gcc
HARNESS_CFLAGS  ?= -O2 -g -std=gnu11 -Wall -Wextra -Werror
HARNESS_LDLIBS  := -lsimavr -lpthread -lutil -lm
HARNESS_AVR_CC  ?= avr-gcc

.PHONY: harness harness-fixture
harness: $(HARNESS_BIN) $(HARNESS_FIXTURE)
harness-fixture: $(HARNESS_FIXTURE)

# Built aside and renamed into place: another build of the same file beside this one (the
# suite's workers, omnigen.run.harness.harness_binary) never runs or overwrites a half-written one.
$(HARNESS_BIN): $(HARNESS_SRC) $(HARNESS_HDR) harness/harness.mk
	@mkdir -p $(@D)
	$(HARNESS_CC) $(HARNESS_CFLAGS) -I/usr/include/simavr -o $@.tmp$$$$ $(HARNESS_SRC) $(HARNESS_LDLIBS) \
	  && mv -f $@.tmp$$$$ $@

$(HARNESS_FIXTURE): tests/c/harness_fixture.c harness/harness.mk
	@mkdir -p $(@D)
	$(HARNESS_AVR_CC) -mmcu=atmega128 -DF_CPU=16000000UL -Os -Wall -Wextra -Werror -o $@.tmp$$$$ $< \
	  && mv -f $@.tmp$$$$ $@
