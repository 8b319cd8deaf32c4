"""The firmware's fixed timing, and the project's budgets: one definition each.

The firmware runs at 16 MHz on any part of omnigen.mcu (the robot file's `mcu.f_cpu_hz` admits
only that: every timer setting below follows from it). The chip's own facts (memories, pins,
fuses, tool names) are the part module's; the names below that read them are the default
part's (the ATmega128), for what does not depend on the robot's part.

The control tick is the servo frame: Timer1 and Timer3 in fast PWM mode 14 at prescaler 8 count 0.5 µs ticks up to ICR = 39,999, a 20 ms frame,
so the tick runs at 50 Hz and a pulse of N + 1 ticks is OCR = N. docs/firmware.md, "Timing".
"""
from __future__ import annotations

from . import mcu as _mcu

_DEFAULT = _mcu.default()
MCU = _DEFAULT.gcc_mmcu             # the default part's avr-gcc -mmcu ...
AVRDUDE_PART = _DEFAULT.avrdude_part  # ... and avrdude -p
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
# Fewest cycles between two of an encoder's A edges the firmware counts: its handler reads
# channel B before B changes, behind the longest interrupt that can hold it off (the control
# tick, <= 1000 cycles; a TWI interrupt, ~170), with B set half of it before each A edge. At the
# 50 Hz tick: 80 counts a frame, 4,000 a second (the robot file's counts_per_rev is checked
# against it at motor.max_wheel_speed_mm_s; the co-simulation spreads edges no closer).
ENCODER_MIN_EDGE_CYCLES = 4000

# The default part's memories (omnigen.mcu: each part's own), and the project's budgets for the
# firmware on every part (docs/performance.md): flash for the firmware itself (code, tables,
# data; the built-in schedule is reported apart and does not count), static RAM (data, bss,
# noinit).
FLASH_CHIP_BYTES = _DEFAULT.flash_bytes
RAM_CHIP_BYTES = _DEFAULT.ram_bytes
EEPROM_CHIP_BYTES = _DEFAULT.eeprom_bytes
FLASH_BUDGET_BYTES = 32 * 1024
FLASH_BUDGET_SENSORS_BYTES = 40 * 1024   # with a gyro or encoders: their drivers and the estimator
RAM_BUDGET_BYTES = 1536


def flash_budget_bytes(sensors: bool = False) -> int:
    """The firmware's flash budget for the features a robot enables: `sensors`, whether it has
    [imu] or [encoders] (Robot.has_sensors). The one place the budget is chosen."""
    return FLASH_BUDGET_SENSORS_BYTES if sensors else FLASH_BUDGET_BYTES

# The default part's fuses (each part's, and what they set: omnigen.mcu.<part>.PART.fuse_notes).
FUSES = dict(_DEFAULT.fuses)


def trim_q8(trim_us: float) -> int:
    """A servo trim as the firmware holds it: 1/256 of a servo tick (1/512 µs)."""
    return round(trim_us / SERVO_TICK_US * 256)
