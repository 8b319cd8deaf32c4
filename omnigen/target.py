"""The target and the firmware's fixed timing: one definition each.

The firmware runs on an ATmega128 at 16 MHz (the robot file's `mcu.f_cpu_hz` admits only that:
every timer setting below follows from it). Its control tick is the servo frame: Timer1 and
Timer3 in fast PWM mode 14 at prescaler 8 count 0.5 µs ticks up to ICR = 39,999, a 20 ms frame,
so the tick runs at 50 Hz and a pulse of N + 1 ticks is OCR = N. docs/firmware.md, "Timing".
"""
from __future__ import annotations

MCU = "atmega128"                   # avr-gcc -mmcu, avrdude -p m128
AVRDUDE_PART = "m128"
F_CPU_HZ = 16_000_000
SERVO_PRESCALER = 8
SERVO_TICK_US = SERVO_PRESCALER * 1e6 / F_CPU_HZ        # 0.5 µs: the servo PWM resolution
SERVO_TICKS_PER_US = F_CPU_HZ // SERVO_PRESCALER // 1_000_000
FRAME_US = 20_000                   # the servo frame, and the control tick
SERVO_TOP = int(FRAME_US / SERVO_TICK_US) - 1           # ICR1/ICR3 = 39,999
TICK_HZ = 1_000_000 // FRAME_US     # 50 control ticks a second
FRAME_S = FRAME_US / 1e6           # the same frame in seconds
CYCLES_PER_TICK = F_CPU_HZ // TICK_HZ                   # 320,000 CPU cycles a frame
PULSE_MAX_US = 19_000               # a pulse leaves at least 1 ms of low time in the frame

# The chip's memories, and the project's budgets for the firmware (docs/performance.md): flash
# for the firmware itself (code, tables, data; the built-in schedule is reported apart and does
# not count), static RAM (data, bss, noinit).
FLASH_CHIP_BYTES = 128 * 1024
RAM_CHIP_BYTES = 4 * 1024
EEPROM_CHIP_BYTES = 4 * 1024
FLASH_BUDGET_BYTES = 32 * 1024
RAM_BUDGET_BYTES = 1536

# The fuses for a 16 MHz crystal at 5 V (docs/firmware.md, "Fuses"):
#   lfuse 0x3F  external crystal (CKSEL 1111, SUT 11), brown-out detection on at 4.0 V
#               (BODLEVEL programmed: 16 MHz is rated from 4.5 V, 2.7 V would be too low)
#   hfuse 0xC1  SPIEN and CKOPT programmed (full-swing oscillator for 16 MHz), JTAG off (PF4-7
#               free), EESAVE programmed: a chip erase at reflashing keeps the EEPROM, where the
#               settings and a stored schedule live (0xC9 without EESAVE)
#   efuse 0xFF  M103C off: the ATmega128 ships in ATmega103 compatibility mode (efuse 0xFD),
#               which changes the memory map and removes Timer3, USART1 and the extended I/O
#               this firmware uses; WDTON off (the firmware enables the watchdog itself)
FUSES = {"lfuse": 0x3F, "hfuse": 0xC1, "efuse": 0xFF}


def trim_q8(trim_us: float) -> int:
    """A servo trim as the firmware holds it: 1/256 of a servo tick (1/512 µs)."""
    return round(trim_us / SERVO_TICK_US * 256)
