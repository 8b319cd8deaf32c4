"""The firmware's generated pin map (board.h), robot constants (config.h) and the part's register
map (cpu_map.h): a pure render (the constants themselves are computed in
omnigen.plan.firmware_config).

`render_board(robot, source_name)` returns {"board.h": text, "config.h": text, "cpu_map.h":
text}; writing is the caller's (codegen.write_files). Units and formats: docs/firmware.md, docs/fixedpoint.md.
"""
from __future__ import annotations

from .. import mcu
from ..model import robot as robot_mod
from ..model.chassis import MODULES
from .codegen import render
from ..errors import UserError
from ..plan.compiled import compiled
# the constants config.h renders are computed in plan.firmware_config (named here too, for callers)
from ..plan.firmware_config import (  # noqa: F401
    DRIVE_SPEED_MAX_MM_S, Q16, SETTLE_TICKS_MAX, FirmwareConfig, ModuleConfig, accel_step_q16, firmware_config,
    max_step_q16, max_wheel_step_q16, pulse_to_ocr, sched_limits, servo_ocr_limits, straight_ocrs,
)

BOARD_FORMAT_VERSION = 1
CPU_MAP_FORMAT_VERSION = 1
CONFIG_FORMAT_VERSION = 2
# Spare pins for the tick probe, in order of preference (PD7 is free on the reference wiring).
PROBE_CANDIDATES = ("PD7", "PD6", "PD5", "PD4", "PG0", "PG1", "PF0", "PF1")


def _pin_fields(pin) -> dict:
    return {"pin": pin.name, "port": pin.port, "bit": pin.bit}


def probe_pin(robot) -> dict:
    used = {p.name for p in robot.pins.servo.values()} | {p.name for p in robot.pins.dir.values()} \
        | {p.name for p in robot.pins.ir.values()} | {robot.pins.motor_left.name, robot.pins.motor_right.name}
    used |= set(robot.sensor_pins())      # the gyro's TWI bus, the encoders
    for name in PROBE_CANDIDATES:
        if name not in used and name not in mcu.part_of(robot).uart0_pins:
            return {"pin": name, "port": name[1], "bit": int(name[2])}
    raise UserError(f"{robot.path}: pins: no spare pin for the tick probe (got all of "
                    f"{', '.join(PROBE_CANDIDATES)} in use; expected one of them free)")


def _bits(names) -> str:
    return "(" + " | ".join(f"(1U << {n})" for n in names) + ")"


def board_context(robot, source_name: str) -> dict:
    part = mcu.part_of(robot)
    servos = []
    timer_com: dict[str, list[str]] = {t: [] for t in part.servo_timers}
    for m in MODULES:
        pin = robot.pins.servo[m]
        ch = part.servo_pins[pin.name]                  # e.g. "1A"
        servos.append({"module": m, **_pin_fields(pin), "timer": ch[0], "channel": ch[1]})
        timer_com[ch[0]].append(f"(1U << COM{ch}1)")
    motors = []
    for side, pin in (("left", robot.pins.motor_left), ("right", robot.pins.motor_right)):
        out = part.motor_pins[pin.name]
        motors.append({"side": side, **_pin_fields(pin), "timer": out.timer + out.channel, "ocr": out.ocr,
                       "tccr": out.tccr, "mode": _bits(out.mode_bits), "com": _bits([out.com_bit])[1:-1]})
    gpio = [{"signal": f"dir_{m}", **_pin_fields(robot.pins.dir[m])} for m in MODULES]
    gpio += [{"signal": f"ir_{m}", **_pin_fields(robot.pins.ir[m])} for m in MODULES]
    return {
        "source": source_name,
        "robot_name": robot.name,
        "part_title": part.title,
        "format_version": BOARD_FORMAT_VERSION,
        "servos": servos,
        "timer_com": {t: " | ".join(v) if v else "0U" for t, v in timer_com.items()},
        "motors": motors,
        "gpio": gpio,
        "probe": probe_pin(robot),
        "probe_candidates": ", ".join(PROBE_CANDIDATES),
    }


def render_board(robot, source_name: str, table=None) -> dict[str, str]:
    """{"board.h": …, "config.h": …} for `robot`; `source_name` goes into the banners.

    `table` (omnigen.plan.tables.Table, optional) supplies the straight-ahead OCRs so that they
    equal the generated tables' kin_lookup(0) by construction."""
    return {
        "board.h": render("board.h.j2", **board_context(robot, source_name)),
        "cpu_map.h": render_cpu_map(mcu.part_of(robot), source_name),
        "config.h": render("config.h.j2", source=source_name, format_version=CONFIG_FORMAT_VERSION,
                           cfg=compiled(robot, table).config, imu=robot.imu,
                           encoders=_encoders_context(robot)),
    }


def _encoders_context(robot) -> dict | None:
    """config.h's [encoders] block: each side's Encoder by name and the odometry's constants
    (omnigen.twin.odom), or None (no block at all)."""
    enc = robot.encoders
    if enc is None:
        return None
    k = robot_mod.odometry_constants(robot)        # checked when the robot loaded
    return {"left": enc.left, "right": enc.right, "counts_per_rev": enc.counts_per_rev,
            "mm_q24_per_count": k.mm_q24_per_count, "track_mm": k.track_mm, "bam_per_dcount": k.bam_per_dcount}


def render_cpu_map(part, source_name: str) -> str:
    """cpu_map.h for `part` (an omnigen.mcu.Part): its register names under the firmware's."""
    return render("cpu_map.h.j2", source=source_name, format_version=CPU_MAP_FORMAT_VERSION, part=part,
                  regs=sorted(part.regs.items()))
