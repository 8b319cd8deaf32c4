"""Load and validate a robot description (TOML) into a frozen dataclass tree.

Every error names the file and the dotted key: `FILE: KEY: what is wrong (got X; expected Y)`.
The schema below is the single source of the keys, their types, ranges, defaults, units and
docs; the tables in docs/robot.md are generated from it (omnigen.dev.robot_doc, `make docs-robot`).
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import inputs, mcu, target
from .boards import board_for, looks_like_board_pin
from .chassis import MODULES
from ..errors import UserError, toml_error

REQUIRED = object()


class Optional(dict):
    """A table of the schema the file may leave out altogether (the robot has no such part):
    its keys are checked and defaulted only when the table is there."""

# The default part's output-compare pins as the firmware drives them (omnigen.mcu): which timer
# channel drives each.
_PART = mcu.default()
SERVO_PINS = _PART.servo_pins
MOTOR_PINS = {pin: o.timer for pin, o in _PART.motor_pins.items()}
UART0_PINS = _PART.uart0_pins
PORT_WIDTH = dict(_PART.ports)


@dataclass(frozen=True)
class Key:
    """One key of the schema: its type, default (REQUIRED if none) and allowed range, and for
    docs/robot.md (omnigen.dev.robot_doc) its unit and a line of doc."""
    type: type
    default: Any = REQUIRED
    lo: float | None = None          # inclusive lower bound
    hi: float | None = None          # inclusive upper bound
    lo_open: bool = False            # lower bound exclusive
    choices: tuple | None = None
    pin: bool = False
    unit: str = ""                   # "" for none (flags, names, pins)
    doc: str = ""                    # one line: what the key means
    allowed: str = ""                # the docs' "allowed" when a check elsewhere decides it
    form: str = ""                   # one of two alternative sets of keys ("paper", "bench"): see GEOMETRY_FORMS


def _form(form: str, lo=None, hi=None, lo_open=False, unit="", doc="") -> Key:
    return Key(float, None, lo, hi, lo_open, unit=unit, doc=doc, form=form)


def _f(default=REQUIRED, lo=None, hi=None, lo_open=False, unit="", doc=""):
    return Key(float, default, lo, hi, lo_open, unit=unit, doc=doc)


NAME_RULE = "1-32 letters, digits, '_', '.', '-'"
# A trim is stored in 1/256 of a 0.5 µs tick as an int16 in the firmware: at most ±64 µs.
TRIM_RANGE_MAX_US = 60.0
# A side's gain: the firmware divides the duty by it (a Q2.14 factor), and the duty cap with it,
# so the wheel's true speed stays within motor.max_wheel_speed_mm_s. Calibration, trusted within
# what a real motor of a side needs (±25 %): the cap is never more than 4/3 of the model's.
GAIN_MIN, GAIN_MAX = 0.75, 1.25
BATTERY_DIVIDER_MAX = 6.0           # 30 V onto the 5 V ADC input
# The longest pulse the 20 ms servo frame allows (omnigen.target).
PULSE_MAX_FRAME_US = target.PULSE_MAX_US
PIVOT_DISTANCE_MAX_MM = 2000.0
# The robot file's two ways of giving the steering geometry: the paper's (the pivot's distance
# and angle from the chassis centre, the link and its angle to the wheel plane) or the bench's
# (wheelbase and track between the steering axes, the caster link and its angle). One per file.
GEOMETRY_FORMS = {"paper": ("pivot_distance_mm", "pivot_angle_deg", "link_mm", "link_wheel_angle_deg"),
                  "bench": ("wheelbase_mm", "track_mm", "caster_mm", "caster_angle_deg")}


def _outputs_allowed(pins_of) -> str:
    """Per part, the outputs the firmware drives (`pins_of(part)`: their port pins), with the
    board's names beside them; parts with the same pins share one entry."""
    groups: dict[tuple, list[str]] = {}
    for part in mcu.parts():
        groups.setdefault(tuple(pins_of(part)), []).append(part.name)
    out = []
    for pins, names in groups.items():
        boards = [board_for(n) for n in names if board_for(n)]
        shown = ", ".join(pins) + "".join(f" ({b.title}: {', '.join(b.board_name(p) for p in pins)})" for b in boards)
        out.append(f"{' and '.join(mcu.part(n).title for n in names)} {shown}")
    return "; ".join(out)


_SERVO_ALLOWED = "a Timer1 or Timer3 output: " + _outputs_allowed(lambda part: part.servo_pins)
_MOTOR_ALLOWED = "one Timer0 and one Timer2 output: " + _outputs_allowed(lambda part: part.motor_pins)
_GPIO_ALLOWED = "any free pin of the part"
# The MPU-6050's addresses (pin AD0), output rates the 1 kHz gyro rate divides into exactly,
# and full scales (FS_SEL 0..3).
IMU_ADDRESSES = (0x68, 0x69)
IMU_RATES_HZ = (50, 100, 125, 200, 250, 500, 1000)
IMU_FULL_SCALES_DEG_S = (250, 500, 1000, 2000)
# The MPU-6050's sensitivity is within ±3 % of its nominal LSB per °/s (datasheet, 25 °C): a
# correction beyond that is a wrong full scale or a bad measure, not the part's tolerance.
GYRO_SCALE_PPM_MAX = 30000
ENCODER_COUNTS_MAX = 65535          # a revolution's counts fit a 16-bit count


def _any_edge_allowed() -> str:
    out = []
    for part in mcu.parts():
        board = board_for(part.name)
        shown = ", ".join(f"{e.pin} (INT{e.n}" + (f", {board.board_name(e.pin)}" if board and board.board_name(e.pin)
                                                  else "") + ")" for e in part.any_edge_ints())
        out.append(f"{part.title} {shown}")
    return "an external interrupt that senses any edge: " + "; ".join(out)


_ANY_EDGE_ALLOWED = _any_edge_allowed()


def _pin_key(default: str, doc: str, allowed: str = _GPIO_ALLOWED) -> Key:
    return Key(str, default, pin=True, doc=doc, allowed=allowed)


SCHEMA: dict[str, dict[str, Key] | Key] = {
    "name": Key(str, REQUIRED, allowed=NAME_RULE,
                doc="the robot's name; the firmware's `version` reports it"),
    "geometry": {
        "pivot_distance_mm": _form("paper", lo=0, lo_open=True, hi=PIVOT_DISTANCE_MAX_MM, unit="mm",
                                   doc="AC: chassis centre A to the servo axis C"),
        "pivot_angle_deg": _form("paper", lo=0, lo_open=True, hi=90, unit="°", doc="∠BAC: AC from the lateral axis"),
        "link_mm": _form("paper", lo=0, lo_open=True, hi=2000, unit="mm",
                         doc="CD: servo axis C to the wheel contact point D"),
        "link_wheel_angle_deg": _form("paper", lo=0, hi=90, unit="°", doc="∠CDF: the link to the wheel plane"),
        "wheelbase_mm": _form("bench", lo=0, lo_open=True, hi=2 * PIVOT_DISTANCE_MAX_MM, unit="mm",
                              doc="front to rear steering axis (C), measured along the chassis"),
        "track_mm": _form("bench", lo=0, hi=2 * PIVOT_DISTANCE_MAX_MM, unit="mm",
                          doc="left to right steering axis (C), measured across the chassis"),
        "caster_mm": _form("bench", lo=0, lo_open=True, hi=2000, unit="mm",
                           doc="the caster link: steering axis C to the wheel's contact point D (= link_mm)"),
        "caster_angle_deg": _form("bench", lo=0, hi=90, unit="°",
                                  doc="with the wheels straight ahead, the link C→D from the chassis's long "
                                      "axis, pointing away from the centre and outward (= link_wheel_angle_deg)"),
        "wheel_radius_mm": _f(30.0, lo=0, lo_open=True, hi=1000, unit="mm",
                              doc="only draws the wheels in docs/figures/kinematics.png: the model, the "
                                  "tables and the firmware steer the contact point D, and "
                                  "`motor.full_duty_speed_mm_s` is already a wheel speed"),
        "wheel_width_mm": _f(20.0, lo=0, hi=1000, unit="mm",
                             doc="only for the width over the wheels (the spiral's spacing)"),
    },
    "servo": {
        "max_deg": _f(lo=0, lo_open=True, hi=90, unit="°",
                      doc="mechanical limit either way from servo zero (the radial direction AC), "
                          "not from straight ahead"),
        "center_pulse_us": _f(1500.0, lo=500, hi=2500, unit="µs", doc="pulse at servo zero"),
        "us_per_deg": _f(2000.0 / 180.0, lo=0, lo_open=True, hi=100, unit="µs/°",
                         doc="calibration slope (default 2000/180): pulse = center + angle·slope, "
                             "then reversal and trim"),
        "pulse_min_us": _f(1000.0, lo=100, hi=20000, unit="µs",
                           doc="the firmware's hard clamp, after trim; straight ahead must lie within"),
        "pulse_max_us": _f(2000.0, lo=100, hi=20000, unit="µs",
                           doc=f"the clamp's other end: above `pulse_min_us`, at most "
                               f"{PULSE_MAX_FRAME_US} (the 20 ms frame)"),
        "slew_deg_per_s": _f(300.0, lo=0, lo_open=True, hi=100000, unit="°/s",
                             doc="servo slew rate: the simulator's servo model, the planner's κ-rate "
                                 "limit, the settle before a run moves"),
        "dead_time_ms": _f(20.0, lo=0, hi=1000, unit="ms",
                           doc="servo dead time: the simulator's servo model, the settle before a run moves"),
        "presteer_ms": _f(20.0, lo=0, hi=1000, unit="ms",
                          doc="the firmware commands the curvature this far ahead, for the servos' lag "
                              "(docs/sim.md)"),
        "deadband_us": _f(0.0, lo=0, hi=100, unit="µs",
                          doc="the simulator's servo model: a pulse change smaller than this from where the "
                              "servo stopped does not move it (0: none; hobby servos have 1-8 µs, docs/sim.md)"),
        "trim_range_us": _f(50.0, lo=0, hi=TRIM_RANGE_MAX_US, unit="µs",
                            doc="the firmware accepts trims up to this either way at run time (`omnigen "
                                "config`); radius_min keeps every pulse within the limits for any of them"),
    },
    "modules": {m: {"trim_us": _f(0.0, lo=-TRIM_RANGE_MAX_US, hi=TRIM_RANGE_MAX_US, unit="µs",
                                  doc="added to the module's pulse after the lookup (at most "
                                      "`servo.trim_range_us` either way)"),
                    "reversed": Key(bool, False,
                                    doc="servo mounted the other way: its angle is negated about servo zero"),
                    "motor_reversed": Key(bool, False,
                                          doc="the module's motor is wired the other way: its direction "
                                              "pin is inverted")}
                for m in MODULES},
    "motor": {
        "full_duty_speed_mm_s": _f(540.0, lo=0, lo_open=True, hi=100000, unit="mm/s",
                                   doc="wheel speed at duty 256/256 (linear through zero; duty = "
                                       "(OCR + 1)/256 while the output is on), at `battery.nominal_v`"),
        "max_wheel_speed_mm_s": _f(200.0, lo=0, lo_open=True, hi=100000, unit="mm/s",
                                   doc="per-wheel limit: desaturation scales the chassis speed to keep "
                                       "every wheel under it; at most `full_duty_speed_mm_s`"),
        "left_gain": _f(1.0, lo=GAIN_MIN, hi=GAIN_MAX, unit="×",
                        doc="the left motors' speed over `full_duty_speed_mm_s`'s at the same duty "
                            "(`omnigen calibrate motors` measures it)"),
        "right_gain": _f(1.0, lo=GAIN_MIN, hi=GAIN_MAX, unit="×", doc="the same for the right motors"),
    },
    "drive": {
        "max_speed_mm_s": _f(120.0, lo=0, lo_open=True, hi=100000, unit="mm/s",
                             doc="chassis speed at A (the paper's 12 cm/s)"),
        "accel_mm_s2": _f(200.0, lo=0, lo_open=True, hi=100000, unit="mm/s²",
                          doc="acceleration limit: the schedule's ramps, the firmware's ramp"),
        "drive_timeout_ms": Key(int, 1000, 20, 60000, unit="ms",
                                doc="deadman: a `drive` lasts this long after its last line"),
        "radius_straight_mm": _f(0.0, lo=0, hi=1e9, unit="mm",
                                 doc="above this |R| a command is straight; 0 = derived from the servo "
                                     "resolution (docs/kinematics.md#radius_straight)"),
    },
    "ir": {
        "active_low": Key(bool, True, doc="sensor output low = obstacle (TCRT5000/FC-51 style; pull-ups on)"),
        "clear_ms": Key(int, 500, 0, 60000, unit="ms",
                        doc="the sensors that stopped the robot must read clear this long before it "
                            "goes on"),
        "on_clear": Key(str, "resume", choices=("resume", "abort"),
                        doc="after the obstacle clears the drive or run goes on (`resume`) or ends "
                            "(`abort`)"),
    },
    "battery": Optional({
        "pin": _pin_key("PF0", "the ADC input of the battery divider (PF0..PF7 = ADC0..ADC7)",
                        "PF0 .. PF7"),
        "divider": _f(3.0, lo=1.0, hi=BATTERY_DIVIDER_MAX, unit="×",
                      doc="battery voltage over the voltage at the pin (the ADC reads against 5 V)"),
        "nominal_v": _f(12.0, lo=1.0, hi=30.0, unit="V",
                        doc="the voltage at which `motor.full_duty_speed_mm_s` holds: the duty is scaled "
                            "by nominal / measured"),
        "cutoff_v": _f(10.5, lo=0.0, hi=30.0, unit="V",
                       doc="below this (filtered) the robot stops and refuses to move (mode lowbat)"),
        "compensate": Key(bool, True, doc="scale the motor duty by nominal / measured voltage"),
    }),
    "cleaning": Optional({
        "width_mm": _f(lo=0, lo_open=True, hi=2000, unit="mm",
                       doc="width of the stripe the brush or suction mouth cleans, across the chassis "
                           "(at most the width over the wheels); without [cleaning]: the wheels' hull"),
        "offset_mm": _f(0.0, lo=-1000, hi=1000, unit="mm",
                        doc="the stripe's centre line from A along the chassis x axis (> 0: ahead; within "
                            "the hull's length)"),
    }),
    "imu": Optional({
        "address": Key(int, IMU_ADDRESSES[0], unit="7-bit address", allowed="0x68 or 0x69",
                       doc="the gyro's TWI address: 0x68 (= 104, the default) with its AD0 pin low, 0x69 with "
                           "AD0 high; SCL and SDA are the part's TWI pins, given up to it"),
        "sample_rate_hz": Key(int, 200, choices=IMU_RATES_HZ, unit="Hz",
                              doc="the gyro's output rate: 1 kHz (digital low-pass on) / (1 + SMPLRT_DIV), at "
                                  "least the 50 Hz control tick"),
        "full_scale_deg_s": Key(int, 250, choices=IMU_FULL_SCALES_DEG_S, unit="°/s",
                                doc="the gyro's range (FS_SEL): 131 LSB per °/s at 250, halved at each step up"),
        "yaw_axis": Key(str, "z", choices=("x", "y", "z"),
                        doc="the gyro axis that points up through the chassis (the board lying flat: z)"),
        "yaw_sign": Key(int, 1, choices=(1, -1), unit="×",
                        doc="the robot's yaw rate, counter-clockwise seen from above, is this times the axis's "
                            "reading (-1: the board mounted upside down or the axis pointing down)"),
        "gyro_scale_ppm": Key(int, 0, -GYRO_SCALE_PPM_MAX, GYRO_SCALE_PPM_MAX, unit="ppm",
                              doc="the gyro's scale correction: the firmware reads the heading × (1 + this / "
                                  "10⁶); a setting, measured by `omnigen calibrate gyro`"),
        "closed_loop": Key(bool, True, doc="the heading hold: the firmware corrects its curvature and crab angle "
                                           "by the gyro's heading (false: open loop, as without a gyro); a "
                                           "setting (docs/control.md)"),
    }),
    "encoders": Optional({
        **{f"{side}_{ch}": Key(str, REQUIRED, pin=True, allowed=_ANY_EDGE_ALLOWED if ch == "a" else _GPIO_ALLOWED,
                               doc=f"the {side} wheel encoder's channel A: both its edges interrupt (x2 decoding)"
                               if ch == "a" else f"the {side} wheel encoder's channel B: read in channel A's "
                                                 "handler for the direction (input)")
           for side in ("left", "right") for ch in ("a", "b")},
        "counts_per_rev": Key(int, REQUIRED, 2, ENCODER_COUNTS_MAX, unit="counts/rev",
                              doc="counts per wheel revolution at x2 decoding: both edges of channel A, i.e. "
                                  "twice the encoder's lines times the gear ratio to the wheel"),
        "left_reversed": Key(bool, False, doc="the left encoder counts down when the wheel rolls forward"),
        "right_reversed": Key(bool, False, doc="the same for the right encoder"),
        "speed_loop": Key(bool, True, doc="the wheel-speed loop: the firmware trims each side's duty (within "
                                          "±10 %) until its encoder counts what the plan asks, taking out a "
                                          "motor gain the file does not state (false: the duty as planned); a "
                                          "setting (docs/control.md)"),
    }),
    "pins": {
        **{f"servo_{m}": _pin_key(d, f"module {m}'s servo", _SERVO_ALLOWED)
           for m, d in zip(MODULES, ("PB5", "PB6", "PE3", "PE4"))},
        "motor_left": _pin_key("PB4", "PWM of the left motors (FL and RL)", _MOTOR_ALLOWED),
        "motor_right": _pin_key("PB7", "PWM of the right motors (FR and RR)", _MOTOR_ALLOWED),
        **{f"dir_{m}": _pin_key(f"PC{i}", f"module {m}'s motor direction: high = forward")
           for i, m in enumerate(MODULES)},
        **{f"ir_{m}": _pin_key(f"PA{i}", f"module {m}'s IR obstacle sensor (input, pull-up)")
           for i, m in enumerate(MODULES)},
    },
    "mcu": {
        "part": Key(str, mcu.DEFAULT_PART, choices=mcu.names(),
                    doc="the MCU the firmware is built for; atmega2560: an Arduino Mega 2560, whose header "
                        "names (D11, A0) the pins also take (docs/wiring.md)"),
        "f_cpu_hz": Key(int, 16000000, choices=(16000000,), unit="Hz",
                        doc="the clock: the timer and baud constants assume 16 MHz"),
        "baud": Key(int, 38400, choices=(9600, 19200, 38400, 76800, 250000, 500000), unit="bit/s",
                    doc="USART0's line rate: each choice within 0.2 % at 16 MHz (115200 would be 2.1 % off)"),
    },
}


@dataclass(frozen=True)
class Geometry:
    pivot_distance_mm: float
    pivot_angle_deg: float
    link_mm: float
    link_wheel_angle_deg: float
    wheel_radius_mm: float
    wheel_width_mm: float


@dataclass(frozen=True)
class Servo:
    max_deg: float
    center_pulse_us: float
    us_per_deg: float
    pulse_min_us: float
    pulse_max_us: float
    slew_deg_per_s: float
    dead_time_ms: float
    presteer_ms: float
    trim_range_us: float = 50.0
    deadband_us: float = 0.0


@dataclass(frozen=True)
class Module:
    trim_us: float
    reversed: bool
    motor_reversed: bool = False


@dataclass(frozen=True)
class Motor:
    full_duty_speed_mm_s: float
    max_wheel_speed_mm_s: float
    left_gain: float = 1.0
    right_gain: float = 1.0


@dataclass(frozen=True)
class Cleaning:
    width_mm: float
    offset_mm: float


@dataclass(frozen=True)
class Battery:
    pin: "Pin"
    divider: float
    nominal_v: float
    cutoff_v: float
    compensate: bool

    @property
    def adc_channel(self) -> int:
        return self.pin.bit


@dataclass(frozen=True)
class IMU:
    """An MPU-6050-class gyro on the part's TWI bus (omnigen.mcu's twi_pins)."""
    address: int
    sample_rate_hz: int
    full_scale_deg_s: int
    yaw_axis: str
    yaw_sign: int
    gyro_scale_ppm: int = 0
    closed_loop: bool = True

    @property
    def smplrt_div(self) -> int:
        """The gyro's SMPLRT_DIV register for the rate (digital low-pass on: a 1 kHz base)."""
        return 1000 // self.sample_rate_hz - 1

    @property
    def fs_sel(self) -> int:
        """GYRO_CONFIG's FS_SEL: 0..3 for 250..2000 °/s."""
        return IMU_FULL_SCALES_DEG_S.index(self.full_scale_deg_s)

    @property
    def lsb_per_deg_s(self) -> float:
        return 131.0 / (1 << self.fs_sel)


@dataclass(frozen=True)
class Encoder:
    """One side's quadrature encoder at x2 decoding: A on an any-edge INTn, B read in its handler."""
    a: "Pin"
    b: "Pin"
    int_n: int                 # channel A's external interrupt
    reversed: bool


@dataclass(frozen=True)
class Encoders:
    left: Encoder
    right: Encoder
    counts_per_rev: int
    speed_loop: bool = True


@dataclass(frozen=True)
class Drive:
    max_speed_mm_s: float
    accel_mm_s2: float
    drive_timeout_ms: int
    radius_straight_mm: float


@dataclass(frozen=True)
class IR:
    active_low: bool
    clear_ms: int
    on_clear: str


@dataclass(frozen=True)
class Pin:
    port: str      # "A".."L", as the part has them
    bit: int

    @property
    def name(self) -> str:
        return f"P{self.port}{self.bit}"


@dataclass(frozen=True)
class Pins:
    servo: dict[str, Pin]     # by module
    motor_left: Pin
    motor_right: Pin
    dir: dict[str, Pin]
    ir: dict[str, Pin]


@dataclass(frozen=True)
class MCU:
    f_cpu_hz: int
    baud: int
    part: str = mcu.DEFAULT_PART      # omnigen.mcu's part name


@dataclass(frozen=True)
class Robot:
    name: str
    path: str                  # as given, for messages and banners
    sha256: str                # of the file's text in UTF-8 (no byte-order mark): the firmware reports it
    geometry: Geometry
    servo: Servo
    modules: dict[str, Module] = field(hash=False)
    motor: Motor = None
    drive: Drive = None
    ir: IR = None
    pins: Pins = None
    mcu: MCU = None
    battery: Battery | None = None     # no [battery]: no voltage measured, no compensation
    cleaning: Cleaning | None = None   # no [cleaning]: the wheels' hull is what is cleaned
    imu: IMU | None = None             # no [imu]: no gyro, the TWI pins are free
    encoders: Encoders | None = None   # no [encoders]: no wheel odometry

    @property
    def has_sensors(self) -> bool:
        """Whether the robot has a gyro or encoders (the firmware's larger flash budget)."""
        return self.imu is not None or self.encoders is not None

    def sensor_pins(self) -> dict[str, str]:
        """{port pin: signal} of the gyro's TWI bus and the encoders: the pins nothing else may take."""
        out = {}
        if self.imu is not None:
            scl, sda = mcu.part(self.mcu.part).twi_pins
            out.update({scl: "imu SCL", sda: "imu SDA"})
        if self.encoders is not None:
            for side in ("left", "right"):
                e = getattr(self.encoders, side)
                out.update({e.a.name: f"encoders.{side}_a", e.b.name: f"encoders.{side}_b"})
        return out


def schema_key(key: str) -> Key | None:
    """The schema's Key of a dotted key (`modules.FL.trim_us`), or None when the robot file has
    no such key."""
    node: Any = SCHEMA
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node if isinstance(node, Key) else None


def _describe(t) -> str:
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string"}[t]


def got_text(value: Any) -> str:
    """A value for an error line: an integer of hundreds of digits (TOML's are unbounded in
    Python) shortened to its first digits and its length."""
    try:
        text = repr(value)
    except ValueError:                  # more digits than Python converts to text
        return f"{'-' if value < 0 else ''}an integer of {value.bit_length()} bits"
    if isinstance(value, int) and len(text) > 40:
        return f"{text[:12]}... ({len(text.lstrip('-'))} digits)"
    return text


def _range_text(spec: Key) -> str:
    lo = f"{'>' if spec.lo_open else '>='} {spec.lo:g}" if spec.lo is not None else ""
    hi = f"<= {spec.hi:g}" if spec.hi is not None else ""
    return " and ".join(t for t in (lo, hi) if t) or "a finite number"


def _check_value(path: str, key: str, spec: Key, value: Any) -> Any:
    def fail(what: str, expected: str):
        raise UserError(f"{path}: {key}: {what} (got {got_text(value)}; expected {expected})")

    if spec.type is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail("wrong type", _describe(float))
        try:
            value = float(value)
        except OverflowError:           # an integer beyond any float: beyond every range too
            fail("out of range", _range_text(spec))
        if not math.isfinite(value):
            fail("not a finite number", "a finite number")
    elif spec.type is int:
        if isinstance(value, bool) or not isinstance(value, int):
            fail("wrong type", _describe(int))
    elif not isinstance(value, spec.type):
        fail("wrong type", _describe(spec.type))
    if spec.choices is not None and value not in spec.choices:
        fail("not allowed", "one of " + ", ".join(map(str, spec.choices)))
    if spec.lo is not None and (value < spec.lo or (spec.lo_open and value == spec.lo)):
        fail("out of range", _range_text(spec))
    if spec.hi is not None and value > spec.hi:
        fail("out of range", f"<= {spec.hi:g}")
    return value                    # a pin is resolved against the part once it is known (_resolve_pins)


def _walk(path: str, prefix: str, schema: dict, data: dict) -> dict:
    """Check `data` against `schema`, fill defaults, return a plain nested dict."""
    out: dict[str, Any] = {}
    for key in data:
        if key not in schema:
            known = ", ".join(schema)
            from .true_robot import SECTIONS as TRUE_ROBOT_KEYS     # here: true_robot imports this module
            hint = (": this is a true-robot file, `omnigen sim --true-robot FILE` takes it (docs/sim.md), "
                    "--robot a robot file (docs/robot.md)") if not prefix and key in (*TRUE_ROBOT_KEYS, "seed") else ""
            raise UserError(f"{path}: {prefix}{key}: unknown key (got {key!r}; expected one of {known}{hint})")
    for key, spec in schema.items():
        dotted = f"{prefix}{key}"
        if isinstance(spec, Optional) and key not in data:
            out[key] = None
        elif isinstance(spec, dict):
            sub = data.get(key, {})
            if not isinstance(sub, dict):
                raise UserError(f"{path}: {dotted}: wrong type (got {sub!r}; expected a table [{dotted}])")
            out[key] = _walk(path, dotted + ".", spec, sub)
        elif key in data:
            out[key] = _check_value(path, dotted, spec, data[key])
        elif spec.form:             # one of two forms: which must be there is _geometry_form's to say
            out[key] = None
        elif spec.default is REQUIRED:
            raise UserError(f"{path}: {dotted}: missing key (got nothing; expected {_describe(spec.type)})")
        else:
            out[key] = spec.default
    return out


def _pin(name: str) -> Pin:
    m = mcu.PIN_RE.match(name)
    return Pin(m.group(1), int(m.group(2)))


def resolve_pin(part_name: str, name: str) -> str | None:
    """A pin as the robot file may give it, as the port pin it is ("D11" -> "PB5" on the Mega's
    ATmega2560; "PB5" -> "PB5"), or None when the part (and its board) has no such pin."""
    board = board_for(part_name)
    if board is not None and name in board.pins:
        return board.pins[name]
    return name if mcu.part(part_name).is_pin(name) else None


def _shown(part_name: str, pin: str) -> str:
    """A port pin for an error line, with the board's name beside it where there is one."""
    board = board_for(part_name)
    other = board.board_name(pin) if board else None
    return f"{pin} ({other})" if other else pin


def _resolve_pins(path: str, part_name: str, d: dict) -> None:
    """Every pin of the file (pins.*, battery.pin) as its port pin, in place: a name the part
    (or its board) does not have is one error line naming the key, the value and the fix."""
    part, board = mcu.part(part_name), board_for(part_name)
    keys = [("pins", k) for k in d["pins"]] + ([("battery", "pin")] if d["battery"] is not None else [])
    if d["encoders"] is not None:
        keys += [("encoders", k) for k in ENCODER_PIN_KEYS]
    for section, key in keys:
        value = d[section][key]
        port_pin = resolve_pin(part_name, value)
        if port_pin is not None:
            d[section][key] = port_pin
            continue
        names = f"a port pin ({part.pin_hint})" + (f" or {board.pin_hint}" if board else "")
        if looks_like_board_pin(value) and board is None:
            why = f"not a pin of the {part.title}: board pin names are for a part on a known board"
            names = f"a port name ({part.pin_hint}), or mcu.part = \"atmega2560\" for the Mega's D/A names"
        elif board is not None and looks_like_board_pin(value):
            why = f"not a pin of the {board.title}"
        else:
            why = f"not a pin of the {part.title}"
        raise UserError(f"{path}: {section}.{key}: {why} (got {value!r}; expected {names})")


def _check_pins(path: str, pins: dict, part_name: str = mcu.DEFAULT_PART) -> Pins:
    part = mcu.part(part_name)
    servo_pins, motor_pins, uart0 = part.servo_pins, part.motor_pins, part.uart0_pins
    for m in MODULES:
        key = f"servo_{m}"
        if pins[key] not in servo_pins:
            raise UserError(f"{path}: pins.{key}: not a 16-bit timer output the servos use on the {part.title} "
                            f"(got {_shown(part_name, pins[key])}; expected one of "
                            f"{', '.join(_shown(part_name, p) + f' = OC{c}' for p, c in servo_pins.items())})")
    for key in ("motor_left", "motor_right"):
        if pins[key] not in motor_pins:
            raise UserError(f"{path}: pins.{key}: not an 8-bit timer output the motors use on the {part.title} "
                            f"(got {_shown(part_name, pins[key])}; expected one of "
                            f"{', '.join(_shown(part_name, p) + ' = ' + f'OC{o.timer}{o.channel}' for p, o in motor_pins.items())})")
    left, right = motor_pins[pins["motor_left"]], motor_pins[pins["motor_right"]]
    if left.timer == right.timer:
        others = [_shown(part_name, p) for p, o in motor_pins.items() if o.timer != left.timer]
        what = "same pin as" if left.pin == right.pin else f"on Timer{right.timer} as"
        raise UserError(f"{path}: pins.motor_right: {what} motor_left (got {_shown(part_name, pins['motor_right'])}; "
                        f"expected a pin of the other 8-bit timer, one motor side each: {', '.join(others)})")
    seen: dict[str, str] = {}
    for key, name in pins.items():
        if name in uart0:
            raise UserError(f"{path}: pins.{key}: reserved for USART0, the serial link (got {_shown(part_name, name)}; "
                            f"expected a pin other than {', '.join(_shown(part_name, p) for p in uart0)})")
        if name in seen:
            raise UserError(f"{path}: pins.{key}: already used by pins.{seen[name]} (got {_shown(part_name, name)}; "
                            "expected a free pin)")
        seen[name] = key
    return Pins(
        servo={m: _pin(pins[f"servo_{m}"]) for m in MODULES},
        motor_left=_pin(pins["motor_left"]),
        motor_right=_pin(pins["motor_right"]),
        dir={m: _pin(pins[f"dir_{m}"]) for m in MODULES},
        ir={m: _pin(pins[f"ir_{m}"]) for m in MODULES},
    )


def _check_battery(path: str, battery: dict | None, pins: dict, part_name: str = mcu.DEFAULT_PART) -> Battery | None:
    if battery is None:
        return None
    pin = battery["pin"]
    # ADMUX's channels 0..7: PF0..PF7 on both parts (the ATmega2560's PK inputs need MUX5)
    if not pin.startswith("PF"):
        raise UserError(f"{path}: battery.pin: not an ADC input the firmware reads (got {_shown(part_name, pin)}; "
                        f"expected one of {', '.join(_shown(part_name, f'PF{i}') for i in range(8))})")
    if pin in pins.values():
        used = next(k for k, v in pins.items() if v == pin)
        raise UserError(f"{path}: battery.pin: already used by pins.{used} (got {_shown(part_name, pin)}; "
                        "expected a free PF pin)")
    if battery["cutoff_v"] >= battery["nominal_v"]:
        raise UserError(f"{path}: battery.cutoff_v: not below nominal_v (got {battery['cutoff_v']:g}; "
                        f"expected < {battery['nominal_v']:g} V)")
    return Battery(**{**battery, "pin": _pin(pin)})


ENCODER_PIN_KEYS = ("left_a", "left_b", "right_a", "right_b")


def _check_imu(path: str, imu: dict | None) -> IMU | None:
    if imu is None:
        return None
    if imu["address"] not in IMU_ADDRESSES:
        raise UserError(f"{path}: imu.address: not an MPU-6050 address (got {imu['address']:#04x}; expected 0x68 "
                        "with AD0 low or 0x69 with AD0 high)")
    return IMU(**imu)


def _check_sensor_pins(path: str, d: dict, part_name: str) -> None:
    """The TWI pins given up to [imu], the encoders' A on any-edge interrupts, no pin twice
    (pins.* and battery.pin are checked against each other before)."""
    part = mcu.part(part_name)
    used = {v: f"pins.{k}" for k, v in d["pins"].items()}
    if d["battery"] is not None:
        used[d["battery"]["pin"]] = "battery.pin"
    if d["imu"] is not None:
        scl, sda = part.twi_pins
        for pin, what in ((scl, "SCL"), (sda, "SDA")):
            if pin in used:
                raise UserError(f"{path}: {used[pin]}: reserved for the TWI bus's {what}, which [imu] uses (got "
                                f"{_shown(part_name, pin)}; expected a pin other than {_shown(part_name, scl)} and "
                                f"{_shown(part_name, sda)}, or no [imu])")
        twi = {scl: "SCL", sda: "SDA"}
    else:
        twi = {}
    enc = d["encoders"]
    if enc is None:
        return
    uart0 = part.uart0_pins
    any_edge = part.any_edge_ints()
    for key in ENCODER_PIN_KEYS:
        pin, dotted = enc[key], f"encoders.{key}"
        if key.endswith("_a") and part.ext_int(pin) not in any_edge:
            e = part.ext_int(pin)
            why = (f"INT{e.n} senses one edge only (falling or rising) on the {part.title}, not both"
                   if e is not None else "not an external interrupt pin")
            raise UserError(f"{path}: {dotted}: {why} (got {_shown(part_name, pin)}; expected an any-edge interrupt "
                            f"pin: {', '.join(_shown(part_name, x.pin) + f' = INT{x.n}' for x in any_edge)})")
        if pin in uart0:
            raise UserError(f"{path}: {dotted}: reserved for USART0, the serial link (got {_shown(part_name, pin)}; "
                            f"expected a pin other than {', '.join(_shown(part_name, p) for p in uart0)})")
        if pin in twi:
            raise UserError(f"{path}: {dotted}: reserved for the TWI bus's {twi[pin]}, which [imu] uses (got "
                            f"{_shown(part_name, pin)}; expected a pin other than "
                            f"{' and '.join(_shown(part_name, p) for p in twi)})")
        if pin in used:
            raise UserError(f"{path}: {dotted}: already used by {used[pin]} (got {_shown(part_name, pin)}; "
                            "expected a free pin)")
        used[pin] = dotted


def _check_encoders(enc: dict | None, part_name: str) -> Encoders | None:
    if enc is None:
        return None
    part = mcu.part(part_name)

    def side(s: str) -> Encoder:
        return Encoder(a=_pin(enc[f"{s}_a"]), b=_pin(enc[f"{s}_b"]), int_n=part.ext_int(enc[f"{s}_a"]).n,
                       reversed=enc[f"{s}_reversed"])
    return Encoders(left=side("left"), right=side("right"), counts_per_rev=enc["counts_per_rev"],
                    speed_loop=enc["speed_loop"])


def _check_trims(path: str, servo: dict, modules: dict) -> None:
    for m in MODULES:
        trim = modules[m]["trim_us"]
        if abs(trim) > servo["trim_range_us"]:
            raise UserError(f"{path}: modules.{m}.trim_us: beyond servo.trim_range_us (got {trim:g}; expected "
                            f"within ±{servo['trim_range_us']:g} µs, or a larger servo.trim_range_us)")


def paper_from_bench(wheelbase_mm: float, track_mm: float, caster_mm: float, caster_angle_deg: float) -> dict:
    """The paper's geometry keys from the bench's: the steering axes sit at (±wheelbase/2,
    ±track/2) from the chassis centre A, so AC = ½·hypot(wheelbase, track) and ∠BAC, AC from the
    lateral axis, = atan(wheelbase / track); with the wheels straight ahead the wheel plane is
    the forward axis, so the link's angle from it is ∠CDF."""
    return {"pivot_distance_mm": 0.5 * math.hypot(wheelbase_mm, track_mm),
            "pivot_angle_deg": math.degrees(math.atan2(wheelbase_mm, track_mm)),
            "link_mm": caster_mm, "link_wheel_angle_deg": caster_angle_deg}


def bench_from_paper(pivot_distance_mm: float, pivot_angle_deg: float, link_mm: float,
                     link_wheel_angle_deg: float) -> dict:
    """The bench's geometry keys from the paper's (the inverse of paper_from_bench)."""
    a = math.radians(pivot_angle_deg)
    return {"wheelbase_mm": 2.0 * pivot_distance_mm * math.sin(a), "track_mm": 2.0 * pivot_distance_mm * math.cos(a),
            "caster_mm": link_mm, "caster_angle_deg": link_wheel_angle_deg}


def bench_geometry(geometry) -> dict:
    """A loaded robot's geometry in the bench's keys."""
    return bench_from_paper(geometry.pivot_distance_mm, geometry.pivot_angle_deg, geometry.link_mm,
                            geometry.link_wheel_angle_deg)


def _geometry_form(path: str, geometry: dict) -> dict:
    """The geometry in the paper's keys, from whichever form the file gives (one only; the one
    place the bench form is converted)."""
    given = {form: [k for k in keys if geometry[k] is not None] for form, keys in GEOMETRY_FORMS.items()}
    paper, bench = GEOMETRY_FORMS["paper"], GEOMETRY_FORMS["bench"]
    if given["paper"] and given["bench"]:
        raise UserError(f"{path}: geometry.{given['bench'][0]}: not with geometry.{given['paper'][0]} (got both "
                        f"forms of the geometry; expected one per file: the paper's {', '.join(paper)} or the "
                        f"bench's {', '.join(bench)})")
    form = "bench" if given["bench"] else "paper"
    for key in GEOMETRY_FORMS[form]:
        if geometry[key] is None:
            other = f"; or the {'paper' if form == 'bench' else 'bench'}'s " + ", ".join(
                GEOMETRY_FORMS["paper" if form == "bench" else "bench"]) if not given[form] else ""
            raise UserError(f"{path}: geometry.{key}: missing key (got nothing; expected a number: the {form} "
                            f"form needs {', '.join(GEOMETRY_FORMS[form])}{other})")
    out = {k: v for k, v in geometry.items() if k not in bench}
    if form == "bench":
        out.update(paper_from_bench(*(geometry[k] for k in bench)))
        if out["pivot_distance_mm"] > PIVOT_DISTANCE_MAX_MM:
            raise UserError(f"{path}: geometry.wheelbase_mm: with track_mm, the steering axes lie "
                            f"{out['pivot_distance_mm']:.1f} mm from the chassis centre (got wheelbase_mm "
                            f"{geometry['wheelbase_mm']:g}, track_mm {geometry['track_mm']:g}; expected at most "
                            f"{PIVOT_DISTANCE_MAX_MM:g} mm, hypot(wheelbase, track) <= {2 * PIVOT_DISTANCE_MAX_MM:g})")
    return out


def _check_motor(path: str, motor: dict) -> None:
    # A wheel cannot go faster than full duty drives it: a limit above that would let the
    # planner ask for speeds the motors never reach.
    if motor["max_wheel_speed_mm_s"] > motor["full_duty_speed_mm_s"]:
        raise UserError(f"{path}: motor.max_wheel_speed_mm_s: above motor.full_duty_speed_mm_s, the wheel speed "
                        f"at full duty (got {motor['max_wheel_speed_mm_s']:g}; expected <= "
                        f"{motor['full_duty_speed_mm_s']:g} mm/s: lower max_wheel_speed_mm_s, or measure "
                        "full_duty_speed_mm_s again)")


def read_toml_file(path: str | Path, expected: str) -> str:
    """The text of a TOML file the user named: the one loader of the robot file and the true
    robot. `expected`: what the error line says the file should be."""
    try:
        # utf-8-sig: a byte-order mark some editors put first is not TOML, and not the file's content
        return inputs.read_text(path, encoding="utf-8-sig")
    except FileNotFoundError:
        raise UserError(f"{path}: (file): not found (got {str(path)!r}; expected {expected})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{path}: (file): cannot be read ({e}; expected a readable UTF-8 TOML file)") from None


def parse_toml(text: str, path: str, doc: str) -> dict:
    """TOML text as a dict; `doc`: the page that describes the file, for the error line."""
    try:
        return tomllib.loads(text)
    except ValueError as e:             # TOMLDecodeError, or an integer of too many digits
        raise UserError(f"{path}: (file): not valid TOML (got {toml_error(e)}; expected TOML as in {doc})") from None


def parse(text: str, path: str = "<robot>") -> Robot:
    """Parse and validate robot TOML text. Raises UserError with one line."""
    data = parse_toml(text, path, "docs/robot.md")
    d = _walk(path, "", SCHEMA, data)
    part_name = d["mcu"]["part"]
    _resolve_pins(path, part_name, d)
    servo = d["servo"]
    if servo["pulse_min_us"] >= servo["pulse_max_us"]:
        raise UserError(f"{path}: servo.pulse_max_us: not above pulse_min_us "
                        f"(got {servo['pulse_max_us']!r}; expected > {servo['pulse_min_us']!r})")
    if servo["pulse_max_us"] > PULSE_MAX_FRAME_US:
        raise UserError(f"{path}: servo.pulse_max_us: longer than the servo frame allows "
                        f"(got {servo['pulse_max_us']!r}; expected <= {PULSE_MAX_FRAME_US})")
    _check_trims(path, servo, d["modules"])
    _check_motor(path, d["motor"])
    imu = _check_imu(path, d["imu"])
    robot = Robot(
        name=d["name"],
        path=path,
        sha256=hashlib.sha256(text.encode()).hexdigest(),
        geometry=Geometry(**_geometry_form(path, d["geometry"])),
        servo=Servo(**servo),
        modules={m: Module(**d["modules"][m]) for m in MODULES},
        motor=Motor(**d["motor"]),
        drive=Drive(**d["drive"]),
        ir=IR(**d["ir"]),
        pins=_check_pins(path, d["pins"], part_name),
        mcu=MCU(**d["mcu"]),
        battery=_check_battery(path, d["battery"], d["pins"], part_name),
        cleaning=Cleaning(**d["cleaning"]) if d["cleaning"] is not None else None,
    )
    _check_sensor_pins(path, d, part_name)
    robot = dataclasses.replace(robot, imu=imu, encoders=_check_encoders(d["encoders"], part_name))
    if not re.fullmatch(r"[A-Za-z0-9_.-]{1,32}", robot.name):
        raise UserError(f"{path}: name: not a plain name (got {robot.name!r}; expected {NAME_RULE})")
    from .kinematics import check_straight_ahead  # numpy: not at import (omnigen config's start)
    check_straight_ahead(robot)
    if robot.cleaning is not None:
        from .footprint import check_stripe     # shapely: only for a robot with [cleaning]
        check_stripe(robot)
    if robot.encoders is not None:
        odometry_constants(robot)
    return robot


@dataclass(frozen=True)
class OdometryConstants:
    """What config.h's [encoders] block states for the pose estimate (docs/sensors.md)."""
    mm_q24_per_count: int       # ENC_MM_Q24_PER_COUNT: a count's wheel travel, mm·2^24
    track_mm: float             # the side wheels' contact points apart, straight ahead
    bam_per_dcount: int         # ENC_BAM_PER_DCOUNT: a count of right-minus-left, 2^-32 turns


def odometry_constants(robot: Robot) -> OdometryConstants:
    """The encoders' constants for the firmware's odometry, both uint32s: a robot whose count
    is too coarse for them (a count's travel 256 mm or more, or a count of difference between
    the sides turning the heading a whole turn or more) is refused when the file loads, in one
    line naming encoders.counts_per_rev, before anything is planned."""
    from ..twin import odom
    from . import kinematics
    enc, radius = robot.encoders, robot.geometry.wheel_radius_mm
    fl = kinematics.contact_xy_mm(robot.geometry, "FL", kinematics.straight_servo_deg(robot.geometry))
    track = 2.0 * abs(fl[1])
    per_count = 2 * math.pi * radius / enc.counts_per_rev
    key = f"{robot.path}: encoders.counts_per_rev"
    if track < 1e-3:
        # the encoders' heading is the sides' difference over the track: none without one
        raise UserError(f"{robot.path}: encoders: the side wheels' contact points are {track:.3g} mm apart "
                        "straight ahead, so the encoders cannot tell a turn (got a robot with [encoders] and no "
                        "track; expected a geometry whose wheels stand apart across the chassis, or no [encoders])")
    # the other end: at the wheel limit the firmware keeps, edges closer than its handler counts
    from ..target import ENCODER_MIN_EDGE_CYCLES, F_CPU_HZ
    per_s = F_CPU_HZ / ENCODER_MIN_EDGE_CYCLES
    speed = robot.motor.max_wheel_speed_mm_s
    if speed / per_count > per_s:
        finest = int(per_s * 2 * math.pi * radius / speed)
        raise UserError(f"{key}: too fine for the firmware to count (got {enc.counts_per_rev}: a wheel at "
                        f"motor.max_wheel_speed_mm_s {speed:g} mm/s on a {radius:g} mm wheel turns "
                        f"{speed / per_count:.0f} counts a second; expected at most {per_s:.0f}, a "
                        f"counts_per_rev of at most {finest}, or a lower motor.max_wheel_speed_mm_s)")
    uint32_max = (1 << 32) - 1          # both constants are generated as uint32_t

    def fits(cpr: int) -> bool:
        return (odom.mm_q24_per_count(radius, cpr) <= uint32_max
                and odom.bam_per_difference_count(radius, cpr, track) <= uint32_max)
    if not fits(enc.counts_per_rev):
        least = max(int(2 * math.pi * radius / 256) + 1, math.ceil(radius / track))
        while least <= ENCODER_COUNTS_MAX and not fits(least):
            least += 1
        fix = (f"a counts_per_rev of at least {least}" if least <= ENCODER_COUNTS_MAX
               else "a smaller geometry.wheel_radius_mm or wheels wider apart: no counts_per_rev up to "
                    f"{ENCODER_COUNTS_MAX} fits")
        why = ("the odometry takes under 256 mm" if odom.mm_q24_per_count(radius, enc.counts_per_rev) > uint32_max
               else
               f"one count of difference between the sides would turn the heading a whole turn or more on the "
               f"{track:.1f} mm track")
        raise UserError(f"{key}: {enc.counts_per_rev} counts a revolution of a {radius:g} mm wheel are "
                        f"{per_count:.1f} mm a count; {why} ({fix})")
    return OdometryConstants(odom.mm_q24_per_count(radius, enc.counts_per_rev), track,
                             odom.bam_per_difference_count(radius, enc.counts_per_rev, track))


def load(path: str | Path) -> Robot:
    return parse(read_toml_file(path, "a robot TOML file, e.g. robots/zheng2013.toml"), str(path))
