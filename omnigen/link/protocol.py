"""The firmware's line protocol on USART0: the one table of reply codes, commands and fields.

The firmware sends numbers only (`ok`, `error:N`); the text for each code lives here and in
docs/protocol.md (written by `write_docs`, between markers, by `make docs-protocol`), not in
flash. firmware/core/line.h spells the same numbers as C enums; tests/test_line.py checks
that the two agree. Host tools decode replies, status and telemetry lines with this module.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from ..gen import doc_sections

LINE_MAX_CHARS = 64          # longer lines (terminator excluded) are rejected whole
DATA_MAX_BYTES = 16          # bytes one `data` line carries (LINE_DATA_MAX in core/reply_codes.h)
DEFAULT_BAUD = 38400
# The line rates the firmware runs at: the choices of a robot file's mcu.baud (omnigen.model.robot,
# tests/test_link_wrong_device.py keeps the two equal), each within 0.2 % at 16 MHz.
BAUD_RATES = (9600, 19200, 38400, 76800, 250000, 500000)
NUMBER_MAX = 2**31 - 1       # |n| of a number on a line (docs/protocol.md: Framing)
UART_MAX_ERROR_PCT = 0.5     # the largest baud-rate error the generator accepts (docs/protocol.md)


@dataclass(frozen=True)
class Code:
    number: int
    name: str                # the C enum is LINE_ERR_<name>
    kind: str
    text: str


# Grouped by kind: the tens digit is the kind.
KINDS = {
    1: ("line", "the line itself is malformed: nothing was executed; counted in `bad`"),
    2: ("range", "a well-formed command with a value the robot refuses: nothing changed; counted in `ref`"),
    3: ("state", "a well-formed command that makes no sense in the current mode: nothing changed; counted in `ref`"),
    4: ("schedule", "a schedule failed its check (when `run` opened the built-in one, or during an upload): "
                    "the schedule in force is unchanged; counted in `ref`"),
}

CODES = (
    Code(10, "TOO_LONG", "line", f"line longer than {LINE_MAX_CHARS} characters (terminator excluded)"),
    Code(11, "BAD_BYTE", "line", "a byte that is not printable ASCII, tab or the CR of a CR LF"),
    Code(12, "OVERRUN", "line", "bytes of this line were lost: the receive buffer overflowed"),
    Code(13, "UNKNOWN_COMMAND", "line", "unknown command word"),
    Code(14, "BAD_NUMBER", "line", "an argument is not a decimal integer in range (radius also: inf, -inf)"),
    Code(15, "MISSING_ARGUMENT", "line", "too few arguments"),
    Code(16, "EXTRA_ARGUMENT", "line", "too many arguments"),
    Code(17, "CHUNK_CRC", "line", "a `data` line whose CRC does not match its offset and bytes (garbled on the "
         "way: send it again)"),
    Code(18, "BAD_HEX", "line", f"`data` bytes not 2 to {2 * DATA_MAX_BYTES} hex digits (an even number), or a "
         "CRC not exactly 4 hex digits"),
    Code(20, "RADIUS", "range", "|R| below the robot's radius_min, the tightest turn its table holds (`omnigen "
         "angles` prints it), or |R| <= 2 mm"),
    Code(21, "SPEED", "range", "|V| above drive.max_speed_mm_s (the setting, at most the robot file's: "
         "`omnigen config` lists it)"),
    Code(22, "WHEEL_SPEED", "range", "a wheel would exceed motor.max_wheel_speed_mm_s on this arc (a slower "
         "speed or a wider radius; `omnigen angles` prints the wheels' speed ratios)"),
    Code(23, "PERIOD", "range", "telemetry period above 60000 ms"),
    Code(24, "CRAB_ANGLE", "range", "|PHI| beyond the crab range (the servo and pulse limits: `omnigen angles` "
         "prints it)"),
    Code(25, "SETTING_RANGE", "range", "`set N V`: V outside what this firmware accepts for setting N "
         "(docs/bringup.md lists the ranges; `omnigen config` converts and checks them)"),
    Code(26, "SETTING_UNKNOWN", "range", "`set`/`get` of no setting of this firmware: geometry, pins and the "
         "clock are fixed at build, and `battery.*` needs [battery] in the robot file (regenerate and reflash: "
         "`omnigen flash`)"),
    Code(30, "NOT_RUNNING", "state", "`pause` while no schedule run is in progress"),
    Code(31, "NOT_PAUSED", "state", "`resume` while the run is neither paused nor aborted by an obstacle"),
    Code(32, "UPLOAD_BUSY", "state", "`run` while an upload is being received or saved (status `up=recv` or "
         "`save`) or settings are being written (`stg=wr`, well under a second), or `load` while one is being "
         "saved: wait for `up=done`/`fail` and `stg=ee` (a reception abandoned by its host times out after 5 s)"),
    Code(33, "RUN_ACTIVE", "state", "`load`, `forget` or a `set` of drive.max_speed_mm_s to another value while a run is "
         "in progress, paused or aborted: `stop` first"),
    Code(34, "SCHED_CHECKING", "state", "`run` while the schedule it would start is still being checked (a "
         "fraction of a second after reset, status `sst=checking`): send it again"),
    Code(35, "LOW_BATTERY", "state", "`drive`, `crab`, `run` or `resume` while the battery is below "
         "battery.cutoff_v (status `mode=lowbat`, `bat=` the voltage): charge it"),
    Code(40, "SCHED_VERSION", "schedule", "schedule format version not one the firmware reads (2 or 3: `load` V, "
         "or the image's own header: the upload is abandoned)"),
    Code(41, "SCHED_SIZE", "schedule", "schedule header sizes disagree with the image size (`load` N: not "
         "header + whole segments + CRC, or larger than the EEPROM's schedule area; or the image's own header)"),
    Code(42, "SCHED_CRC", "schedule", "schedule CRC mismatch (an upload: the bytes received do not match the "
         "`load` CRC, or the image's own CRC; the upload is abandoned)"),
    Code(43, "UPLOAD_SEQUENCE", "schedule", "`data` with no upload being received, at an offset other than the "
         "next one, or past the announced length: nothing changed"),
    Code(44, "SCHED_FOREIGN", "schedule", "the schedule was planned for other robot parameters (its plan hash is "
         "not this firmware's `id`): plan it with this robot's file"),
    Code(45, "SCHED_LIMITS", "schedule", "a segment beyond this firmware's limits (speed, wheel speed, "
         "curvature, crab angle, acceleration) or an impossible sequence (a change of direction or of "
         "steering kind without a stop)"),
    Code(46, "NO_ROOM", "schedule", "`load`: the image does not fit beside the schedule in force (the "
         "EEPROM keeps that one until the new one is checked): `forget` first, then the new one goes in alone"),
)
BY_NUMBER = {c.number: c for c in CODES}
BY_NAME = {c.name: c for c in CODES}


@dataclass(frozen=True)
class Command:
    syntax: str
    reply: str
    text: str


COMMANDS = (
    Command("drive R V", "ok",
            "drive on an arc of signed radius R mm (R > 0 turns left; `inf` or `-inf` = straight) "
            "at V mm/s at the chassis centre (V < 0 reverses); integers. Refused, not clamped: "
            "|R| below radius_min, |V| above max_speed_mm_s, or a wheel above its limit. "
            "Deadman: the drive stops drive.drive_timeout_ms after the last accepted `drive`. "
            "Replaces a schedule run."),
    Command("crab PHI V", "ok",
            "drive with every wheel parallel at PHI (integer, 0.01 deg, > 0 counter-clockwise: the chassis "
            "translates that way) at V mm/s; refused beyond the crab range, |V| above max_speed_mm_s or a "
            "wheel above its limit; a switch between `drive` and `crab` stops the motors while the servos "
            "swing. Same deadman as `drive`"),
    Command("stop", "ok", "motors off at once (PWM outputs disconnected), servos hold; mode idle"),
    Command("run", "ok", "run the stored schedule from its start when one is stored (status `src=stored`), "
            "else the built-in one; refused unless its check passed (status `sst=ok`)"),
    Command("pause", "ok", "stop the run where it is (motors off, servos hold); `resume` goes on"),
    Command("resume", "ok", "go on with a paused run, or with a run an obstacle aborted"),
    Command("?", "status line, then ok", "one status line (fields below)"),
    Command("version", "version line, then ok",
            "firmware version, table/schedule/config format versions, robot name, robot file hash"),
    Command("telemetry N", "ok",
            "send a `tlm` line (the status fields) every N ms, rounded up to whole 20 ms ticks, and in a "
            "firmware with wheel encoders a `pose` line (its fields below) once the TX ring has room after it; "
            "0 = off (the default after reset); N <= 60000"),
    Command("sync N", "sync line, then ok",
            "answers `sync N` (N = 0..65535): a host matches replies to its requests by it"),
    Command("load V N CRC", "ok",
            "start a schedule upload (docs/link.md): format version V, N image bytes (decimal), CRC-16/CCITT-"
            "FALSE of the whole image (4 hex digits); it goes into EEPROM the schedule in force does not use"),
    Command("data OFF HEX CRC", "ok (once queued)",
            f"one chunk of an upload: offset OFF (decimal, in order from 0), up to {DATA_MAX_BYTES} bytes as hex, "
            "CRC-16 of the offset (2 bytes, little-endian) and the bytes; after the last one the firmware "
            "reads the slot back, checks it and switches the pointer (`up=save`, then `done`)"),
    Command("forget", "ok", "drop the stored schedule (`run` then starts the built-in one)"),
    Command("set N V", "ok",
            "setting N (docs/bringup.md: trims, reversals, motor gains and directions, drive limits, IR, "
            "battery) to V, an integer in the firmware's unit; applied at once, written to EEPROM when "
            "nothing else uses it (status `stg=wr` until then)"),
    Command("get N", "val line, then ok", "answers `val N V`: setting N's value in force"),
    Command("defaults", "ok", "every setting back to the robot file's value (applied and written as `set`)"),
    Command("stage N V", "ok",
            "setting N to V at the next `commit`, checked now as `set` checks it (nothing applied yet); "
            "staged values are lost at a reset"),
    Command("commit", "ok",
            "every staged setting applied at once and written to EEPROM as one copy: after a reset or power "
            "loss at any moment all of them are old or all new (`omnigen config` uses it); refused with "
            "error:33 when drive.max_speed_mm_s is staged while a run lasts (nothing changes)"),
)
# Bytes outside the lines (docs/protocol.md, "Realtime bytes").
STOP_BYTE = 0x03             # core/rx.h RX_STOP_BYTE: the receive interrupt stops the motors
CANCEL_BYTE = 0x18           # core/line.h LINE_CANCEL_BYTE: voids the partial line, silently

# Status (`?`) and telemetry lines: `status` or `tlm`, then space-separated key=value fields.
MODES = ("idle", "drive", "run", "pause", "done", "abort", "lowbat")
SETTINGS_STATES = ("ee", "def", "old", "wr")              # firmware/settings.h settings_state_t
SOURCES = ("builtin", "stored")
UPLOAD_STATES = ("idle", "recv", "save", "done", "fail")    # firmware/store.h store_up_t
CHECK_STATES = ("ok", "version", "size", "crc", "foreign", "limits", "checking")  # sched_status_t
# What each says (docs/link.md's tables).
UPLOAD_MEANINGS = {
    "idle": "no upload since reset",
    "recv": "receiving chunks",
    "save": "all received: the last writes, the read-back and its CRC check, the pointer copy",
    "done": "the last upload is stored and in force",
    "fail": "the last upload was abandoned (a refused image, a CRC mismatch, 5 s without a chunk): "
            "the previous schedule stands",
}
CHECK_MEANINGS = {
    "ok": "checked: `run` runs it",
    "version": "not a format this firmware reads (magic, version, header or record size)",
    "size": "the header's sizes disagree with the image's",
    "crc": "its CRC does not match",
    "foreign": "planned for other robot parameters (the plan hash differs)",
    "limits": "a segment beyond this firmware's limits, or an impossible sequence",
    "checking": "being checked after a reset (between ticks)",
}
assert tuple(UPLOAD_MEANINGS) == UPLOAD_STATES and tuple(CHECK_MEANINGS) == CHECK_STATES
RESET_CAUSES = {0x01: "por", 0x02: "ext", 0x04: "bor", 0x08: "wdt", 0x10: "jtag"}
STATUS_FIELDS = (
    ("t", "int", "control ticks since reset (50 Hz)"),
    ("mode", "str", "one of " + ", ".join(MODES)),
    ("s", "float", "schedule position, mm along the whole schedule (one decimal, truncated)"),
    ("k", "int", "commanded curvature κ·2³² (1/mm); 0 = straight (and while crabbing)"),
    ("phi", "int", "commanded crab angle, 0.01 deg (0 unless crabbing)"),
    ("v", "int", "commanded chassis speed, mm/s (after the acceleration ramp; < 0 reverse)"),
    ("ir", "bits", "IR sensors FL FR RL RR, 1 = obstacle seen this tick"),
    ("obst", "int", "1 while the motors are held off by an obstacle"),
    ("bad", "int", "lines answered with a `line` kind error (10-19)"),
    ("ref", "int", "well-formed commands refused (errors 20-49)"),
    ("ovr", "int", "receive-buffer overruns (bytes lost)"),
    ("late", "int", "servo frames the control tick missed"),
    ("rst", "str", "reset cause from MCUCSR: " + ", ".join(RESET_CAUSES.values())
     + " joined by '+', or none"),
    ("src", "str", "the schedule `run` starts: stored (uploaded) or builtin"),
    ("sst", "str", "its check: ok, checking (after a reset), or why it failed: " + ", ".join(CHECK_STATES[1:6])),
    ("scrc", "hex", "that schedule image's own CRC-16 (its last two bytes), 4 hex digits"),
    ("ee", "str", "ok, or old: the EEPROM holds an older firmware's layout (ignored: upload again)"),
    ("up", "str", "upload: idle (none since reset), recv (receiving), save (writing, reading back, "
     "switching), done (in force), fail (abandoned: the previous schedule stands)"),
    ("upn", "int", "bytes of the current or last upload received"),
    ("stg", "str", "the settings in force: ee (as stored in EEPROM), def (the robot file's: none stored), "
     "old (a copy of another firmware's format or robot found: the robot file's in force), wr (changed, "
     "being written)"),
    ("bat", "int", "battery voltage, mV, filtered (0 without [battery])"),
)
# The pose line (firmware/pose.c), at the telemetry period in a firmware built with [encoders].
HEADING_SOURCES = ("enc", "gyro")                           # firmware/pose.h POSE_SRC_*
POSE_FIELDS = (
    ("t", "int", "control ticks at the pose's last step (the `t` of the status fields)"),
    ("x", "int", "position, mm, along the heading the pose started at (a run's start: the plan's origin)"),
    ("y", "int", "position, mm, to the left of that heading"),
    ("th", "int", "heading, 0.01 deg, counter-clockwise from the start, -18000..18000"),
    ("l", "int", "left encoder count the last step took (+ forward, x2 decoding)"),
    ("r", "int", "right encoder count the last step took"),
    ("hs", "str", "where the last step's heading came from: gyro (its bias known, reading) or enc "
     "(the encoders' difference)"),
)
# A firmware with a gyro ([imu]) adds these at the status line's end; one without sends none.
SENSOR_STATUS_FIELDS = (
    ("cl", "int", "with `[imu]` only: 1 while the heading hold closes the loop on the gyro, 0 open loop "
     "(`imu.closed_loop` off, the gyro failed, its bias not known yet, or nothing moving; docs/control.md)"),
)
VERSION_FIELDS = (
    ("fw", "str", "omnigen version the firmware was generated and built with"),
    ("tables", "int", "TABLES_FORMAT_VERSION"),
    ("sched", "int", "SCHED_FORMAT_VERSION"),
    ("config", "int", "CONFIG_FORMAT_VERSION (board and config headers)"),
    ("ee", "int", "STORE_LAYOUT_VERSION: the EEPROM layout"),
    ("set", "int", "SETTINGS_FORMAT: the settings' ids and their record (omnigen.twin.settings)"),
    ("robot", "str", "robot name from the robot file"),
    ("sha", "str", "first 16 hex digits of the robot file's SHA-256"),
    ("id", "str", "the plan hash: the robot parameters its schedules must be planned for (omnigen.model.identity)"),
    ("enc", "ints", "only in a firmware built with wheel encoders: the left and right counts now, `LEFT,RIGHT`"),
    ("trim", "ints", "only in a firmware built with wheel encoders: the wheel-speed loop's duty trims off 1, "
     "`LEFT,RIGHT`, in 0.01 % (truncated; 100 = +1.00 %, within ±1000; docs/control.md)"),
    ("imu", "imu", "only in a firmware built with the gyro: `WHO,FLAGS,GZ,OK,FAILED,RESETS,READY,BIAS,HEADING` "
     "(docs/sensors.md): WHO_AM_I and the flags in hex, the last Z read, the good and failed reads, the "
     "bus resets, 1 once the bias is known, the bias in LSB/256, the heading in LSB·tick/256"),
)
# The version fields a build has only with the matching robot-file section.
OPTIONAL_VERSION_FIELDS = ("enc", "trim", "imu")
# Any line the firmware sends may end with it (firmware/protocol.c end_line), in practice only a
# sensors build's version line: a robot name of more than 24 characters with large counters.
SENT_LINE_CHARS = 224        # the longest line sent, its newline included (status_names.h gives it to protocol.c)
CUT_FIELD = ("cut", "int", f"only on a line that would exceed {SENT_LINE_CHARS} characters: `1`, the line ends at "
             "its last whole field that fits and the fields after it are left out (docs/protocol.md)")


def describe(reply: str) -> str:
    """Human text for one reply line: `ok`, `error:N` or anything else as it is."""
    m = re.fullmatch(r"error:(\d+)", reply.strip())
    if not m:
        return reply.strip()
    code = BY_NUMBER.get(int(m.group(1)))
    return f"error {m.group(1)} ({code.kind}): {code.text}" if code else \
        f"error {m.group(1)}: unknown code, no omnigen firmware sends it (is this the omnigen firmware?)"


_VALUE = {"int": re.compile(r"-?[0-9]{1,10}"), "float": re.compile(r"-?[0-9]{1,10}(\.[0-9]{1,3})?"),
          "hex": re.compile(r"[0-9A-Fa-f]{4}"), "bits": re.compile(r"[01]{4}"),
          "str": re.compile(r"[A-Za-z0-9_.+-]{1,40}"), "ints": re.compile(r"-?[0-9]{1,10},-?[0-9]{1,10}"),
          "imu": re.compile(r"[0-9A-F]{2},[0-9A-F]{2}(,-?[0-9]{1,10}){7}")}
# The values a field of kind "str" may take, where the firmware has a fixed set.
_CHOICES = {"mode": MODES, "src": SOURCES, "sst": CHECK_STATES, "ee": ("ok", "old"), "up": UPLOAD_STATES,
            "stg": SETTINGS_STATES}
_POSE_CHOICES = {"hs": HEADING_SOURCES}
# The numbers the firmware prints (put_u32, put_i32 in firmware/protocol.c): an int field is an
# int32 unless named here; a number outside its field's range is no omnigen firmware's line.
_U32, _I32 = (0, 2**32 - 1), (-2**31, 2**31 - 1)
_RANGES = {
    "status": {"t": _U32, "s": (0, 2**24), "obst": (0, 1), "bad": _U32, "ref": _U32, "ovr": _U32, "late": _U32,
               "upn": _U32, "bat": _U32, "cl": (0, 1)},
    "pose": {"t": _U32, "th": (-18000, 18000)},
    "version": {"tables": _U32, "sched": _U32, "config": _U32, "ee": _U32, "set": _U32},
}


def _quote(text: str, limit: int = 120) -> str:
    """`text` for an error message: quoted, non-ASCII escaped, a line of a wrong device cut short."""
    return ascii(text[:limit]) + (f" (and {len(text) - limit} more characters)" if len(text) > limit else "")


def parse_fields(line: str, prefix: str) -> dict:
    """`prefix k=v k=v …` -> dict with the documented types; ValueError if it is not exactly one
    (every field once, each value of its type, nothing else; a version line's sensor fields only
    when the build has the sensor: OPTIONAL_VERSION_FIELDS, a status line's SENSOR_STATUS_FIELDS)."""
    words = line.strip().split(" ")
    quoted = _quote(line)
    if not words or words[0] != prefix:
        raise ValueError(f"not a {prefix} line: {quoted}")
    status = prefix in ("status", "tlm")
    fields = STATUS_FIELDS if status else POSE_FIELDS if prefix == "pose" else VERSION_FIELDS
    choices = _CHOICES if status else _POSE_CHOICES if prefix == "pose" else {}
    types = {name: t for name, t, _ in fields}
    types[CUT_FIELD[0]] = CUT_FIELD[1]
    optional = set(OPTIONAL_VERSION_FIELDS) if prefix == "version" else set()
    ranges = _RANGES["status" if status else prefix] if (status or prefix in _RANGES) else {}
    if status:
        types.update({name: t for name, t, _ in SENSOR_STATUS_FIELDS})
        optional = {name for name, _, _ in SENSOR_STATUS_FIELDS}
    out = {}
    for k, word in enumerate(words[1:], 1):
        key, sep, value = word.partition("=")
        if not sep or key not in types or key in out or key == CUT_FIELD[0] and (k < len(words) - 1 or value != "1"):
            raise ValueError(f"unexpected field {_quote(word)} in {quoted}")
        t = types[key]
        if not _VALUE[t].fullmatch(value) or (key in choices and value not in choices[key]):
            raise ValueError(f"field {key}: {_quote(value)} is not a {t} value it can have, in {quoted}")
        if status and key == "rst" and not (value == "none" or set(value.split("+")) <= set(RESET_CAUSES.values())):
            raise ValueError(f"field rst: {_quote(value)} in {quoted}")
        out[key] = int(value) if t == "int" else float(value) if t == "float" else \
            int(value, 16) if t == "hex" else _numbers(value, t) if t in ("ints", "imu") else value
        lo, hi = ranges.get(key, _I32)
        if t in ("int", "float") and not lo <= out[key] <= hi or \
                t in ("ints", "imu") and not all(_I32[0] <= n <= _U32[1] for n in out[key]):
            raise ValueError(f"field {key}: {_quote(value)} is outside {lo} .. {hi}, in {quoted}")
    missing = set(types) - set(out) - optional - {CUT_FIELD[0]}
    if missing:
        why = " (the firmware cut the line: cut=1, longer than its line buffer)" if "cut" in out else ""
        raise ValueError(f"missing fields {sorted(missing)} in {quoted}{why}")
    return out


def _numbers(value: str, kind: str) -> tuple[int, ...]:
    """A comma list of integers; the gyro's first two (WHO_AM_I, the flags) are hex."""
    words = value.split(",")
    return tuple(int(w, 16) if kind == "imu" and i < 2 else int(w) for i, w in enumerate(words))


def parse_val(line: str) -> tuple[int, int]:
    """`val N V` -> (N, V); ValueError if it is not one."""
    m = re.fullmatch(r"val ([0-9]{1,3}) (-?[0-9]{1,6})", line.strip())
    if not m:
        raise ValueError(f"not a val line: {_quote(line)}")
    return int(m.group(1)), int(m.group(2))


def parse_status(line: str) -> dict:
    return parse_fields(line, "tlm" if line.startswith("tlm") else "status")


def parse_pose(line: str) -> dict:
    """`pose t=… x=… y=… th=… l=… r=… hs=…` -> dict; ValueError if it is not exactly one."""
    return parse_fields(line, "pose")


def uart_divisor(f_cpu_hz: int, baud: int) -> tuple[int, bool, float]:
    """(UBRR, U2X, error %) with the smaller error; normal speed (U2X = 0) on a tie."""
    best = None
    for u2x, div in ((False, 16), (True, 8)):
        ubrr = round(f_cpu_hz / (div * baud)) - 1
        if not 0 <= ubrr <= 4095:
            continue
        err = (f_cpu_hz / (div * (ubrr + 1)) / baud - 1.0) * 100.0
        if best is None or abs(err) < abs(best[2]) - 1e-12:
            best = (ubrr, u2x, err)
    if best is None:
        raise ValueError(f"baud {baud} not reachable from {f_cpu_hz} Hz")
    return best


# ---- docs/protocol.md --------------------------------------------------------------------------
BEGIN = "<!-- BEGIN GENERATED by omnigen.link.protocol.write_docs: do not edit -->"
END = "<!-- END GENERATED -->"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _markdown_tables() -> str:
    out = ["### Commands", "", "| command | reply | what it does |", "|---|---|---|"]
    out += [f"| `{c.syntax}` | {c.reply} | {_cell(c.text)} |" for c in COMMANDS]
    out += ["", "### Error codes", "", "| code | kind | name | meaning |", "|---|---|---|---|"]
    out += [f"| `error:{c.number}` | {c.kind} | `LINE_ERR_{c.name}` | {_cell(c.text)} |" for c in CODES]
    out += ["", "Kinds (the tens digit):", ""]
    out += [f"- **{name}** ({d}x): {text}" for d, (name, text) in KINDS.items()]
    out += ["", "### Status and telemetry fields", "",
            "`?` answers `status` then these fields, then `ok`; telemetry lines are the same with "
            "`tlm` in place of `status`.", "", "| field | type | meaning |", "|---|---|---|"]
    out += [f"| `{n}` | {t} | {text} |" for n, t, text in STATUS_FIELDS + SENSOR_STATUS_FIELDS]
    out += ["", "### Pose fields", "",
            "A firmware built with wheel encoders sends a `pose` line at the telemetry period too, after "
            "the `tlm` line once the TX ring has room: `pose` then these fields.", "",
            "| field | type | meaning |", "|---|---|---|"]
    out += [f"| `{n}` | {t} | {text} |" for n, t, text in POSE_FIELDS]
    out += ["", "### Version fields", "", "`version` answers `version` then these fields, then `ok`.",
            "", "| field | type | meaning |", "|---|---|---|"]
    out += [f"| `{n}` | {t} | {text} |" for n, t, text in VERSION_FIELDS + (CUT_FIELD,)]
    return "\n".join(out) + "\n"


# ---- the firmware's reply codes, generated from CODES ---------------------------------------------
REPLY_CODES_H = "firmware/core/reply_codes.h"     # committed: core/line.h includes it, host builds too


def reply_codes_header() -> str:
    """firmware/core/reply_codes.h: the reply-code enum of core/line.h, from CODES."""
    first_refusal = min(c.number for c in CODES if c.kind != KINDS[1][0])
    out = ["/* generated by omnigen from omnigen/link/protocol.py (make docs-protocol) — do not edit */",
           "#ifndef CORE_REPLY_CODES_H", "#define CORE_REPLY_CODES_H", "",
           f"enum {{ LINE_MAX_CHARS = {LINE_MAX_CHARS} }}; /* longer lines (terminator excluded) are rejected whole */",
           f"/* Most bytes one `data` line carries (2 hex digits each; the line stays within {LINE_MAX_CHARS} chars). */",
           f"enum {{ LINE_DATA_MAX = {DATA_MAX_BYTES} }};",
           "", "/* Reply codes: 0 = ok, else error:N. The tens digit is the kind. */",
           "typedef enum {", "    LINE_OK = 0,"]
    kind = None
    for i, c in enumerate(CODES):
        if c.kind != kind:
            kind = c.kind
            out.append(f"    /* {kind}: {KINDS[c.number // 10][1].split(':')[0].split(';')[0]} */")
        out.append(f"    LINE_ERR_{c.name} = {c.number}{',' if i < len(CODES) - 1 else ''}")
    out += ["} line_reply_t;", "", "/* Reply codes below this one are malformed lines (the `bad` counter). */",
            f"enum {{ LINE_FIRST_REFUSAL = {first_refusal} }};", "", "#endif", ""]
    return "\n".join(out)


# The status line's names of the firmware's states, indexed as the firmware counts them: a
# generated header (firmware/status_names.h) gives protocol.c the same strings.
STATUS_NAMES_H = "firmware/status_names.h"
_STATUS_NAME_TABLES = (
    ("MODE", MODES, "control_mode_t (control.h): the mode field"),
    ("SETTINGS", SETTINGS_STATES, "settings_state_t (settings.h): stg"),
    ("RESET", tuple(RESET_CAUSES.values()), "MCUCSR bit i (the reset cause): rst"),
    ("UPLOAD", UPLOAD_STATES, "store_up_t (store.h): up"),
    ("CHECK", CHECK_STATES, "sched_status_t (core/sched.h): sst"),
    ("HEADING", HEADING_SOURCES, "POSE_SRC_* (pose.h): the pose line's hs"),
)
assert tuple(RESET_CAUSES) == tuple(1 << i for i in range(len(RESET_CAUSES))), "one MCUCSR bit per cause, in order"


def status_names_header() -> str:
    """firmware/status_names.h: per table, its strings as an initializer and their width."""
    out = ["/* generated by omnigen from omnigen/link/protocol.py (make docs-protocol) — do not edit */",
           "#ifndef STATUS_NAMES_H", "#define STATUS_NAMES_H", "",
           "/* The status line's names, indexed as the firmware counts the state (PROGMEM arrays in",
           " * protocol.c: `static const char X_NAMES[][STATUS_X_CHARS] PROGMEM = STATUS_X_NAMES;`). */",
           "", "/* The longest line sent, its newline included; a longer one ends at a field with cut=1. */",
           f"#define SENT_LINE_CHARS {SENT_LINE_CHARS}"]
    for name, values, doc in _STATUS_NAME_TABLES:
        width = max(len(v) for v in values) + 1
        strings = ", ".join(f'"{v}"' for v in values)
        out += ["", f"/* {doc} */", f"#define STATUS_{name}_CHARS {width}", f"#define STATUS_{name}_NAMES {{{strings}}}"]
    out += ["", "#endif", ""]
    return "\n".join(out)


def write_status_names(path: str | Path) -> bool:
    """Write the status-names header; True if the file changed."""
    path, text = Path(path), status_names_header()
    if path.is_file() and path.read_text(encoding="utf-8") == text:
        return False
    path.write_text(text, encoding="utf-8")
    return True


def write_reply_codes(path: str | Path) -> bool:
    """Write the reply-code header; True if the file changed."""
    path, text = Path(path), reply_codes_header()
    if path.is_file() and path.read_text(encoding="utf-8") == text:
        return False
    path.write_text(text, encoding="utf-8")
    return True


def write_docs(path: str | Path) -> bool:
    """Replace the generated part of docs/protocol.md; True if the file changed."""
    return doc_sections.rewrite(path, lambda text: doc_sections.replace_section(text, BEGIN, END,
                                                                                _markdown_tables(), str(path)))
