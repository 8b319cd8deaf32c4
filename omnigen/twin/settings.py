"""The settings: what a person tunes on a real robot, changed over the serial line and kept in
EEPROM without a rebuild (docs/bringup.md). One schema, `SCHEMA`, is the single list of them: each
is a robot-file key, its unit and doc, how its value maps to the firmware's integer (`to_fw`,
`from_fw`) and the range the firmware accepts (a function of the robot: a trim within
`servo.trim_range_us`, a speed no faster than the robot file's). From it come the Python
validation (`omnigen config`), docs/bringup.md's table and the firmware's generated settings
sources (settings_table.h/.c, rendered by omnigen.gen.sources from `settings_context`): the ids,
ranges and defaults, the EEPROM record's header, and the apply table: per id, the firmware calls
that push the value to what it sets (`Setting.apply`), so the order of SCHEMA is the ids' and
nothing else.

Everything else (geometry, pins, the clock, the servo's scale and limits) is fixed at build:
the firmware has no setting for it and refuses the id (error 26); the host says to rebuild.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Callable

from ..model import identity
from . import store
from .bytes import crc16
from ..model.chassis import MODULES
from ..errors import UserError
from ..model import robot as robot_mod
from ..model.robot import GAIN_MAX, GAIN_MIN, GYRO_SCALE_PPM_MAX
from ..target import SERVO_TICK_US, trim_q8

SETTINGS_FORMAT = 1          # the ids, their meaning and the EEPROM record's layout
RECORD_BYTES = store.SETTINGS_BYTES      # one copy in EEPROM
RECORD_MAGIC = ord("S")
# The header of a copy, in order: (field, bytes). The values follow (int16 by id), then a CRC-16
# of header and values; the firmware's offsets (SETTINGS_RECORD_AT_*) are generated from this.
RECORD_FIELDS = (("magic", 1), ("format", 1), ("seq", 1), ("count", 1), ("plan_hash", 4))
RECORD_AT = {name: sum(n for _, n in RECORD_FIELDS[:i]) for i, (name, _) in enumerate(RECORD_FIELDS)}
RECORD_HEADER = sum(n for _, n in RECORD_FIELDS)
RECORD_HASH_BYTES = dict(RECORD_FIELDS)["plan_hash"]
INT16 = (-32768, 32767)
ADC_FULL_MV = 5000           # the ADC's reference (AVCC) and its 10-bit range
ADC_COUNTS = 1024
DIVIDER_FRAC_BITS = 12       # battery.divider in Q4.12
GAIN_FRAC_BITS = 14          # a motor side's gain in Q2.14


@dataclass(frozen=True)
class Call:
    """One firmware function the apply table calls when a setting changes, and the header that
    declares it. Each argument is a setting's key (its value in force), an int or a C constant's
    name (as it is), or a tuple of keys: a bit mask, bit i set when the i-th key's value is not 0.
    header None: settings_table.h declares it, `void func(int16_t, ...)` (one int16_t per
    argument), and the .c that defines it includes settings_table.h, so the compiler checks one
    against the other: a new setter needs no header of its own."""
    func: str
    args: tuple = ()
    header: str | None = "control.h"

    def prototype(self) -> str:
        params = ", ".join(f"int16_t a{i}" for i in range(len(self.args))) or "void"
        return f"void {self.func}({params});"

    def c(self, names: dict[str, str]) -> str:
        """The C call, values read from `v` (the firmware's value array) by setting name."""
        def arg(a) -> str:
            if isinstance(a, tuple):
                return "(uint8_t)(" + " | ".join(f"(v[{names[k]}] ? {1 << i}u : 0u)" for i, k in enumerate(a)) + ")"
            if isinstance(a, str) and "." in a:
                return f"v[{names[a]}]"
            return str(a)
        return f"{self.func}({', '.join(arg(a) for a in self.args)});"


@dataclass(frozen=True)
class Setting:
    key: str                                  # the robot file's dotted key
    unit: str                                 # of the robot-file value
    doc: str
    to_fw: Callable[[object], int]            # robot-file value -> the firmware's integer
    from_fw: Callable[[int], object]          # and back
    fw_unit: str                              # what the integer counts
    fw_range: Callable[[object], tuple[int, int]]   # robot -> (lo, hi), inclusive
    apply: tuple[Call, ...] = ()              # what the firmware calls when it changes
    needs_battery: bool = False
    # The robot-file table without which the firmware has no such setting at all (not even an
    # id): "imu" for the gyro's. Such settings come last in SCHEMA, so a robot without the
    # table has the ids, the table and the EEPROM record it had before they existed.
    section: str | None = None

    @property
    def name(self) -> str:
        """The C enum's name: SETTING_MODULES_FL_TRIM_US."""
        return "SETTING_" + self.key.upper().replace(".", "_")


# ---- what a change calls in the firmware (the apply table) -----------------------------------------
def _servo_calls(m: str) -> tuple[Call, ...]:
    """A module's trim or mounting: its servo calibration, then the commands looked up again."""
    return (Call("kin_set_module", (MODULES.index(m), f"modules.{m}.trim_us", f"modules.{m}.reversed"), "kin.h"),
            Call("control_servo_changed"))


_MOTOR_DIRS = (Call("motor_set_inverted", (tuple(f"modules.{m}.motor_reversed" for m in MODULES),), "motor.h"),)
_DRIVE = (Call("control_set_drive", ("drive.max_speed_mm_s", "drive.accel_mm_s2", "drive.drive_timeout_ms")),)
_OBSTACLE = (Call("control_set_obstacle", ("ir.clear_ms", "ir.on_clear")),)
_BATTERY = (Call("battery_configure", ("battery.compensate", "battery.divider", "battery.nominal_v", "battery.cutoff_v"),
                 "battery.h"),)


def _bool(key: str, doc: str, apply: tuple[Call, ...], fixed=None) -> Setting:
    """A flag; `fixed(robot)` -> the only value the firmware may take, or None."""
    def rng(robot):
        only = fixed(robot) if fixed else None
        return (0, 1) if only is None else (int(only), int(only))
    return Setting(key, "", doc, lambda v: int(bool(v)), lambda n: bool(n), "0/1", rng, apply)


def _trim(m: str) -> Setting:
    q8 = trim_q8         # the firmware's trim unit (omnigen.target: no numpy to list settings)

    def rng(robot):
        t = q8(robot.servo.trim_range_us)
        return -t, t
    return Setting(f"modules.{m}.trim_us", "µs", f"module {m}'s servo trim: moves its pulse at once",
                   lambda us: q8(float(us)), lambda q8_: q8_ * SERVO_TICK_US / 256,
                   "1/256 tick (1/512 µs)", rng, _servo_calls(m))


def _reversed(m: str) -> Setting:
    def fixed(robot):
        from ..model import kinematics  # numpy: only when the range is asked
        # a mounting whose pulses would leave the limits somewhere is not offered
        return None if kinematics.reversible(robot, m) else robot.modules[m].reversed
    return _bool(f"modules.{m}.reversed", f"module {m}'s servo mounted the other way", _servo_calls(m), fixed)


def _gain(side: str) -> Setting:
    lo = math.ceil(GAIN_MIN * 2**GAIN_FRAC_BITS)
    hi = math.floor(GAIN_MAX * 2**GAIN_FRAC_BITS)
    return Setting(f"motor.{side}_gain", "", f"the {side} motors' speed over the model's at one duty",
                   lambda g: round(float(g) * 2**GAIN_FRAC_BITS), lambda n: n / 2**GAIN_FRAC_BITS,
                   "Q2.14", lambda robot: (lo, hi),
                   (Call("motor_set_gain", (f"MOTOR_{side.upper()}", f"motor.{side}_gain"), "motor.h"),))


def _int(key: str, unit: str, doc: str, rng, apply: tuple[Call, ...], scale: float = 1.0) -> Setting:
    return Setting(key, unit, doc, lambda v: round(float(v) * scale), lambda n: n / scale if scale != 1 else n,
                   unit if scale == 1 else f"{unit}/{scale:g}", rng, apply)


def _volts(key: str, doc: str, rng) -> Setting:
    return Setting(key, "V", doc, lambda v: round(float(v) * 1000), lambda mv: mv / 1000, "mV", rng, _BATTERY,
                   needs_battery=True)


SCHEMA: tuple[Setting, ...] = (
    *(_trim(m) for m in MODULES),
    *(_reversed(m) for m in MODULES),
    *(_bool(f"modules.{m}.motor_reversed", f"module {m}'s motor wired the other way (its direction pin "
            "inverted)", _MOTOR_DIRS) for m in MODULES),
    _gain("left"), _gain("right"),
    _int("drive.max_speed_mm_s", "mm/s", "`drive` and `crab` refuse faster (planned schedules keep their "
         "planned speeds, checked against the robot file's)",
         lambda r: (1, math.floor(r.drive.max_speed_mm_s + 1e-9)), _DRIVE),
    _int("drive.accel_mm_s2", "mm/s²", "the ramp of `drive` and `crab` (planned schedules keep their planned "
         "ramps)", lambda r: (1, min(INT16[1], math.floor(r.drive.accel_mm_s2 + 1e-9))), _DRIVE),
    _int("drive.drive_timeout_ms", "ms", "deadman: a `drive` lasts this long after its last line",
         lambda r: (20, 30000), _DRIVE),
    _bool("ir.active_low", "sensor output low = obstacle", (Call("ir_set_active_low", ("ir.active_low",), "ir.h"),)),
    _int("ir.clear_ms", "ms", "continuous clear before the robot goes on", lambda r: (0, 30000), _OBSTACLE),
    Setting("ir.on_clear", "", "after an obstacle clears: go on (`resume`) or end (`abort`)",
            lambda v: 1 if v == "resume" else 0, lambda n: "resume" if n else "abort", "0 abort / 1 resume",
            lambda r: (0, 1), _OBSTACLE),
    Setting("battery.compensate", "", "scale the motor duty by nominal / measured voltage",
            lambda v: int(bool(v)), lambda n: bool(n), "0/1", lambda r: (0, 1), _BATTERY, needs_battery=True),
    Setting("battery.divider", "", "battery voltage over the pin's", lambda d: round(float(d) * 2**DIVIDER_FRAC_BITS),
            lambda n: n / 2**DIVIDER_FRAC_BITS, "Q4.12",
            lambda r: (2**DIVIDER_FRAC_BITS, round(6.0 * 2**DIVIDER_FRAC_BITS)), _BATTERY, needs_battery=True),
    _volts("battery.nominal_v", "the voltage of `motor.full_duty_speed_mm_s`", lambda r: (1000, 30000)),
    _volts("battery.cutoff_v", "below it the robot stops (mode lowbat)", lambda r: (0, 30000)),
    # ---- only in a build with the table they name (Setting.section): after every other one ----
    Setting("imu.gyro_scale_ppm", "ppm", "the gyro's scale correction: the heading is read × (1 + ppm / 10⁶)",
            lambda v: round(float(v)), lambda n: n, "ppm", lambda r: (-GYRO_SCALE_PPM_MAX, GYRO_SCALE_PPM_MAX),
            (Call("imu_set_scale_ppm", ("imu.gyro_scale_ppm",), "imu.h"),), section="imu"),
    Setting("imu.closed_loop", "", "the heading hold on the gyro (false: open loop)", lambda v: int(bool(v)),
            lambda n: bool(n), "0/1", lambda r: (0, 1), (Call("control_set_loop", ("imu.closed_loop",)),),
            section="imu"),
    Setting("encoders.speed_loop", "", "the wheel-speed loop on the encoders (false: the duty as planned)",
            lambda v: int(bool(v)), lambda n: bool(n), "0/1", lambda r: (0, 1),
            (Call("speed_set_enabled", ("encoders.speed_loop",), "speed.h"),), section="encoders"),
)
BY_KEY = {s.key: s for s in SCHEMA}
assert len(SCHEMA) <= (RECORD_BYTES - RECORD_HEADER - 2) // 2
assert all(s.apply for s in SCHEMA), "a setting the firmware applies to nothing"
assert [s.section is None for s in SCHEMA] == sorted((s.section is None for s in SCHEMA), reverse=True), \
    "a setting of one table only before one of every build: the ids of robots without it would move"


def schema(robot) -> tuple[Setting, ...]:
    """The settings of `robot`'s firmware, in id order: SCHEMA without those of a table the
    robot file lacks (Setting.section)."""
    return tuple(s for s in SCHEMA if s.section is None or getattr(robot, s.section, None) is not None)


def robot_value(robot, key: str):
    """The robot file's value of a setting's key (None: the robot has no such part)."""
    section, *rest = key.split(".")
    obj = getattr(robot, section)
    if obj is None:
        return None
    for part in rest:
        obj = obj[part] if isinstance(obj, dict) else getattr(obj, part)
    return obj


@dataclass(frozen=True)
class Spec:
    """One setting of one robot's firmware: its id, range and default, in firmware units."""
    id: int
    setting: Setting
    lo: int
    hi: int
    default: int
    available: bool          # False: not in this build (no [battery])


def specs(robot) -> tuple[Spec, ...]:
    """The firmware's settings table for `robot`: every setting of its schema, by id."""
    out = []
    for i, s in enumerate(schema(robot)):
        value = robot_value(robot, s.key)
        available = value is not None
        lo, hi = s.fw_range(robot) if available else (0, 0)
        default = s.to_fw(value) if available else 0
        if not (INT16[0] <= lo <= default <= hi <= INT16[1]):
            raise UserError(f"{robot.path}: {s.key}: outside what the firmware accepts (got {value!r} = {default} "
                            f"{s.fw_unit}; expected {s.from_fw(lo)} .. {s.from_fw(hi)} {s.unit})".rstrip())
        out.append(Spec(i, s, lo, hi, default, available))
    return tuple(out)


# A number as a person types it: ASCII digits only (Python's float() and int() also take other
# scripts' digits, "_" and "infinity", none of which a robot file's TOML does).
_INTEGER_RE = re.compile(r"[+-]?[0-9]+")
_NUMBER_RE = re.compile(r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?")
_INTEGER_DIGITS_MAX = 12         # beyond every int16 range in any unit: refused as out of range
_BOOL_WORDS = {"true": 1, "false": 0, "1": 1, "0": 0, "yes": 1, "no": 0, "on": 1, "off": 0}


def file_type(setting: Setting) -> type:
    """The robot file's type of a setting's key (int, float, bool or str, an enum of choices):
    what a value of it must be, over the line as in the file."""
    return robot_mod.schema_key(setting.key).type


def _got(text: str) -> str:
    return repr(text) if len(text) <= 40 else f"{text[:12]!r}... ({len(text)} characters)"


def _kind(kind_of: type) -> str:
    """What an error line says a number key takes, before its range."""
    return {int: "an integer, ", float: "a number, "}.get(kind_of, "")


def parse_value(spec: Spec, text: str) -> int:
    """A value as a person types it (`omnigen config KEY=VALUE`, a --load backup, `check`'s and
    `calibrate`'s values) -> the firmware's integer. The one rule for every setting: a value of
    the robot file key's type (an integer key takes no fraction, as the file refuses 1.5 for it;
    an enum one of its choices; a flag true/false, yes/no, on/off or 1/0), then within the
    firmware's range. Else UserError naming the key, the value and what it takes."""
    s = spec.setting
    if not spec.available:
        raise UserError(f"{s.key}: not in this firmware (got {_got(text)}; expected a robot file with "
                        f"[{s.key.split('.')[0]}]: add it, regenerate and reflash)")

    def refuse(what: str):
        raise UserError(f"{s.key}: {what} (got {_got(text)}; expected {kind}{describe_range(spec)})")

    word = text.strip()
    kind_of = file_type(s)
    kind = _kind(kind_of)
    if kind_of is bool:
        if word.lower() not in _BOOL_WORDS:
            refuse("not a value of it")
        value = _BOOL_WORDS[word.lower()]
    elif kind_of is str:
        if word.lower() not in robot_mod.schema_key(s.key).choices:
            refuse("not allowed")
        value = s.to_fw(word.lower())
    else:
        if kind_of is int and _NUMBER_RE.fullmatch(word) and not _INTEGER_RE.fullmatch(word):
            refuse("wrong type")            # 1.5, 2.0, 1e3: the robot file refuses each for this key
        if not _NUMBER_RE.fullmatch(word):
            refuse("not a value of it")
        if kind_of is int and len(word.lstrip("+-").lstrip("0")) > _INTEGER_DIGITS_MAX:
            refuse("outside what the firmware accepts")
        try:
            value = s.to_fw(int(word) if kind_of is int else float(word))
        except OverflowError:               # 1e308 µs: no firmware integer at all
            refuse("outside what the firmware accepts")
    if not spec.lo <= value <= spec.hi:
        refuse("outside what the firmware accepts")
    return value


def parse_file_value(spec: Spec, value) -> int:
    """A TOML value (a --load backup's) -> the firmware's integer: of the robot file key's TOML
    type, as the file would take it (1.0 is no integer there), then as `parse_value`."""
    kind_of = file_type(spec.setting)
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    ok = {bool: isinstance(value, bool), str: isinstance(value, str),
          int: number and isinstance(value, int)}.get(kind_of, number)
    if ok and kind_of is int and abs(value) >= 10**_INTEGER_DIGITS_MAX:     # str() of it may not even work
        raise UserError(f"{spec.setting.key}: outside what the firmware accepts (got an integer of "
                        f"{value.bit_length()} bits; expected an integer, {describe_range(spec)})")
    text = ("true" if value else "false") if isinstance(value, bool) else str(value)
    if not ok:
        raise UserError(f"{spec.setting.key}: wrong type (got {_got(text)}; expected {_kind(kind_of)}"
                        f"{describe_range(spec)})")
    if kind_of is str and value not in robot_mod.schema_key(spec.setting.key).choices:
        raise UserError(f"{spec.setting.key}: not allowed (got {_got(text)}; expected {describe_range(spec)})")
    return parse_value(spec, text)


def shown(spec: Spec, fw: int) -> str:
    """A firmware value as the robot file writes it."""
    v = spec.setting.from_fw(fw)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return v
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def describe_range(spec: Spec) -> str:
    s = spec.setting
    if spec.lo == spec.hi:
        return f"{shown(spec, spec.lo)} only (this robot's pulse limits allow no other)"
    if s.key == "ir.on_clear":
        return "resume or abort"
    if s.fw_unit == "0/1":
        return "true or false"
    return f"{shown(spec, spec.lo)} .. {shown(spec, spec.hi)}{(' ' + s.unit) if s.unit else ''}"


# ---- the EEPROM record (settings.c copies) ----------------------------------------------------------
def record(robot, values: list[int], seq: int) -> bytes:
    """One settings copy as settings.c writes it: the header of RECORD_FIELDS ('S', format, seq,
    count, the plan hash's first bytes: a record of another robot's firmware is not taken), int16
    values, CRC-16."""
    fields = dict(magic=bytes([RECORD_MAGIC]), format=bytes([SETTINGS_FORMAT]), seq=bytes([seq & 0xFF]),
                  count=bytes([len(values)]), plan_hash=identity.plan_hash(robot)[:RECORD_HASH_BYTES])
    head = b"".join(fields[name] for name, _ in RECORD_FIELDS)
    body = head + b"".join(int(v).to_bytes(2, "little", signed=True) for v in values)
    rec = body + crc16(body).to_bytes(2, "little")
    return rec + b"\xff" * (RECORD_BYTES - len(rec))


def read_record(robot, rec: bytes) -> tuple[int, list[int]] | None:
    """(seq, values) of a valid copy for this robot's firmware, else None."""
    n = len(schema(robot))
    end = RECORD_HEADER + 2 * n
    at = RECORD_AT
    if (len(rec) < end + 2 or rec[at["magic"]] != RECORD_MAGIC or rec[at["format"]] != SETTINGS_FORMAT
            or rec[at["count"]] != n):
        return None
    hash_at = slice(at["plan_hash"], at["plan_hash"] + RECORD_HASH_BYTES)
    if rec[hash_at] != identity.plan_hash(robot)[:RECORD_HASH_BYTES] or \
            int.from_bytes(rec[end:end + 2], "little") != crc16(rec[:end]):
        return None
    values = [int.from_bytes(rec[RECORD_HEADER + 2 * i:RECORD_HEADER + 2 * i + 2], "little", signed=True)
              for i in range(n)]
    if any(not sp.lo <= v <= sp.hi for sp, v in zip(specs(robot), values)):
        return None
    return rec[at["seq"]], values


# ---- the firmware's table ---------------------------------------------------------------------------
def _of(robot) -> tuple[Setting, ...]:
    return SCHEMA if robot is None else schema(robot)


def apply_cases(robot=None) -> list[tuple[list[Setting], list[str]]]:
    """The firmware's apply table as switch cases: [(the settings of one case, its C calls)], the
    settings that make the same calls in one case, in the order of their first id (robot None:
    every setting of SCHEMA)."""
    names = {s.key: s.name for s in _of(robot)}
    cases: dict[tuple[Call, ...], list[Setting]] = {}
    for s in _of(robot):
        cases.setdefault(s.apply, []).append(s)
    return [(group, [c.c(names) for c in calls]) for calls, group in cases.items()]


def apply_headers(robot=None) -> list[str]:
    """The firmware headers that declare what the apply table calls."""
    return sorted({c.header for s in _of(robot) for c in s.apply if c.header})


def apply_prototypes(robot=None) -> list[str]:
    """The setters settings_table.h declares itself (Call.header None), once each."""
    return list(dict.fromkeys(c.prototype() for s in _of(robot) for c in s.apply if c.header is None))


def settings_context(robot, source_name: str) -> dict:
    """The templates' values for settings_table.h/.c: ids, ranges and defaults in PROGMEM, the
    EEPROM record's header and the apply table."""
    sp = specs(robot)
    ctx = dict(source=source_name, robot=robot, specs=sp, format_version=SETTINGS_FORMAT,
               record_bytes=RECORD_BYTES, record_header=RECORD_HEADER, record_magic=RECORD_MAGIC,
               record_at=RECORD_AT, record_hash_bytes=RECORD_HASH_BYTES,
               apply_cases=apply_cases(robot), apply_headers=apply_headers(robot),
               apply_prototypes=apply_prototypes(robot),
               battery=robot.battery is not None)
    return ctx



def markdown_table(robot) -> str:
    """docs/bringup.md's settings table (the paper robot's ranges); a setting of a table the robot
    lacks (Setting.section) with the id it has in a build with every such table."""
    rows = ["| id | key | accepted (this robot) | firmware unit | meaning |", "|---|---|---|---|---|"]
    for spec in specs(robot):
        s = spec.setting
        rng = describe_range(spec) if spec.available else "with `[battery]` only"
        rows.append(f"| {spec.id} | `{s.key}` | {rng} | {s.fw_unit} | {s.doc} |")
    mine = schema(robot)
    for i, s in enumerate(SCHEMA):
        if s not in mine:
            rows.append(f"| {i} | `{s.key}` | with `[{s.section}]` only | {s.fw_unit} | {s.doc} |")
    return "\n".join(rows) + "\n"


def in_force(robot, eeprom: bytes) -> dict | None:
    """{robot-file key: value} of the settings copy the firmware takes from an EEPROM image (the
    newer valid one, settings.c's rule), or None when neither copy is valid for this robot."""
    copies = [read_record(robot, eeprom[a:a + store.SETTINGS_BYTES]) for a in store.SETTINGS_COPIES]
    valid = [c for c in copies if c is not None]
    if not valid:
        return None
    if len(valid) == 2:
        newer = copies[1] if (copies[1][0] - copies[0][0]) % 256 in store.SEQ_AHEAD else copies[0]
    else:
        newer = valid[0]
    return {s.key: s.from_fw(v) for s, v in zip(schema(robot), newer[1])}


def robot_in_force(robot, eeprom: bytes | None):
    """The robot file's robot with the servo trims and reversals an EEPROM image's settings put
    in force (the robot itself without a valid copy)."""
    from dataclasses import replace
    values = in_force(robot, eeprom) if eeprom is not None else None
    if values is None:
        return robot
    modules = {m: replace(mod, trim_us=float(values[f"modules.{m}.trim_us"]),
                          reversed=bool(values[f"modules.{m}.reversed"]))
               for m, mod in robot.modules.items()}
    return replace(robot, modules=modules)
