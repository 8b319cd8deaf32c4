"""A model-checked link: hypothesis drives the compiled firmware in simavr through the harness's
control channel (omnigen.run.harness.Control) with random interleavings of lines (valid, invalid,
partial, bursts of 1-40), stop bytes, cancel bytes, resets and power cuts at random cycles, `set`,
uploads and runs, and after every step checks what the pins and the UART did against a small
model of the link's contract (docs/protocol.md):

- stop: motors off <= 2 ms after the last byte of any stop (the stop byte, a `stop` line), or a
  reset, and off from then on until a motion line (`drive`, `crab`, `run`, `resume`) arrives;
- deadman: a live drive's motors off once its timeout has passed since its last line;
- settle: motors never on while a servo still swings to a new target after a switch between
  drive and crab, a large crab-angle change or a reset (a servo model at the robot's slew rate
  and dead time, fed the pulse widths the firmware really sends), checked in every steering state
  the firmware can be in (a line's steering lands only at a tick after it ran);
- wheels: no wheel above the limits in force (max_wheel_speed_mm_s, the live max speed, the
  command's speed);
- replies: every line answered exactly once, in order, with the reply its command gets, unless a
  stop or a reset dropped it (then at most once);
- persistence: after a reset or a power cut, the settings and the stored schedule are the last
  ones the robot confirmed, or ones still being written when the power went.

The normal suite runs a bounded, derandomized number of examples; `make model-check` runs the long
one (MODEL_EXAMPLES, default 2000). A failure found stays as a regression test below.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import pytest
from hypothesis import HealthCheck, settings, strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from conftest import REPO
from omnigen.model import drive_model
from omnigen.run import harness, sim
from omnigen.twin import kin
from omnigen.link import session as link, protocol
from omnigen.plan import paths, schedule, tables
from omnigen.twin import settings as S
from omnigen.model.robot import load

pytestmark = pytest.mark.simavr

# The firmware's side of the contract that lands with the realtime `stop` line, the settle rule,
# the stop byte's drop of queued lines and live settings. Until then the properties that need it
# are checked in their weaker, present-day form (each flag says which); the integrator sets this
# to True once the firmware fixes are merged, and every property is checked in full.
FIRMWARE_CONTRACT_V2 = True
CONTRACT = {
    # a `stop` line acts within 2 ms whatever precedes it (else: only a stop line on a quiet link)
    "stop_line_anywhere": FIRMWARE_CONTRACT_V2,
    # a stop drops every line not yet executed (else: a motion line before it may still run)
    "stop_drops_queued": FIRMWARE_CONTRACT_V2,
    # the settle survives stop / stop byte / pause, and a reset needs one (else: neither)
    "settle_any_sequence": FIRMWARE_CONTRACT_V2,
    # a lower max speed / shorter deadman reaches a running drive (else: the next drive)
    "live_settings": FIRMWARE_CONTRACT_V2,
    # motor gains are accepted within about +-25 % only (else: today's 0.5 .. 1.99)
    "gain_range": FIRMWARE_CONTRACT_V2,
}
# One fix at a time (a long run, or while merging): MODEL_CONTRACT=stop_line_anywhere,gain_range
for _flag in filter(None, os.environ.get("MODEL_CONTRACT", "").split(",")):
    if _flag not in CONTRACT:
        raise SystemExit(f"MODEL_CONTRACT: unknown flag {_flag!r} (expected some of {', '.join(CONTRACT)})")
    CONTRACT[_flag] = True

ROBOT_FILE = REPO / "robots" / "zheng2013.toml"
ROBOT = load(ROBOT_FILE)
FREQ_HZ = 16_000_000
BYTE_CYCLES = 4576                   # simavr: 11 bits a byte at 38400 baud (docs/harness.md)
MS = FREQ_HZ // 1000
TICK = 20 * MS
STOP_BOUND = 2 * MS                  # the contract: motors off <= 2 ms after a stop's last byte
BOOT_S = 0.35                        # reset -> link answering, built-in schedule checked
SERVO_TOL_US = 22.0                  # ~2 deg: a servo closer than this to its target has settled
SETTLE_GRACE = 2 * TICK              # a new target shows in the pulses within a frame or two
REPLY_BYTES = 400                    # the longest reply (a status line and `ok`) and a telemetry line
SPEED_TOL = 2 * ROBOT.motor.full_duty_speed_mm_s / 256 + 1.0   # two PWM steps, and rounding
RUN_S = 10                           # longer than a run of the schedules here, its settle included
SLEW_US_PER_CYCLE = ROBOT.servo.slew_deg_per_s * ROBOT.servo.us_per_deg / FREQ_HZ
DEAD_CYCLES = round(ROBOT.servo.dead_time_ms * MS)

KEYS = {k: S.SCHEMA.index(S.BY_KEY[k]) for k in ("motor.left_gain", "motor.right_gain", "drive.max_speed_mm_s",
                                                    "drive.drive_timeout_ms")}
GAIN_ONE = 1 << S.GAIN_FRAC_BITS
GAIN_RANGE_V2 = (round(0.75 * GAIN_ONE), round(1.25 * GAIN_ONE))


def fw_range(key: str) -> tuple[int, int]:
    if key.endswith("_gain") and CONTRACT["gain_range"]:
        return GAIN_RANGE_V2
    return S.BY_KEY[key].fw_range(ROBOT)


DEFAULTS = {"motor.left_gain": GAIN_ONE, "motor.right_gain": GAIN_ONE,
            "drive.max_speed_mm_s": round(ROBOT.drive.max_speed_mm_s),
            "drive.drive_timeout_ms": round(ROBOT.drive.drive_timeout_ms)}


@pytest.fixture(scope="module")
def elf():
    builtin = schedule.schedule_for(ROBOT, paths.line(150.0))
    return sim.firmware_for(ROBOT, builtin, str(ROBOT_FILE))


@pytest.fixture(scope="module")
def upload_image():
    return schedule.schedule_for(ROBOT, paths.line(120.0)).image


# ---- what a line should get ----------------------------------------------------------------------
@dataclass
class Expect:
    text: str
    info: str | None                 # the prefix of the line before the reply, or None
    terms: frozenset                 # the replies it may get
    maybe: bool = False              # a stop or reset may have dropped it: at most one reply
    lax: bool = False                # lost bytes (receive overrun) may have turned it into a bad line
    crowded: bool = False            # sent where an overrun can happen (decided at the quiesce)


LINE_ERRORS = frozenset(f"error:{n}" for n in range(10, 20))


def matches(e: Expect, token: tuple[tuple[str, ...], str]) -> bool:
    info, term = token
    if e.lax and term in LINE_ERRORS and not info:
        return True
    if term not in e.terms:
        return False
    if term.startswith("error:") or e.info is None:
        return not info
    return len(info) == 1 and info[0].startswith(e.info)


def tokens_of(lines: list[str]) -> list[tuple[tuple[str, ...], str]]:
    """Replies as (lines before it, `ok`/`error:N`); telemetry is not a reply."""
    out, info = [], []
    for line in lines:
        if line.startswith("tlm "):
            continue
        if line == "ok" or (line.startswith("error:") and line[6:].isdigit()):
            out.append((tuple(info), line))
            info = []
        else:
            info.append(line)
    return out


def match_replies(expects: list[Expect], tokens) -> bool:
    """Can the replies be the lines' own, in order, each at most once (exactly once unless maybe)?"""
    reach = {0}
    for e in expects:
        nxt = set(reach) if e.maybe else set()
        nxt |= {j + 1 for j in reach if j < len(tokens) and matches(e, tokens[j])}
        reach = nxt
        if not reach:
            return False
    return len(tokens) in reach


# ---- the servo model ------------------------------------------------------------------------------
class Servo:
    """Where one servo can be: an interval of pulse widths (µs) that moves towards each commanded
    width at the slew rate, after the dead time. Unknown (the whole range) at power-on."""

    def __init__(self):
        self.lo, self.hi = ROBOT.servo.pulse_min_us, ROBOT.servo.pulse_max_us
        self.t = 0
        self.cmds: list[tuple[int, float]] = []       # (effective cycle, width) not yet applied
        self.target: float | None = None
        self._goal: float | None = None               # the command the servo follows now
        self.commanded_at = -1                        # the cycle of the last pulse

    def command(self, t: int, width_us: float) -> None:
        self.cmds.append((t + DEAD_CYCLES, width_us))
        self.target = width_us
        self.commanded_at = t

    def _move(self, until: int, goal: float | None) -> None:
        if goal is not None and until > self.t:
            step = SLEW_US_PER_CYCLE * (until - self.t)
            self.lo = min(goal, self.lo + step) if self.lo < goal else max(goal, self.lo - step)
            self.hi = min(goal, self.hi + step) if self.hi < goal else max(goal, self.hi - step)
        self.t = max(self.t, until)

    def advance(self, t: int) -> None:
        while self.cmds and self.cmds[0][0] <= t:
            at, width = self.cmds.pop(0)
            self._move(at, self._goal)
            self._goal = width
        self._move(t, self._goal)

    def settled(self, t: int) -> bool:
        self.advance(t)
        if self.target is None:
            return True
        return max(abs(self.lo - self.target), abs(self.hi - self.target)) <= SERVO_TOL_US


# ---- the machine ----------------------------------------------------------------------------------
_TABLE = []
_WIDTHS: dict = {}


def widths_of(steer) -> tuple[int, ...]:
    """The pulse widths (cycles, per channel) a steering gives with the robot file's calibration:
    the kinematics' twin (omnigen.twin.kin), so the pulses can tell which line reached the servos."""
    if steer not in _WIDTHS:
        if not _TABLE:
            _TABLE.append(tables.tables_for(ROBOT))
        if steer[0] == "crab":
            ocr, _ = kin.kin_crab(_TABLE[0], [steer[1]])
        else:
            ocr, _ = kin.kin_lookup(_TABLE[0], [0 if steer[1] in ("inf", "-inf") else round(2**32 / int(steer[1]))])
        _WIDTHS[steer] = tuple(round((int(o) + 1) * tables.TICK_US * MS / 1000) for o in ocr[:, 0])
    return _WIDTHS[steer]


def steering_of(text: str):
    w = text.split()
    if w[0] == "drive":
        return ("arc", w[1])
    if w[0] == "crab":
        return ("crab", int(w[1]))
    return ("arc", "inf")                 # `run`: the schedules here are straight lines


@dataclass
class Model:
    pending: list[Expect] = field(default_factory=list)       # lines sent since the last quiesce
    partial: bool = False                                      # a partial line is open
    stops: list[int] = field(default_factory=list)             # cycles motors must be off from
    motion: list[tuple[int, str]] = field(default_factory=list)  # (arrival, line) of motion lines
    settings: dict = field(default_factory=lambda: {k: {v} for k, v in DEFAULTS.items()})
    committed: dict = field(default_factory=lambda: dict(DEFAULTS))
    possible: dict = field(default_factory=lambda: {k: {v} for k, v in DEFAULTS.items()})
    scrc: int | None = None                                    # the schedule in force (its CRC)
    scrc_possible: set = field(default_factory=set)
    # What the firmware's steering in force can be, and the settle owed in each case: steering at
    # the servos (None = unknown) -> None or (owed from, ends no earlier than a settle owed from):
    # the span of the settles owed. A motion line's steering reaches the servos at the first tick
    # after it runs, unless a stop, another motion line or a reset comes first; until that is
    # decided the line is in flight (`flight`), and a check fails only where every possible state
    # owes a settle.
    worlds: dict = field(default_factory=lambda: {None: None})
    flight: tuple | None = None        # (its arrival, latest run, its steering, may be refused)
    live_max: list[tuple[int, int]] = field(default_factory=list)     # (arrival, max speed)
    deadman: list[tuple[int, int]] = field(default_factory=list)      # (arrival, timeout ms)
    exec_by: dict = field(default_factory=dict)                # a motion line's arrival -> executed by
    refusable: set = field(default_factory=set)                # arrivals of motion lines maybe refused
    stopped_since_motion: bool = False
    staged: dict = field(default_factory=dict)                 # `stage`d, not yet committed (key -> value)


# ---- the rules' lines ----------------------------------------------------------------------------
PARTIAL = st.sampled_from([b"", b"", b"dri", b"drive in", b"sto", b"drive inf 10", b"se"])
DELAY = st.sampled_from([0.0005, 0.003, 0.02, 0.1, 0.4])
_SPEEDS = st.sampled_from([0, 30, 100, 120, 121, -50, -120])
LINE = st.one_of(
    st.sampled_from([("ok", b"?"), ("ok", b"version"), ("ok", b"stop"), ("ok", b"pause"), ("ok", b"resume"),
                     ("ok", b"run"), ("ok", b"telemetry 20"), ("ok", b"telemetry 0"), ("ok", b"sync 7"),
                     ("ok", b"get 14")]),
    st.builds(lambda r, v: ("ok", f"drive {r} {v}".encode()), st.sampled_from(["inf", "-inf", "500", "-1000"]), _SPEEDS),
    st.builds(lambda p, v: ("ok", f"crab {p} {v}".encode()), st.sampled_from([0, 2400, -2400]), _SPEEDS),
    st.sampled_from([("bad", b"frobnicate"), ("bad", b"drive x 5"), ("bad", b"drive"), ("bad", b"x" * 70),
                     ("bad", b"ab\x07c"), ("bad", b"? 1")]),
)

STATS: dict[str, int] = {}


def counted(f):
    """Counts a rule's runs (the test prints them: what the examples exercised)."""
    import functools

    @functools.wraps(f)
    def wrapper(self, *a, **k):
        STATS[f.__name__] = STATS.get(f.__name__, 0) + 1
        return f(self, *a, **k)
    return wrapper


class LinkMachine(RuleBasedStateMachine):
    elf = None
    image = None

    def __init__(self):
        super().__init__()
        self.c = harness.Control(self.elf, robot=ROBOT)
        self.m = Model()
        self.wire_free = 0
        self.out: list[str] = []                 # output lines since the last quiesce
        self.motors = [0, 0]
        self.on_since: int | None = None
        self.servos = [Servo() for _ in range(4)]
        self.ovr = 0
        self.sync_n = 40000                      # the rules send `sync 7` only
        self.c.run_for(BOOT_S)
        self._collect()
        self.quiesce()

    def teardown(self):
        try:
            self.quiesce()
        finally:
            self.c.close()

    # -- the wire
    def send(self, data: bytes) -> list[int]:
        """Queue bytes; the cycle each one's last bit arrives (the line is free or after the last)."""
        start = max(self.c.cycle, self.wire_free)
        self.c.uart(data)
        self.wire_free = start + len(data) * BYTE_CYCLES
        return [start + (i + 1) * BYTE_CYCLES for i in range(len(data))]

    def run(self, seconds: float) -> None:
        self.c.run_to(self.c.cycle + round(seconds * FREQ_HZ))
        self._collect()

    def _collect(self) -> None:
        self.out += self.c.lines()
        self._check_events(self.c.events())

    def quiesce(self, max_s: float = 6.0) -> None:
        """Run until every line sent is answered (a `sync N` behind them comes back: replies keep
        their order), then check the replies of every line since the last quiesce and read the
        settings back."""
        # CAN voids an open partial line (ours, or lines merged by lost bytes): the sync starts
        # fresh. A sync lost to an overrun is sent again, as the host link does.
        self.m.partial = False
        for attempt in range(8):
            self.sync_n = (self.sync_n + 1) % 65536
            marker = f"sync {self.sync_n}"
            self.send(bytes([protocol.CANCEL_BYTE]) + marker.encode() + b"\n")
            end = self.c.cycle + round(max_s / 4 * FREQ_HZ)
            while marker not in self.out and self.c.cycle < end:
                self.c.run_to(end, until=("tx",))
                self._collect()
            if marker in self.out:
                break
            self.m.pending.append(Expect(marker, marker, frozenset({"ok"}), maybe=True, lax=True))
        self.run(0.001)
        assert marker in self.out, ("no reply to a sync", self.out[-5:])
        at = self.out.index(marker)
        rest = self.out[at + 1:]
        self.out = self.out[:at]
        assert tokens_of(rest)[:1] == [((), "ok")], ("sync not answered ok", rest)
        self.out = self.out + rest[rest.index("ok") + 1:]     # telemetry after it, if any
        stat = self.status()
        if int(stat["ovr"]) != self.ovr:        # bytes were lost: crowded lines may have merged
            for e in self.m.pending:
                if e.crowded:
                    e.lax = e.maybe = True
        self.ovr = int(stat["ovr"])
        tokens = tokens_of(self.out)
        assert match_replies(self.m.pending, tokens), (
            "replies do not match the lines sent", [(e.text, e.maybe) for e in self.m.pending], tokens)
        self.m.pending = []
        self.out = []
        # what is in force now, exactly
        for key, n in KEYS.items():
            val = self.ask(f"get {n}")
            v = int(val[0].split()[2])
            assert v in self.m.settings[key], (key, v, self.m.settings[key])
            self.m.settings[key] = {v}
        if stat["stg"] in ("ee", "def"):
            for key in KEYS:
                (v,) = self.m.settings[key]
                self.m.committed[key] = v
                self.m.possible[key] = {v}
        if stat["up"] in ("done", "fail", "idle"):
            self.m.scrc = stat["scrc"]
            # (nothing known before the first status)
            assert not self.m.scrc_possible or self.m.scrc in self.m.scrc_possible, (stat, self.m.scrc_possible)
            self.m.scrc_possible = {self.m.scrc}

    def ask(self, line: str, max_s: float = 1.0) -> list[str]:
        """On a quiet link: one line and its reply (checked: exactly one)."""
        start = len(self.out)
        arrivals = self.send(line.encode() + b"\n")
        end = self.c.cycle + round(max_s * FREQ_HZ)
        while self.c.cycle < end:
            self.c.run_to(end, until=("tx",))
            self._collect()
            toks = tokens_of(self.out[start:])
            if toks:
                break
        toks = tokens_of(self.out[start:])
        assert len(toks) == 1, (line, self.out[start:])
        del self.out[start:]
        self._note_stop_line(line, arrivals[-1])
        return list(toks[0][0]) + [toks[0][1]]

    def status(self) -> dict:
        r = self.ask("?")
        assert r[-1] == "ok", r
        return protocol.parse_status(r[0])

    # -- the model of what a line does
    def expect(self, text: str) -> Expect:
        w = text.split()
        m = self.m
        ok = frozenset({"ok"})
        if w[0] == "?":
            return Expect(text, "status ", ok)
        if w[0] == "version":
            return Expect(text, "version ", ok)
        if w[0] == "sync":
            return Expect(text, f"sync {w[1]}", ok)
        if w[0] == "get":
            return Expect(text, f"val {w[1]} ", ok)
        if w[0] == "telemetry":
            return Expect(text, None, ok)
        if w[0] in ("stop",):
            return Expect(text, None, ok)
        if w[0] in ("drive", "crab"):
            v = abs(int(w[2]))
            maxes = m.settings["drive.max_speed_mm_s"]
            terms = set()
            if v <= max(maxes):
                terms.add("ok")
            if v > min(maxes):
                terms.add("error:21")
            return Expect(text, None, frozenset(terms))
        if w[0] == "set":
            key = next(k for k, n in KEYS.items() if n == int(w[1]))
            lo, hi = fw_range(key)
            terms = ok if lo <= int(w[2]) <= hi else frozenset({"error:25"})
            if key == "drive.max_speed_mm_s" and self._run_may_last():
                terms |= {"error:33"}            # refused while a run lasts (docs/protocol.md)
            return Expect(text, None, terms)
        if w[0] == "run":
            return Expect(text, None, frozenset({"ok", "error:32", "error:34"}))
        if w[0] == "pause":
            return Expect(text, None, frozenset({"ok", "error:30"}))
        if w[0] == "resume":
            return Expect(text, None, frozenset({"ok", "error:31"}))
        if w[0] in ("load", "data"):           # any upload reply: the upload's checks decide
            return Expect(text, None, frozenset({"ok"} | {f"error:{n}" for n in (17, 32, 33, *range(40, 47))}))
        raise AssertionError(text)

    def _run_may_last(self) -> bool:
        """A `run` or `resume` sent in the last RUN_S may still be running (the schedules here
        are short straight lines)."""
        return any(text.split()[0] in ("run", "resume") and a > self.c.cycle - RUN_S * FREQ_HZ
                   for a, text in self.m.motion)

    def _note_stop_line(self, text: str, last_byte: int) -> None:
        if text == "stop":
            self.m.stops.append(last_byte + STOP_BOUND)

    def burst(self, items: list[tuple[str, bytes]], partial: bytes = b"") -> None:
        """Send lines in one write. items: (kind, bytes of the line without LF)."""
        data = b""
        ends = []
        for _, raw in items:
            data += raw + b"\n"
            ends.append(len(data) - 1)
        data += partial
        quiet = not self.m.pending and not self.m.partial
        crowded = len(data) > 48 or bool(self.m.pending)
        arrivals = self.send(data)
        merged = self.m.partial
        for i, (kind, raw) in enumerate(items):
            text = raw.decode("latin-1")
            at = arrivals[ends[i]]
            if merged:                   # joined to the open partial line: a bad line
                e = Expect(text, None, LINE_ERRORS)
                merged = False
            elif kind == "bad":
                e = Expect(text, None, LINE_ERRORS)
            else:
                e = self.expect(text)
                # a line runs once the replies before it have room: at most REPLY_BYTES each
                backlog = (len(self.m.pending) + 1) * REPLY_BYTES * BYTE_CYCLES
                self._model_line(text, at, first=(i == 0 and quiet), e=e, backlog=backlog)
            e.crowded = crowded
            self.m.pending.append(e)
        self.m.partial = merged or bool(partial)

    def _burst_raw(self, items) -> None:
        """A burst whose `load`/`data` lines get whatever reply the upload state gives."""
        upload = [(k, raw) for k, raw in items]
        self.burst(upload)

    def _model_line(self, text: str, at: int, first: bool, e: Expect, backlog: int = 0) -> None:
        m = self.m
        w = text.split()
        if w[0] == "stop":
            if CONTRACT["stop_line_anywhere"] or first:
                m.stops.append(at + STOP_BOUND)
            else:
                m.stops.append(None)             # acts, but with no bound on when
            self._stop_effects(at)
            return
        if w[0] in ("drive", "crab", "run", "resume") and "ok" in e.terms:
            m.motion.append((at, text))
            m.exec_by[at] = at + backlog
            if w[0] in ("drive", "crab"):
                m.deadman.append((at, max(m.settings["drive.drive_timeout_ms"])))
            # `resume` goes on with the run: the schedules here are straight lines
            steer = steering_of(text) if w[0] != "resume" else ("arc", "inf")
            refusable = e.terms != frozenset({"ok"})
            if refusable:
                m.refusable.add(at)
            if CONTRACT["settle_any_sequence"]:
                self._land(at)                   # this line comes before the one in flight ticked?
                m.flight = (at, at + backlog, steer, refusable)
            else:
                self._legacy_motion(w[0], steer)
            m.stopped_since_motion = False
            return
        if w[0] == "set":
            key = next(k for k, n in KEYS.items() if n == int(w[1]))
            lo, hi = fw_range(key)
            v = int(w[2])
            if lo <= v <= hi:
                self._set_effects(key, v, at, {v})

    def _set_effects(self, key: str, v: int, at: int, stored) -> None:
        """A setting changed in force at cycle `at` (maybe: the values stay possible ones), to be
        stored as one of `stored`."""
        m = self.m
        m.settings[key] = m.settings[key] | {v}
        m.possible[key] |= stored
        if key == "drive.max_speed_mm_s":
            m.live_max.append((at, v))
        if key == "drive.drive_timeout_ms":
            m.deadman.append((at, -v))          # a shorter one cuts the time left (V2)

    # -- the steering in force
    @staticmethod
    def _switches(was, steer) -> bool:
        """Does going from steering `was` to `steer` owe a settle (a switch of kind, or a new crab
        angle: the crab angles drawn here are all beyond the settle threshold)? Unknown: no."""
        return was is not None and (was[0] != steer[0] or (steer[0] == "crab" and was != steer))

    @staticmethod
    def _owe(span, o: int):
        """One more settle owed from o: owed once the latest is (with one span for all of them,
        a state owes no more than it does), over once the earliest is."""
        return (o, o) if span is None else (max(span[0], o), min(span[1], o))

    @staticmethod
    def _merge(worlds: dict, steer, span) -> None:
        """Add a state; two with one steering become one that owes only what both owe (a check
        fails only if every state owes, so knowing less never fails a correct firmware)."""
        if steer not in worlds:
            worlds[steer] = span
        elif worlds[steer] is None or span is None:
            worlds[steer] = None
        else:
            worlds[steer] = (max(worlds[steer][0], span[0]), min(worlds[steer][1], span[1]))

    def _apply(self, steer, owed_from: int, worlds: dict | None = None) -> dict:
        out: dict = dict(worlds or {})
        for was, span in self.m.worlds.items():
            self._merge(out, steer, self._owe(span, owed_from) if self._switches(was, steer) else span)
        return out

    def _land(self, t: int, interrupted: bool = True) -> None:
        """Decide the line in flight at cycle t: a stop, a motion line or a reset arriving then
        (`interrupted`), or only time passing. It reached the servos if a tick came after it ran
        and before t; past its last possible tick it surely did (unless it may have been refused)."""
        m = self.m
        if m.flight is None:
            return
        at, ran_by, steer, refusable = m.flight
        surely_ticked = t > ran_by + TICK + STOP_BOUND
        if not interrupted and not surely_ticked:
            return
        m.flight = None
        m.worlds = self._apply(steer, min(ran_by, t), None if surely_ticked and not refusable else m.worlds)

    def _land_by_pulse(self, t: int, ch: int, width_cycles: int) -> None:
        """A servo's pulse changed at t to the width the line in flight asks for, and to none a
        steering already in force can give: that line ran, and a tick staged it, before t."""
        m = self.m
        if m.flight is None or t <= m.flight[0]:
            return
        steer = m.flight[2]
        if widths_of(steer)[ch] != width_cycles:
            return
        if any(was is not None and widths_of(was)[ch] == width_cycles for was in m.worlds):
            return                               # as well a steering landed earlier, shown late
        m.flight = None
        m.worlds = self._apply(steer, t - STOP_BOUND)   # owed now: its switch stopped the motors
        STATS["landed_by_pulse"] = STATS.get("landed_by_pulse", 0) + 1

    def _map_obligations(self, f) -> None:
        """Each state's span of owed settles through f (None stays None)."""
        out: dict = {}
        for was, span in self.m.worlds.items():
            self._merge(out, was, None if span is None else f(span))
        self.m.worlds = out

    def _legacy_motion(self, cmd: str, steer) -> None:
        """The settle as the firmware before the settle rule kept it (settle_any_sequence off)."""
        m = self.m
        (was, span), = m.worlds.items()
        at = m.motion[-1][0]
        if cmd != "resume" and was is not None and was[0] != steer[0] and not m.stopped_since_motion:
            span = self._owe(span, m.exec_by[at])   # a stop between the two can leave the kind as it was
        if cmd in ("drive", "crab") and (was is None or steer[0] == was[0]):
            span = None                          # a live line of the current kind ended a settle
        if cmd in ("drive", "crab"):             # a run stopped before its first tick: the kind before
            was = steer
        m.worlds = {was: span}

    def _stop_effects(self, at: int) -> None:
        self.m.stopped_since_motion = True
        self._land(at)
        if CONTRACT["stop_drops_queued"] and CONTRACT["stop_line_anywhere"]:
            # a line not run when the stop acts never runs: a settle it may owe is owed by then
            self._map_obligations(lambda span: (min(span[0], at + STOP_BOUND), min(span[1], at + STOP_BOUND)))
        if not CONTRACT["settle_any_sequence"]:
            self._map_obligations(lambda span: None)   # today a stop can end a settle (lines before it)
        for e in self.m.pending:
            e.maybe = True                               # a stop drops lines not yet executed

    # -- checks on what the pins did
    def _forbidden_from(self, t: int) -> bool:
        """Must the motors be off at cycle t (a stop or the deadman, and no motion line since)?"""
        m = self.m
        last_motion = max((a for a, _ in m.motion if a <= t), default=None)
        for s in m.stops:
            if s is None:
                continue
            if s <= t and (last_motion is None or last_motion < s - STOP_BOUND):
                if not CONTRACT["stop_drops_queued"]:
                    # a motion line sent shortly before the stop may still run after it
                    if self._queued_before(s):
                        continue
                return True
        # the deadman of a live drive
        if last_motion is not None:
            line = next(text for a, text in reversed(m.motion) if a == last_motion)
            # (a line that may have been refused leaves whatever ran before it going: no deadman
            # of its own is then certain)
            if line.split()[0] in ("drive", "crab") and last_motion not in m.refusable:
                timeout = next(v for a, v in reversed(m.deadman) if a <= last_motion and v > 0)
                deadline = m.exec_by[last_motion] + timeout * MS + 2 * TICK + STOP_BOUND
                if CONTRACT["live_settings"]:
                    for a, v in m.deadman:
                        if v < 0 and a > last_motion:
                            deadline = min(deadline, a + (-v) * MS + 2 * TICK + STOP_BOUND)
                if t >= deadline:
                    return True
        return False

    def _check_events(self, events: list[dict]) -> None:
        for e in sorted(events, key=lambda e: e["t"]):
            t = e["t"]
            ev = e["ev"]
            if ev == "servo":
                if e["width_cycles"] / 16 != self.servos[e["ch"]].target:
                    self._land_by_pulse(t, e["ch"], e["width_cycles"])
                self.servos[e["ch"]].command(t, e["width_cycles"] / 16)
                if any(self.motors):
                    self._check_settle(t)
                else:
                    self._discharge(t)
            elif ev == "pwm":
                was = any(self.motors)
                self.motors[e["ch"]] = e["on"]
                if e["on"] and not was:
                    self.on_since = t
                    assert not self._forbidden_from(t), ("motors on when they must be off", t, e)
                    self._check_settle(t)
                if not any(self.motors) and self.on_since is not None:
                    self._check_on_interval(self.on_since, t)
                    self.on_since = None
            elif ev == "reset":
                if any(self.motors) and self.on_since is not None:
                    self._check_on_interval(self.on_since, t)
                self.motors = [0, 0]
                self.on_since = None
            elif ev == "motor" and "period_cycles" in e:
                self._check_wheel(e)
                if any(self.motors):             # each frame a wheel turns: no servo may swing
                    self._check_settle(t)
        if any(self.motors) and self.on_since is not None:
            self._check_on_interval(self.on_since, self.c.cycle)

    def _queued_before(self, s: int) -> bool:
        """A motion line that arrived before the stop may not have run yet when it came."""
        return any(a <= s - STOP_BOUND <= self.m.exec_by[a] for a, _ in self.m.motion)

    def _check_on_interval(self, on: int, off: int) -> None:
        """Motors on over [on, off): no stop or deadman may fall inside."""
        m = self.m
        for s in m.stops:
            if s is not None and on < s < off:
                motion_after = any(s - STOP_BOUND < a < off for a, _ in m.motion)
                if not motion_after and not (not CONTRACT["stop_drops_queued"] and self._queued_before(s)):
                    raise AssertionError(("motors still on after a stop", s - STOP_BOUND, "on", on, "off", off))
        probe = min(off - 1, self.c.cycle)
        if probe > on:
            assert not self._forbidden_from(probe), ("motors on past a stop or the deadman", on, off)

    def _check_settle(self, t: int) -> None:
        self._land(t, interrupted=False)
        if not all(span is not None and span[0] + STOP_BOUND <= t for span in self.m.worlds.values()):
            return                               # some state the firmware can be in owes none
        unsettled = [ch for ch, s in enumerate(self.servos) if not s.settled(t)]
        assert not unsettled, ("motors on while servos swing", t, unsettled,
                               [(s.lo, s.hi, s.target) for s in self.servos], sorted(self.m.worlds.items(), key=str))
        # settled after the new targets can have shown: the settle is done
        self._map_obligations(lambda span: span if span[1] + SETTLE_GRACE + DEAD_CYCLES > t else None)

    def _discharge(self, t: int) -> None:
        """A settle is owed until the servos have reached the targets its switch, crab change or
        reset gave them, motors on or not: once they have, a later change of curvature is one
        more arc-to-arc change (no settle), as it is on any other way to a standstill."""
        self._land(t, interrupted=False)
        if not all(s.settled(t) for s in self.servos):
            return

        def discharged(span):
            if span[1] + SETTLE_GRACE + DEAD_CYCLES > t:
                return span
            if any(s.commanded_at < span[1] + SETTLE_GRACE for s in self.servos):
                return span                      # the new targets have not shown in every pulse yet
            return None
        self._map_obligations(discharged)

    def _check_wheel(self, e: dict) -> None:
        duty = e["pulse_cycles"] / e["period_cycles"]
        worth = duty * ROBOT.motor.full_duty_speed_mm_s
        gain = min(self.m.settings["motor.left_gain" if e["ch"] == 0 else "motor.right_gain"]) / GAIN_ONE
        wheel = worth * gain
        limit = ROBOT.motor.max_wheel_speed_mm_s
        assert wheel <= limit + SPEED_TOL, ("wheel above max_wheel_speed_mm_s", e, wheel)
        if CONTRACT["gain_range"]:
            assert worth <= limit / (GAIN_RANGE_V2[0] / GAIN_ONE) + SPEED_TOL, ("duty cap above the gain range", e)
        # a straight live drive or crab: no faster than the commands of the last ramp's time
        t = e["t"] + e.get("frame_cycles", 0)
        recent = [(a, text) for a, text in self.m.motion if a <= e["t"]]
        if not recent:
            return
        a_last, text = recent[-1]
        if a_last in self.m.refusable:
            return                               # maybe refused: what ran before it may go on
        w = text.split()
        if w[0] == "crab" or (w[0] == "drive" and w[1] in ("inf", "-inf")):
            ramp = round(ROBOT.drive.max_speed_mm_s / ROBOT.drive.accel_mm_s2 * FREQ_HZ) + 2 * TICK
            # each earlier command's speed, decelerating at the ramp from when the next one ran
            bound = abs(int(w[2]))
            speeds = [self._wheel_bound(x) for _, x in recent]
            for i in range(len(recent) - 1):
                replaced = self.m.exec_by[recent[i + 1][0]] + 2 * TICK
                left_s = max(0.0, (e["t"] - replaced) / FREQ_HZ)
                bound = max(bound, speeds[i] - ROBOT.drive.accel_mm_s2 * left_s)
            if CONTRACT["live_settings"]:
                for a, v in self.m.live_max:         # slowing from it at the ramp within a tick
                    if a_last < a and a + 2 * TICK <= e["t"]:
                        since_s = (e["t"] - a - 2 * TICK) / FREQ_HZ
                        bound = min(bound, max(v, bound - ROBOT.drive.accel_mm_s2 * since_s))
            assert wheel <= bound + SPEED_TOL, ("wheel faster than commanded", text, e, wheel, bound)

    @staticmethod
    def _wheel_bound(text: str) -> float:
        """The fastest wheel a motion line can ask for: its speed when straight or crabbing."""
        w = text.split()
        if w[0] == "crab" or (w[0] == "drive" and w[1] in ("inf", "-inf")):
            return abs(int(w[2]))
        return ROBOT.motor.max_wheel_speed_mm_s

    # -- after a reset
    def _after_reset(self, cycle: int) -> None:
        m = self.m
        for e in m.pending:
            e.maybe = True
        m.stops.append(cycle)
        m.stopped_since_motion = True
        m.partial = False
        # the firmware stages straight ahead from the first frame after a reset: the reset's
        # settle is the swing from wherever the servos were to that
        if CONTRACT["settle_any_sequence"]:
            self._land(cycle)
            worlds: dict = {}
            for span in m.worlds.values():       # settles of lines not run are lost
                self._merge(worlds, ("arc", "inf"), (cycle, cycle if span is None else min(span[1], cycle)))
            m.worlds = worlds
        else:
            m.worlds = {None: None}
        m.settings = {k: set(v) for k, v in m.possible.items()}
        m.staged = {}                             # staged values are lost at a reset
        m.scrc_possible = set(m.scrc_possible)
        self.run(BOOT_S)
        # the lines sent before the reset: whatever happened to them, resynchronise
        self.out = []
        self.m.pending = []
        self.send(bytes([protocol.CANCEL_BYTE]))
        self.run(0.01)
        self.out = []
        self.quiesce()

    # -- rules
    @rule(items=st.lists(LINE, min_size=1, max_size=40), tail=PARTIAL, delay=DELAY)
    @counted
    def lines(self, items, tail, delay):
        """A burst of 1-40 lines in one write, maybe ending in a partial line."""
        self.burst(items, tail)
        self.run(delay)

    @rule(items=st.lists(LINE, min_size=1, max_size=4), tail=PARTIAL, delay=DELAY)
    @counted
    def few_lines(self, items, tail, delay):
        self.burst(items, tail)
        self.run(delay)

    @rule(before=st.lists(LINE, max_size=30), tail=PARTIAL, after=st.lists(LINE, max_size=3), delay=DELAY)
    @counted
    def stop_in_a_paste(self, before, tail, after, delay):
        """`stop` written behind other lines (a terminal paste, a host that does not wait)."""
        self.burst(before + [("ok", b"stop")] + after, tail)
        self.run(delay)

    def _drive_on_a_quiet_link(self, line: bytes, telemetry: int) -> None:
        self.quiesce()
        self.burst([("ok", f"telemetry {telemetry}".encode()), ("ok", line)])
        self.run(0.5)                                # ramped up: the motors are on

    @rule(n=st.integers(0, 25), what=st.sampled_from([b"?", b"version", b"get 14"]),
          telemetry=st.sampled_from([0, 20]), delay=DELAY)
    @counted
    def drive_then_stop_behind_a_paste(self, n, what, telemetry, delay):
        """`drive inf 100`, then one write of n lines ending in `stop` (a terminal paste)."""
        self._drive_on_a_quiet_link(b"drive inf 100", telemetry)
        self.burst([("ok", what)] * n + [("ok", b"stop")])
        self.run(delay)

    @rule(n=st.integers(0, 6), kind=st.sampled_from(["byte", "upload"]), gap_us=st.integers(0, 3000))
    @counted
    def stop_byte_behind_queued_lines(self, n, kind, gap_us):
        """Lines still queued (behind replies, or a chunk waiting for EEPROM room) when the stop
        byte comes: a `drive` among them must not run after it."""
        self._drive_on_a_quiet_link(b"drive inf 100", 0)
        items = [("ok", b"?")] * n + [("ok", b"drive inf 100")]
        if kind == "upload":
            image = self.image
            load = [("ok", link.load_line(image).encode())] + [("ok", d.encode()) for _, d in link.data_lines(image)]
            items = load + items
        self._burst_raw(items)
        self.run(gap_us / 1e6)
        self.stop_byte(0.3)

    @rule(key=st.sampled_from(["drive.max_speed_mm_s", "drive.drive_timeout_ms"]),
          crab=st.booleans())
    @counted
    def set_while_driving(self, key, crab):
        """A lower max speed or a shorter deadman while a live drive runs."""
        self._drive_on_a_quiet_link(b"crab 2400 120" if crab else b"drive inf 120", 0)
        v = 10 if key == "drive.max_speed_mm_s" else 20
        self.burst([("ok", f"set {KEYS[key]} {v}".encode())])
        self.run(1.0)

    @rule(delay=st.sampled_from([0.0, 0.0003, 0.001, 0.005, 0.02, 0.1]))
    @counted
    def stop_byte(self, delay):
        arrivals = self.send(bytes([protocol.STOP_BYTE]))
        self.m.stops.append(arrivals[0] + STOP_BOUND)
        self.m.partial = False
        self._stop_effects(arrivals[0])
        self.run(max(delay, 0.003))

    @rule(delay=st.sampled_from([0.0, 0.001, 0.02]))
    @counted
    def cancel_byte(self, delay):
        self.send(bytes([protocol.CANCEL_BYTE]))
        self.m.partial = False
        self.run(max(delay, 0.001))

    @rule(seconds=st.sampled_from([0.01, 0.05, 0.3, 1.2]))
    @counted
    def wait(self, seconds):
        self.run(seconds)

    @rule()
    @counted
    def stop_line_on_a_quiet_link(self):
        self.quiesce()
        self.burst([("ok", b"stop")])
        self.run(0.01)

    @rule(key=st.sampled_from(sorted(KEYS)), data=st.data())
    @counted
    def set_on_a_quiet_link(self, key, data):
        lo, hi = S.BY_KEY[key].fw_range(ROBOT)
        v = data.draw(st.sampled_from(sorted({lo, hi, (lo + hi) // 2, lo - 1, hi + 1, DEFAULTS[key]}
                                             | ({GAIN_RANGE_V2[0] - 1, GAIN_RANGE_V2[1] + 1} if "gain" in key else set()))))
        self.quiesce()
        self.burst([("ok", f"set {KEYS[key]} {v}".encode())])
        self.run(data.draw(st.sampled_from([0.001, 0.05, 1.0])))

    def set_on_a_quiet_link_value(self, key, value, delay):
        self.quiesce()
        self.burst([("ok", f"set {KEYS[key]} {value}".encode())])
        self.run(delay)

    @rule(kind=st.sampled_from(["reset", "power"]), delay_us=st.integers(0, 30_000))
    @counted
    def cut(self, kind, delay_us):
        """A reset or a power cut at a random cycle of whatever is going on."""
        self._cut_now(kind, delay_us)

    @rule(cut_after=st.one_of(st.none(), st.integers(0, 12)), cut_us=st.integers(0, 300_000))
    @counted
    def upload(self, cut_after, cut_us):
        """An upload as the host tools send it (each line after the previous reply), maybe cut
        short by a power loss after some lines or during the save."""
        self.quiesce()
        image = self.image
        lines = [link.load_line(image)] + [d for _, d in link.data_lines(image)]
        new_crc = int.from_bytes(image[-2:], "little")
        self.m.scrc_possible.add(new_crc)
        for i, text in enumerate(lines):
            if cut_after is not None and i == cut_after:
                return self._cut_now("power", cut_us)      # every line so far answered: none in flight
            r = self.ask(text, max_s=2.0)
            if r[-1] != "ok":
                assert r[-1] in ("error:33", "error:46", "error:32"), (text, r)
                self.m.scrc_possible.discard(new_crc) if new_crc != self.m.scrc else None
                return
        for _ in range(40):
            stat = self.status()
            if stat["up"] in ("done", "fail"):
                break
            if cut_after is not None and cut_after >= len(lines):
                return self._cut_now("power", cut_us)
            self.run(0.05)
        assert stat["up"] == "done" and stat["scrc"] == new_crc, stat
        self.m.scrc = new_crc
        self.m.scrc_possible = {new_crc}

    def _settings_at_rest(self) -> dict:
        """Quiesce until the settings are stored (stg not wr); the values in force, by key."""
        for _ in range(40):
            self.quiesce()
            if self.status()["stg"] != "wr":
                break
            self.run(0.05)
        self.quiesce()
        return {k: next(iter(self.m.settings[k])) for k in KEYS}

    @rule(data=st.data(), cut=st.sampled_from([None, None, "between", "commit"]),
          kind=st.sampled_from(["reset", "power"]),
          cut_us=st.builds(lambda a, b: a + b, st.sampled_from(range(0, 450_000, 15_000)), st.integers(0, 14_999)))
    @counted
    def config_commit(self, data, cut, kind, cut_us):
        """`omnigen config KEY=V ...` as the host sends it: `stage` lines, each after its reply,
        then `commit`, maybe cut by a reset or power loss between the stages or at a random cycle
        of the commit: its EEPROM write (one copy of every setting) takes ~300 ms, so a cut up to
        450 ms after it (drawn evenly over that span) lands before, inside or after the write. After a cut, the keys are all
        old or all new."""
        keys = data.draw(st.lists(st.sampled_from(sorted(KEYS)), min_size=1, max_size=len(KEYS), unique=True))
        old = self._settings_at_rest()
        new = {}
        for key in keys:
            lo, hi = fw_range(key)
            new[key] = data.draw(st.sampled_from(sorted({lo, hi, (lo + hi) // 2, DEFAULTS[key]} - {old[key]})))
        cut_between = data.draw(st.integers(0, len(keys) - 1)) if cut == "between" else None
        self.config_commit_values(new, cut, kind, cut_us, cut_between)

    def config_commit_values(self, new: dict, cut, kind: str, cut_us: int, cut_between: int | None = None):
        keys = list(new)
        old = self._settings_at_rest()
        stored_old = {k: set(self.m.possible[k]) for k in KEYS}
        m = self.m
        for i, key in enumerate(keys):
            if i == cut_between:
                return self._cut_now(kind, cut_us)       # the staged values die with the reset
            r = self.ask(f"stage {KEYS[key]} {new[key]}")
            if r[-1] == "error:33":                 # the max speed while a run lasts
                assert key == "drive.max_speed_mm_s", (key, r)
                del new[key]
                continue
            assert r == ["ok"], (key, new[key], r)
            m.staged[key] = new[key]
        staged = dict(m.staged)
        after = {**old, **staged}
        if cut == "commit":
            arrivals = self.send(b"commit\n")
            for key, v in staged.items():        # it may run before the cut: new in force, maybe
                self._set_effects(key, v, arrivals[-1], {v})
            self.m.pending.append(Expect("commit", None, frozenset({"ok", "error:33"}), maybe=True))
            self._cut_now(kind, cut_us)
            got = self._settings_at_rest()
            assert all(got[k] == old[k] for k in KEYS) or got == after, (
                "a commit cut short: neither all old nor all new", kind, cut_us, old, after, got)
            if got == after:
                STATS["commit_cut_new"] = STATS.get("commit_cut_new", 0) + 1
            else:
                STATS["commit_cut_old"] = STATS.get("commit_cut_old", 0) + 1
            return
        # in force from when it runs, which the pulses of the frame around it may or may not show
        # yet: old and new are possible until the next quiesce reads them back
        arrival = max(self.c.cycle, self.wire_free) + len(b"commit\n") * BYTE_CYCLES
        for key, v in staged.items():
            self._set_effects(key, v, arrival, {v})
        r = self.ask("commit")
        if r == ["error:33"]:                        # nothing changes; the staged values stay
            assert "drive.max_speed_mm_s" in staged, (staged, r)
            return
        assert r == ["ok"], r
        m.staged = {}
        for key in KEYS:
            m.possible[key] = stored_old[key] | ({staged[key]} if key in staged else set())

    def _cut_now(self, kind: str, delay_us: int) -> None:
        """A reset or power cut (`kind`) delay_us from now, once the bytes already on the wire
        have arrived."""
        self.c.run_to(self.c.cycle + delay_us * 16)
        self._collect()
        while self.c.state()["rx_pending"]:
            self.c.run_to(self.c.cycle + BYTE_CYCLES)
        self._collect()
        self.wire_free = self.c.cycle
        getattr(self.c, kind)()
        cycle = self.c.cycle
        self._collect()
        self._after_reset(cycle)

    @invariant()
    def persisted(self):
        """The settings in force are ones the model allows (read at every quiesce)."""
        for key in KEYS:
            assert self.m.settings[key], key


EXAMPLES = int(os.environ.get("MODEL_EXAMPLES", "50"))
STEPS = int(os.environ.get("MODEL_STEPS", "15"))


def test_link_model(elf, upload_image):
    LinkMachine.elf = elf
    LinkMachine.image = upload_image
    case = LinkMachine.TestCase
    case.settings = settings(max_examples=EXAMPLES, stateful_step_count=STEPS, deadline=None,
                             derandomize=os.environ.get("MODEL_SEED") is None,
                             suppress_health_check=list(HealthCheck), print_blob=True,
                             report_multiple_bugs=False)
    if os.environ.get("MODEL_SEED") is not None:
        from hypothesis import seed
        seed(int(os.environ["MODEL_SEED"]))(case.runTest)
    print(f"link model: {EXAMPLES} examples of up to {STEPS} steps, contract v2 {FIRMWARE_CONTRACT_V2}")
    STATS.clear()
    case("runTest").runTest()
    print("rules run:", dict(sorted(STATS.items())))


# ---- failures found, kept as explicit cases ----------------------------------------------------------
# Each is a shrunk counterexample: the steps hypothesis reduced a failure to. Those marked "model"
# were mistakes of the model, found against today's firmware and fixed in it; those marked with a
# contract flag fail on today's firmware when that flag is on (what the firmware fixes make pass).
L = {"?": ("ok", b"?"), "stop": ("ok", b"stop"), "run": ("ok", b"run")}


def _d(line: str):
    return ("ok", line.encode())


REGRESSIONS = {
    # model: a drive behind 26 status replies runs ~1.2 s after it arrives (its deadman with it)
    "drive_behind_a_status_backlog": [("few_lines", dict(items=[L["?"]] * 26 + [_d("drive inf 30")], tail=b"",
                                                          delay=0.0005))],
    # model: a line cut by a reset must not join the first line after it
    "reset_mid_reply": [("few_lines", dict(items=[L["?"]] * 6, tail=b"", delay=0.0005)),
                        ("cut", dict(kind="reset", delay_us=996))],
    # model: lost bytes merge lines; a CAN before the sync starts it fresh
    "overrun_then_sync": [("lines", dict(items=[L["?"]] * 9 + [("bad", b"x" * 70)], tail=b"", delay=0.0005))],
    # model: today's kind is the one of the last tick driven (a run stopped before it ticked)
    "crab_run_stop_crab": [("lines", dict(items=[L["?"]] * 7 + [_d("crab 0 0"), L["?"], L["run"], L["stop"],
                                                               _d("crab 2400 30")], tail=b"", delay=0.4))],
    "crab_stop_drive": [("few_lines", dict(items=[_d("crab 0 0"), L["stop"], _d("drive 500 30")], tail=b"",
                                           delay=0.0005))],
    # model: a ramp down from an arc starts at the arc's outer wheel speed
    "arc_then_straight_zero": [("few_lines", dict(items=[_d("drive inf 100")], tail=b"", delay=0.4)),
                               ("few_lines", dict(items=[_d("drive 500 100")], tail=b"", delay=0.1)),
                               ("few_lines", dict(items=[_d("drive inf 0")], tail=b"", delay=0.0005))],
    # gain_range: a gain of 0.5 is accepted today (it doubles the duty cap)
    "gain_half": [("set_on_a_quiet_link_value", dict(key="motor.left_gain", value=8192, delay=0.001))],
    # settle_any_sequence: after a reset the motors start while the servos still swing; model:
    # the reset's settle is the swing to the straight pose the firmware boots with, so a drive
    # on an arc after it is arc to arc (no settle)
    "reset_then_arc": [("cut", dict(kind="reset", delay_us=0)),
                       ("few_lines", dict(items=[_d("drive 500 30")], tail=b"", delay=0.1))],
    # model: a switch's settle is over once the servos reached its targets (here with the motors
    # never on: speed 0); the change of curvature after it is arc to arc (no settle)
    # model: a switch line still queued when a stop came was dropped: its settle, if it ran at
    # all, was owed from before the stop (not from the bound on when a queued line runs)
    "dropped_crab_then_arc": [("stop_byte_behind_queued_lines", dict(gap_us=0, kind="byte", n=0)),
                              ("stop_in_a_paste", dict(after=[], before=[L["?"]] * 5 + [_d("crab 0 0")],
                                                       delay=0.4, tail=b"")),
                              ("drive_then_stop_behind_a_paste", dict(delay=0.0005, n=0, telemetry=0, what=b"?")),
                              ("few_lines", dict(items=[_d("drive 500 30")], tail=b"", delay=0.1))],
    "switch_settled_then_arc": [("few_lines", dict(items=[_d("crab 0 30")], tail=b"", delay=0.4)),
                                ("few_lines", dict(items=[_d("drive 500 0")], tail=b"", delay=0.4)),
                                ("few_lines", dict(items=[_d("drive inf 100")], tail=b"", delay=0.4))],
    # model: `crab 0 0` answered, then a stop before the next tick: the crab never reached the
    # servos, so the arc after it is arc to arc (no settle); as one burst, and line by line
    "crab_answered_stop_before_its_tick": [
        ("few_lines", dict(items=[_d("drive inf 100")], tail=b"", delay=0.4)),
        ("few_lines", dict(items=[_d("crab 0 0")], tail=b"", delay=0.002)),
        ("few_lines", dict(items=[L["stop"]], tail=b"", delay=0.002)),
        ("few_lines", dict(items=[_d("drive 500 30")], tail=b"", delay=0.4))],
    "crab_stop_arc_in_one_burst": [
        ("few_lines", dict(items=[_d("drive inf 100")], tail=b"", delay=0.4)),
        ("few_lines", dict(items=[_d("crab 0 0"), L["stop"], _d("drive 500 30")], tail=b"", delay=0.4))],
    # a switch on its own, the motors on after it: the pulses show when it reached the servos
    # (a firmware that let the motors run through the swing fails here)
    "arc_to_crab_on_a_quiet_link": [("few_lines", dict(items=[_d("drive inf 100")], tail=b"", delay=0.4)),
                                    ("few_lines", dict(items=[_d("crab 2400 100")], tail=b"", delay=0.4)),
                                    ("few_lines", dict(items=[_d("drive -1000 100")], tail=b"", delay=0.4))],
    # one `omnigen config` of every key, cut between its stages, right after its commit arrived,
    # and inside the commit's EEPROM write: all old or all new each time
    "commit_cut_between_stages": [("config_commit_values", dict(
        new={"motor.left_gain": 13000, "drive.max_speed_mm_s": 60, "drive.drive_timeout_ms": 20},
        cut="between", kind="reset", cut_us=500, cut_between=2))],
    "commit_cut_at_once": [("config_commit_values", dict(
        new={"motor.right_gain": 19000, "drive.drive_timeout_ms": 300}, cut="commit", kind="power", cut_us=0))],
    "commit_cut_in_its_write": [
        ("config_commit_values", dict(new={"motor.left_gain": 13000, "motor.right_gain": 19000,
                                           "drive.max_speed_mm_s": 60}, cut="commit", kind="reset",
                                      cut_us=120_000)),
        ("config_commit_values", dict(new={"motor.left_gain": 16384, "drive.drive_timeout_ms": 1000},
                                      cut="commit", kind="power", cut_us=420_000)),
        ("config_commit_values", dict(new={"drive.max_speed_mm_s": 90, "drive.drive_timeout_ms": 300},
                                      cut=None, kind="reset", cut_us=0))],
    # model: a commit while a drive runs: the frame around it was driven at the old gain, so old
    # and new are possible until read back (it had taken the new gain as certain at the reply)
    "commit_while_driving": [
        ("few_lines", dict(items=[_d("drive inf 30")], tail=b"", delay=0.0005)),
        ("set_on_a_quiet_link_value", dict(key="drive.drive_timeout_ms", value=19, delay=0.001)),
        ("config_commit_values", dict(new={"drive.drive_timeout_ms": 20, "drive.max_speed_mm_s": 1,
                                           "motor.left_gain": 20480}, cut=None, kind="reset", cut_us=0)),
        ("stop_line_on_a_quiet_link", dict())],
    # model: a `drive` that the max speed in force may refuse does not end the run before it: its
    # deadman is not certain (the run went on, rightly, past the drive's would-be deadman)
    "refusable_drive_after_a_run": [
        ("config_commit_values", dict(new={"drive.drive_timeout_ms": 20}, cut=None, kind="reset", cut_us=0)),
        ("set_while_driving", dict(crab=False, key="drive.max_speed_mm_s")),
        ("lines", dict(items=[L["?"]] * 6 + [L["run"], _d("telemetry 20"), ("ok", b"version"), _d("drive inf 30")],
                       tail=b"drive in", delay=0.0005)),
        ("stop_line_on_a_quiet_link", dict())],
    # model: likewise its speed bound: the run before a maybe-refused `drive inf 30` goes on faster
    "refusable_drive_speed_after_a_run": [
        ("set_while_driving", dict(crab=False, key="drive.max_speed_mm_s")),
        ("few_lines", dict(items=[L["run"], _d("drive inf 30")], tail=b"", delay=0.0005)),
        ("set_while_driving", dict(crab=False, key="drive.max_speed_mm_s"))],
    # stop_line_anywhere: `stop` behind 2 `?` with telemetry every tick acts after ~11 ms
    "stop_behind_two_status": [("drive_then_stop_behind_a_paste", dict(n=2, what=b"?", telemetry=20, delay=0.02))],
    # live_settings: a deadman lowered to 20 ms leaves a running drive on for its old 1 s
    "deadman_lowered_while_driving": [("set_while_driving", dict(key="drive.drive_timeout_ms", crab=False))],
    "max_speed_lowered_while_driving": [("set_while_driving", dict(key="drive.max_speed_mm_s", crab=False))],
}


@pytest.mark.parametrize("name", sorted(REGRESSIONS))
def test_link_model_regression(elf, upload_image, name):
    LinkMachine.elf = elf
    LinkMachine.image = upload_image
    machine = LinkMachine()
    try:
        for rule_name, kwargs in REGRESSIONS[name]:
            getattr(machine, rule_name)(**kwargs)
            machine.persisted()
    finally:
        machine.teardown()
