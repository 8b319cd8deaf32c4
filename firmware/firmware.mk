# Firmware build, flash and fuses (docs/firmware.md). Included by the top Makefile.
#
#   make firmware        generate build/gen (when stale), build build/omnigen.elf/.hex/.map,
#                        print avr-size and a one-screen summary (flash, RAM, worst stack)
#   make size            the summary again, for the ELF as built
#   make flash           program the flash: PROGRAMMER ?= usbasp, PORT ?= usb (avrdude -c/-P),
#                        AVRDUDE_EXTRA for more options (e.g. -B 10 for a slow chip clock)
#   make fuses           program the fuses (FUSE_* below; docs/firmware.md#fuses)
#   make docs-protocol   rewrite the generated table in docs/protocol.md from omnigen/protocol.py
#
# The compile flags are omnigen.toolchain's (`omnigen firmware-flags`), the ones `omnigen build`,
# the bench and the tests use too: defined once.

_firmware_saved_goal := $(.DEFAULT_GOAL)

BUILD      ?= build
ROBOT      ?= robots/zheng2013.toml
PY         ?= .venv/bin/python
OMNIGEN    ?= .venv/bin/omnigen

FW_GEN     := $(BUILD)/gen
FW_OBJ     := $(BUILD)/fw
FW_ELF     := $(BUILD)/omnigen.elf
FW_HEX     := $(FW_ELF:.elf=.hex)
FW_MAP     := $(FW_ELF:.elf=.map)
# Asked once, when first used (after the set-up has made the venv).
FW_CC       = $(eval FW_CC := $(shell $(OMNIGEN) firmware-flags cc))$(FW_CC)
FW_CFLAGS   = $(eval FW_CFLAGS := $(shell $(OMNIGEN) firmware-flags cflags))$(FW_CFLAGS)
FW_LDFLAGS  = $(eval FW_LDFLAGS := $(shell $(OMNIGEN) firmware-flags ldflags))$(FW_LDFLAGS)
FW_INCLUDE := -I$(FW_GEN) -Ifirmware -Ifirmware/core
FW_SRC     := $(wildcard firmware/*.c firmware/core/*.c)
FW_OBJS    := $(patsubst firmware/%.c,$(FW_OBJ)/%.o,$(FW_SRC))
FW_STAMP   := $(FW_GEN)/.generated

# Generation: board/config/tables/schedule into FW_GEN (`generate` creates FW_GEN, not the
# build directory above it: that one is made here).
FW_GENERATE ?= mkdir -p $(BUILD) && $(OMNIGEN) generate --robot $(ROBOT) --out $(FW_GEN)

.PHONY: firmware size flash fuses docs-protocol

define _fw_size
	@avr-size -C --mcu=atmega128 $(FW_ELF)
	@$(OMNIGEN) size $(FW_ELF) $(FW_OBJ)
endef

firmware: $(FW_ELF) $(FW_HEX)
	$(_fw_size)

$(FW_STAMP): $(ROBOT) $(wildcard omnigen/*.py omnigen/commands/*.py templates/*.j2) \
             | $(if $(VENV),$(VENV)/.installed)
	$(FW_GENERATE)
	@touch $@

$(FW_OBJ)/%.o: firmware/%.c $(FW_STAMP)
	@mkdir -p $(@D)
	$(FW_CC) $(FW_CFLAGS) $(FW_INCLUDE) -MMD -MP -c $< -o $@

# Generated sources are listed when the recipe runs (after generation), hence the loop.
$(FW_ELF): $(FW_OBJS) $(FW_STAMP)
	@rm -rf $(FW_OBJ)/gen && mkdir -p $(FW_OBJ)/gen
	@set -e; for src in $(FW_GEN)/*.c; do \
	  obj=$(FW_OBJ)/gen/$$(basename $${src%.c}).o; \
	  echo "$(FW_CC) ... -c $$src"; \
	  $(FW_CC) $(FW_CFLAGS) $(FW_INCLUDE) -c $$src -o $$obj; done
	$(FW_CC) $(FW_LDFLAGS) -Wl,-Map=$(FW_MAP) -o $@ $(FW_OBJS) $(FW_OBJ)/gen/*.o

$(FW_HEX): $(FW_ELF)
	avr-objcopy -O ihex -R .eeprom -R .fuse -R .lock $< $@

size: $(FW_ELF)
	$(_fw_size)

-include $(FW_OBJS:.o=.d)

# ---- programming (avrdude 7.1, part m128; never -F: a wrong signature must stop it) -------
PROGRAMMER    ?= usbasp
PORT          ?= usb
AVRDUDE       ?= avrdude
AVRDUDE_EXTRA ?=
AVRDUDE_CMD    = $(strip $(AVRDUDE) -p m128 -c $(PROGRAMMER) -P $(PORT) $(AVRDUDE_EXTRA))
_avrdude_check = command -v $(AVRDUDE) >/dev/null 2>&1 || { \
  echo "error: $(AVRDUDE) not found: install it (sudo apt-get install avrdude, or make setup)" >&2; exit 2; }
_avrdude_fail  = { echo "error: avrdude failed with the ATmega128 through \
PROGRAMMER=$(PROGRAMMER) PORT=$(PORT) (its own message is above): check that the programmer is plugged in and the ISP \
cable seated (ISP uses PE0/PE1: unplug the serial link), that the robot is powered, and the \
PROGRAMMER/PORT values (avrdude -c ? lists programmers); a chip still on its 1 MHz clock may \
need AVRDUDE_EXTRA=-B10" >&2; exit 2; }

flash: $(FW_HEX)
	@$(_avrdude_check)
	$(AVRDUDE_CMD) -U flash:w:$(FW_HEX):i || $(_avrdude_fail)

# The fuses for a 16 MHz crystal at 5 V (docs/firmware.md#fuses says why):
#   lfuse 0x3F  external crystal (CKSEL 1111, SUT 11), brown-out detection on at 4.0 V
#               (BODLEVEL programmed: 16 MHz is rated from 4.5 V, 2.7 V would be too low)
#   hfuse 0xC1  SPIEN and CKOPT programmed (full-swing oscillator for 16 MHz), JTAG off (PF4-7
#               free), EESAVE programmed: a chip erase at reflashing keeps the EEPROM, where a
#               stored schedule lives (FUSE_HFUSE=0xC9 without EESAVE)
#   efuse 0xFF  M103C off: the ATmega128 ships in ATmega103 compatibility mode (efuse 0xFD),
#               which changes the memory map and removes Timer3, USART1 and the extended
#               I/O this firmware uses; WDTON off (the firmware enables the watchdog itself)
FUSE_LFUSE ?= 0x3F
FUSE_HFUSE ?= 0xC1
FUSE_EFUSE ?= 0xFF

fuses:
	@$(_avrdude_check)
	@echo "fuses: lfuse=$(FUSE_LFUSE) hfuse=$(FUSE_HFUSE) efuse=$(FUSE_EFUSE): M103C off (native ATmega128 mode), EESAVE on (EEPROM kept across reflashing); see firmware/firmware.mk"
	$(AVRDUDE_CMD) -U lfuse:w:$(FUSE_LFUSE):m -U hfuse:w:$(FUSE_HFUSE):m -U efuse:w:$(FUSE_EFUSE):m \
	  || $(_avrdude_fail)

docs-protocol:
	$(PY) -m omnigen.protocol docs/protocol.md

# Included from another Makefile: do not take over its default goal.
ifneq ($(words $(MAKEFILE_LIST)),1)
.DEFAULT_GOAL := $(_firmware_saved_goal)
endif
