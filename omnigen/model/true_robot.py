"""The true robot: the physical robot the simulator drives (docs/sim.md).

The robot file is what the firmware is built for and believes; a true-robot file (TOML) states
what the physical robot is, in absolute terms: where each servo horn points at the nominal
centre pulse, which servos and motors are mounted the other way, each side's motor speed over
the motor model's, a battery voltage over time. Absolute, so that calibrating the robot file
(`omnigen config --save-robot` writing trims, gains, mountings) never changes the physical
robot: a calibrated file drives it as planned, not corrected twice. Only the drive model applies
it (omnigen.model.drive_model); the firmware never sees it, except the battery voltage on its ADC pin
through the harness. A key left out is as the robot file states it (its trim, its mounting, its
gain), so an empty file is the robot file's robot.

The disturbances a real floor brings (docs/sim.md): the contact model's weights, random wheel
slip, a steady yaw disturbance, a dynamic tyre, and the sensors' errors (gyro bias, noise and
scale, encoder resolution). They are applied by the tick-by-tick forward model
(omnigen.model.physics); their defaults are the ideal robot the planner assumes, and a file
stating none of them drives exactly the path it drove before they existed.

Every error names the file and the dotted key: `FILE: KEY: what is wrong (got X; expected Y)`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .chassis import MODULES, SIDES
from .robot import got_text, parse_toml, read_toml_file
from ..errors import UserError

OFFSET_MAX_DEG = 45.0        # beyond this a horn is mounted wrong, not off: catches units mistakes
GAIN_RANGE = (0.0, 2.0)      # exclusive, inclusive
BATTERY_MAX_V = 60.0
SEED_MAX = 2**32 - 1
TYRES = ("kinematic", "dynamic")
# The contact's weights are squared in its least squares and the dynamic tyre divides by the mass
# and the inertia: below these a weight's square underflows (a singular system) or the chassis'
# time constant is far under a step (a non-finite twist). The ranges are what the forward model
# is proven finite over (tests/test_physics.py).
WEIGHT_RANGE = (1e-4, 1e4)
MASS_RANGE_KG = (1e-3, 1000.0)
INERTIA_RANGE_KG_M2 = (1e-3, 1000.0)
ADC_REF_MV = 5000.0          # the harness's AVCC and AREF (docs/harness.md)


@dataclass(frozen=True)
class Battery:
    """The pack's voltage over time: piecewise linear through (t_s, V), held before the first
    point and after the last; t = simulated seconds from power-on (the harness's clock)."""
    t_s: tuple[float, ...]
    voltage_v: tuple[float, ...]

    def voltage_at(self, t_s) -> np.ndarray:
        return np.interp(np.asarray(t_s, dtype=float), self.t_s, self.voltage_v)


@dataclass(frozen=True)
class Disturbance:
    """What a real floor and real sensors add to the drive model (docs/sim.md). The defaults are
    the planner's ideal robot: a wheel skids along its rolling direction (weight 1) long before
    it slides across it (weight 100), no slip noise, no yaw, perfect sensors."""
    rolling_weight: float = 1.0          # the forward model's least-squares weight along each wheel
    side_slip_weight: float = 100.0      # ... and across it
    tyre: str = "kinematic"              # or "dynamic": slip forces, equal stiffness along and across
    mass_kg: float = 2.0                 # dynamic tyre: the chassis' mass ...
    inertia_kg_m2: float = 0.02          # ... its moment of inertia about point A ...
    stiffness_n: float = 20.0            # ... and each tyre's force per unit of slip (slip ratio
                                         # along the wheel, slip angle in rad across it): the same
    slip_fraction: float = 0.0           # rms of each wheel's random slip, a fraction of its speed
    slip_correlation_s: float = 0.1      # its correlation time (an Ornstein-Uhlenbeck process)
    yaw_deg_s: float = 0.0               # a steady yaw the floor adds (counter-clockwise > 0)
    yaw_at_rest: bool = True             # ... at rest too (False: only while a wheel is driven)
    gyro_bias_deg_s: float = 0.0         # the gyro's reading at rest
    gyro_noise_deg_s: float = 0.0        # rms of its white noise, per sample
    gyro_scale_error: float = 0.0        # reading = (1 + this) x rate + bias + noise
    encoder_counts_per_rev: int | None = None   # x2-decoded counts per wheel turn; None: no encoders
    seed: int = 0                        # the slip's and the gyro noise's random generator

    @property
    def ideal(self) -> bool:
        """Moves the robot exactly as the planner's model does (the sensors do not count)."""
        return replace(self, gyro_bias_deg_s=0.0, gyro_noise_deg_s=0.0, gyro_scale_error=0.0,
                       encoder_counts_per_rev=None, seed=0,
                       yaw_at_rest=self.yaw_at_rest or not self.yaw_deg_s) == Disturbance()


NO_DISTURBANCE = Disturbance()


@dataclass(frozen=True)
class TrueRobot:
    """What the file states; None: as the robot file states it (the resolving functions below
    take the robot file)."""
    path: str | None                                  # None: no file, the robot file's robot
    # the horn's angle at servo.center_pulse_us, untrimmed: physical = s * (pulse - centre) / µs-per-° + offset
    servo_offset_deg: dict[str, float | None] = field(hash=False)
    servo_reversed: dict[str, bool | None] = field(hash=False)   # s = -1: turns against the pulse
    motor_gain: dict[str, float | None] = field(hash=False)      # by side: actual / the motor model's speed
    motor_reversed: dict[str, bool | None] = field(hash=False)   # the wheel turns against a high dir pin
    battery: Battery | None = None
    disturbance: Disturbance = NO_DISTURBANCE

    @property
    def disturbed(self) -> bool:
        """States a disturbance that moves the robot: the path goes through omnigen.model.physics."""
        return not self.disturbance.ideal

    @property
    def ideal(self) -> bool:
        """States nothing: the robot file's robot (an empty file too)."""
        return replace(self, path=None) == IDEAL


IDEAL = TrueRobot(None, {m: None for m in MODULES}, {m: None for m in MODULES},
                  {s: None for s in SIDES}, {m: None for m in MODULES})


# ---- the physical robot: what the file states, else the robot file's ------------------------------
def servo_reversed(robot, true: TrueRobot, module: str) -> bool:
    stated = true.servo_reversed[module]
    return robot.modules[module].reversed if stated is None else stated


def motor_reversed(robot, true: TrueRobot, module: str) -> bool:
    stated = true.motor_reversed[module]
    return robot.modules[module].motor_reversed if stated is None else stated


def motor_gain(robot, true: TrueRobot, side: str) -> float:
    stated = true.motor_gain[side]
    return getattr(robot.motor, f"{side}_gain") if stated is None else stated


def _fail(path, key, what, value, expected):
    raise UserError(f"{path}: {key}: {what} (got {got_text(value)}; expected {expected})")


def _number(path, key, value, lo, hi, lo_open=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(path, key, "wrong type", value, "a number")
    # compared as given: an integer too large for a float (TOML's are unbounded) is out of range too
    if (isinstance(value, float) and not math.isfinite(value)) or value < lo or (lo_open and value == lo) \
            or value > hi:
        _fail(path, key, "out of range", value, f"{'>' if lo_open else '>='} {lo:g} and <= {hi:g}")
    return float(value)


def _flag(path, key, value) -> bool:
    if not isinstance(value, bool):
        _fail(path, key, "wrong type", value, "true or false")
    return value


def _table(path, name, data, keys) -> dict:
    table = data.get(name, {})
    if not isinstance(table, dict):
        _fail(path, name, "wrong type", table, f"a table [{name}]")
    for key in table:
        if key not in keys:
            _fail(path, f"{name}.{key}", "unknown key", key, "one of " + ", ".join(keys))
    return table


def _battery(path, data) -> Battery | None:
    if "battery" not in data:
        return None
    b = _table(path, "battery", data, ("voltage_v",))
    if "voltage_v" not in b:
        raise UserError(f"{path}: battery.voltage_v: missing key (got nothing; expected the pack's voltage "
                        "over time, e.g. voltage_v = [[0, 12.6], [170, 10.5]])")
    points = b["voltage_v"]
    shape = "a list of [t_s, V] pairs, times rising, e.g. [[0, 12.6], [170, 10.5]]"
    if not isinstance(points, list) or not points or not all(isinstance(p, list) and len(p) == 2 for p in points):
        _fail(path, "battery.voltage_v", "wrong shape", points, shape)
    t = [_number(path, f"battery.voltage_v[{i}][0]", p[0], 0.0, 1e6) for i, p in enumerate(points)]
    v = [_number(path, f"battery.voltage_v[{i}][1]", p[1], 0.0, BATTERY_MAX_V, lo_open=True)
         for i, p in enumerate(points)]
    for i in range(1, len(t)):
        if t[i] <= t[i - 1]:
            _fail(path, f"battery.voltage_v[{i}][0]", "not after the point before", points[i][0],
                  f"> {t[i - 1]:g} s: the times rise")
    return Battery(tuple(t), tuple(v))


def _integer(path, key, value, lo, hi) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(path, key, "wrong type", value, "a whole number")
    if not lo <= value <= hi:
        _fail(path, key, "out of range", value, f">= {lo} and <= {hi}")
    return value


# section -> key -> (Disturbance field, check): the disturbances and the sensors' errors
_DISTURBANCE_KEYS = {
    "contact": {
        "rolling_weight": ("rolling_weight", lambda p, k, v: _number(p, k, v, *WEIGHT_RANGE)),
        "side_slip_weight": ("side_slip_weight", lambda p, k, v: _number(p, k, v, *WEIGHT_RANGE)),
        "tyre": ("tyre", lambda p, k, v: v if isinstance(v, str) and v in TYRES
                 else _fail(p, k, "unknown tyre model", v, " or ".join(f'"{t}"' for t in TYRES))),
        "mass_kg": ("mass_kg", lambda p, k, v: _number(p, k, v, *MASS_RANGE_KG)),
        "inertia_kg_m2": ("inertia_kg_m2", lambda p, k, v: _number(p, k, v, *INERTIA_RANGE_KG_M2)),
        "stiffness_n": ("stiffness_n", lambda p, k, v: _number(p, k, v, 1e-3, 1e6)),
    },
    "wheel_slip": {
        "fraction": ("slip_fraction", lambda p, k, v: _number(p, k, v, 0.0, 0.5)),
        "correlation_s": ("slip_correlation_s", lambda p, k, v: _number(p, k, v, 1e-3, 1e3)),
    },
    "yaw": {"rate_deg_s": ("yaw_deg_s", lambda p, k, v: _number(p, k, v, -90.0, 90.0)),
            "at_rest": ("yaw_at_rest", _flag)},
    "gyro": {
        "bias_deg_s": ("gyro_bias_deg_s", lambda p, k, v: _number(p, k, v, -250.0, 250.0)),
        "noise_deg_s": ("gyro_noise_deg_s", lambda p, k, v: _number(p, k, v, 0.0, 50.0)),
        "scale_error": ("gyro_scale_error", lambda p, k, v: _number(p, k, v, -0.5, 0.5)),
    },
    "encoders": {"counts_per_rev": ("encoder_counts_per_rev", lambda p, k, v: _integer(p, k, v, 1, 1_000_000))},
}


def _disturbance(path, data) -> Disturbance:
    stated = {}
    for name, keys in _DISTURBANCE_KEYS.items():
        if name in data:
            table = _table(path, name, data, tuple(keys))
            for key, value in table.items():
                fld, check = keys[key]
                stated[fld] = check(path, f"{name}.{key}", value)
    if "seed" in data:
        stated["seed"] = _integer(path, "seed", data["seed"], 0, SEED_MAX)
    return Disturbance(**stated)


SECTIONS = ("servo_offset_deg", "servo_reversed", "motor_gain", "motor_reversed", "battery", *_DISTURBANCE_KEYS)


def parse(text: str, path: str = "<true robot>") -> TrueRobot:
    """Parse and validate a true-robot TOML text. Raises UserError with one line."""
    data = parse_toml(text, path, "docs/sim.md")
    for key in data:
        if key not in (*SECTIONS, "seed"):
            robot_file = key in ("name", "geometry", "servo", "pins", "mcu")
            _fail(path, key, "unknown section", key,
                  "one of " + ", ".join(f"[{s}]" for s in SECTIONS) + " or the key seed" +
                  (": this is a robot file, --robot takes it (docs/robot.md), --true-robot how the robot "
                   "driven differs from it (docs/sim.md)" if robot_file else ""))
    offset = _table(path, "servo_offset_deg", data, MODULES)
    servo_rev = _table(path, "servo_reversed", data, MODULES)
    gain = _table(path, "motor_gain", data, SIDES)
    motor_rev = _table(path, "motor_reversed", data, MODULES)
    return TrueRobot(
        path=path,
        servo_offset_deg={m: _number(path, f"servo_offset_deg.{m}", offset[m], -OFFSET_MAX_DEG, OFFSET_MAX_DEG)
                          if m in offset else None for m in MODULES},
        servo_reversed={m: _flag(path, f"servo_reversed.{m}", servo_rev[m]) if m in servo_rev else None
                        for m in MODULES},
        motor_gain={s: _number(path, f"motor_gain.{s}", gain[s], *GAIN_RANGE, lo_open=True) if s in gain else None
                    for s in SIDES},
        motor_reversed={m: _flag(path, f"motor_reversed.{m}", motor_rev[m]) if m in motor_rev else None
                        for m in MODULES},
        battery=_battery(path, data),
        disturbance=_disturbance(path, data),
    )


def load(path: str | Path) -> TrueRobot:
    return parse(read_toml_file(path, "a true-robot TOML file as in docs/sim.md"), str(path))


# ---- the battery: the robot's sense wiring, the ADC feed, the motors' speed factor ----------------
def _battery_of(robot, true: TrueRobot):
    """The robot file's [battery] (pin, divider, nominal_v), which a true battery needs: the
    nominal voltage is where the motor model holds, the pin and divider where the firmware reads
    the pack. None when neither has a battery."""
    wired = robot.battery
    if true.battery is None:
        return wired
    if wired is None:
        raise UserError(f"{true.path}: battery: the robot file has no [battery] (got a battery profile for "
                        f"{robot.path}; expected a robot file with [battery]: its nominal_v is the voltage the "
                        "motor model holds at, pin and divider where the firmware reads the pack; "
                        "compensate = false for a robot that does not scale its duty)")
    v = max(true.battery.voltage_v)
    if v / wired.divider * 1000 > ADC_REF_MV:
        _fail(true.path, "battery.voltage_v", "above the ADC's range at the pin", v,
              f"<= {ADC_REF_MV / 1000 * wired.divider:g} V: {v:g} V / battery.divider {wired.divider:g} of "
              f"{robot.path} must stay within AREF = {ADC_REF_MV / 1000:g} V")
    return wired


def adc_points(robot, true: TrueRobot) -> list[tuple[float, int, float]]:
    """The battery's voltage at its ADC pin as harness points (t_s, channel, mV): the true
    profile, or the nominal voltage held when only the robot file has a battery; [] if none."""
    wired = _battery_of(robot, true)
    if wired is None:
        return []
    if true.battery is None:
        return [(0.0, wired.adc_channel, wired.nominal_v / wired.divider * 1000)]
    return [(t, wired.adc_channel, v / wired.divider * 1000)
            for t, v in zip(true.battery.t_s, true.battery.voltage_v)]


def speed_factor(robot, true: TrueRobot, t_s) -> np.ndarray:
    """The motors' speed at the battery's voltage over their speed at its nominal one:
    V(t) / nominal_v at simulated times t_s (1 without a true battery)."""
    t = np.asarray(t_s, dtype=float)
    if true.battery is None:
        return np.ones_like(t)
    return true.battery.voltage_at(t) / _battery_of(robot, true).nominal_v


def describe(true: TrueRobot) -> str:
    """One line of what the file states (the rest is the robot file's), for the text report."""
    if true.ideal:
        return "as the robot file"
    parts = []
    off = [f"{m} {v:+g}°" for m, v in true.servo_offset_deg.items() if v is not None]
    if off:
        parts.append("servo offsets " + " ".join(off))
    for name, table in (("servo reversed", true.servo_reversed), ("motor reversed", true.motor_reversed)):
        stated = [f"{m}{'' if r else ' no'}" for m, r in table.items() if r is not None]
        if stated:
            parts.append(f"{name} " + ", ".join(stated))
    gains = [f"{s} {g:g}" for s, g in true.motor_gain.items() if g is not None]
    if gains:
        parts.append("motor gain " + " ".join(gains))
    if true.battery is not None:
        v = true.battery.voltage_v
        parts.append(f"battery {v[0]:g} V" + (f" to {v[-1]:g} V" if len(v) > 1 else ""))
    d, ideal = true.disturbance, NO_DISTURBANCE
    if (d.rolling_weight, d.side_slip_weight) != (ideal.rolling_weight, ideal.side_slip_weight):
        parts.append(f"contact weights {d.rolling_weight:g} rolling / {d.side_slip_weight:g} side slip")
    if d.tyre != ideal.tyre:
        parts.append(f"{d.tyre} tyre ({d.stiffness_n:g} N per unit slip, {d.mass_kg:g} kg, "
                     f"{d.inertia_kg_m2:g} kg m²)")
    if d.slip_fraction:
        parts.append(f"wheel slip {d.slip_fraction * 100:g} % rms ({d.slip_correlation_s * 1000:g} ms)")
    if d.yaw_deg_s:
        parts.append(f"yaw {d.yaw_deg_s:+g}°/s" + ("" if d.yaw_at_rest else " while driven"))
    if (d.gyro_bias_deg_s, d.gyro_noise_deg_s, d.gyro_scale_error) != (0.0, 0.0, 0.0):
        parts.append(f"gyro bias {d.gyro_bias_deg_s:+g}°/s, noise {d.gyro_noise_deg_s:g}°/s rms, "
                     f"scale {d.gyro_scale_error:+g}")
    if d.encoder_counts_per_rev is not None:
        parts.append(f"encoders {d.encoder_counts_per_rev} counts/rev")
    if d != ideal:
        parts.append(f"seed {d.seed}")
    return ", ".join(parts) if parts else "as the robot file"
