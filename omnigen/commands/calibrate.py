"""`omnigen calibrate servos|motors|gyro`: guided calibration over the serial link (docs/bringup.md).

    omnigen calibrate servos --port P [--robot FILE]              a terminal UI: jog each trim, save
    omnigen calibrate servos --port P --set FL=+3.5 [--set ...]   the same, for scripts
    omnigen calibrate motors --port P --free-mm F [run options]   three runs, measured with a tape
    omnigen calibrate motors --port P --run straight|left|right --free-mm F    one run, for scripts
    omnigen calibrate motors --port P --measured-mm S,L,R [--commanded-mm S,L,R]   gains from measures
    omnigen calibrate gyro --port P [--bias-only] [--angle-deg A] [--yes]   bias at rest; scale from a turn by hand
    omnigen calibrate gyro --port P --turn --free-mm F [--turn-deg A] [--yes]   scale from two commanded circles

The servos hold straight ahead (`drive inf 0`, then idle) while a trim moves its pulse at once.
The motor runs refuse to start unless each fits the free distance stated (`--free-mm`); any
exit during a run stops the robot. The maths: omnigen.model.calibration.
"""
from __future__ import annotations

import argparse
import contextlib
import curses
import math
import sys
import time
from dataclasses import dataclass

from ..twin import settings
from ..model.chassis import MODULE_NAMES, MODULES
from ..errors import ParamError, UserError
from ..generator_defaults import FULL_TURN_DEG, TURN_MAX_DEG, TURN_MIN_DEG
from ..link.session import Hangup, LinkError, hangup_raises, run_stopping, safe_stop
from ..progress import bar as progress_bar
from ..target import TICK_HZ
from ..link.bringup import Robot, apply, change_lines, hold_straight
from ..model import gyro_turn
from .args import add_port_args, connect, finite_float, needs_a_terminal, print_json, robot_file

TRIM_STEP_US = 0.5           # one servo tick: the smallest step the pulse shows
TRIM_BIG_STEP_US = 5.0
POLL_S = 0.5                 # the servo UI's status refresh
SETTLE_S = 0.6               # the servos swing to a run's steering before it moves
RUNS = ("straight", "left", "right")
GYRO_STILL_S = 2.0           # the rate watched at rest: ~100 reads at the 50 Hz tick
GYRO_STILL_MAX_S = 60.0
GYRO_STILL_SD_DEG_S = 0.5    # an MPU-6050 at rest spreads ~0.03 °/s (sd); a hand on the robot far more
GYRO_TURN_DEG = 360.0        # a full turn back to a floor mark: the easiest angle to make exact
GYRO_ANGLE_MIN_DEG = 90.0    # a hand's 1° on a quarter turn is 1.1 %: any less says little of the scale
GYRO_ANGLE_MAX_DEG = 1080.0  # three turns; the heading's 32 bits hold ±1,280° at the 250 °/s range
GYRO_REST_DEG_S = 2.0        # after the turn: slower than this is at rest (a hand lets go at ~0)
GYRO_POLL_S = 0.02
STATUS_LINE_CHARS = 160      # a status line's length, about: its time on the wire


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="guided calibration: servo trims (a terminal UI), motor gains "
                                         "(runs measured with a tape), the gyro (its bias, a turn by hand)")
    what = p.add_subparsers(dest="what", metavar="servos|motors|gyro", parser_class=type(p))
    what.required = True

    s = what.add_parser("servos", help="jog each module's trim while every wheel holds straight ahead")
    add_port_args(s)
    s.add_argument("--set", action="append", default=[], metavar="MODULE=TRIM",
                   help="set a trim without the UI, e.g. FL=+3.5 (µs; repeat for more modules)")
    s.add_argument("--measured-deg", action="append", default=[], metavar="MODULE=DEG",
                   help="without the UI: how far the wheel points off straight ahead while the robot holds it "
                        "straight, measured (degrees, + to the left, e.g. FL=+3.0); the trim that cancels it is "
                        "set, to the firmware's 1/512 µs (repeat for more modules)")
    s.set_defaults(func=cmd_servos)

    m = what.add_parser("motors", help="the motor gains from a straight run and a left and a right circle")
    add_port_args(m)
    m.add_argument("--free-mm", type=finite_float, metavar="F",
                   help="the floor is clear for F mm beyond the robot's outline, ahead, behind and to both "
                        "sides: a run that needs more is refused before anything moves (required to drive)")
    m.add_argument("--speed-mm-s", type=finite_float, default=None, metavar="V",
                   help="the runs' speed (default: 100 mm/s, at most the robot's drive.max_speed_mm_s)")
    m.add_argument("--distance-mm", type=finite_float, default=1000.0, metavar="D",
                   help="the straight run's commanded distance (default 1000 mm)")
    m.add_argument("--radius-mm", type=finite_float, default=None, metavar="R",
                   help="the circles' radius (default: 500 mm, at least 1.5 x the robot's radius_min)")
    m.add_argument("--turn-deg", type=finite_float, default=FULL_TURN_DEG, metavar="DEG",
                   help=f"how far each circle turns: 360 (the default: measure the gap at the start) or "
                        f"{TURN_MIN_DEG:g}..{TURN_MAX_DEG:g} (measure the chord)")
    m.add_argument("--run", choices=RUNS, metavar="RUN",
                   help="drive this one run (straight, left or right), print its commanded distance, and quit; "
                        f"the wheels steer {SETTLE_S:g} s before it rolls: measure a circle from where A is then")
    m.add_argument("--measured-mm", metavar="S,L,R",
                   help="no run: the gains from these measures of the straight, the left and the right run "
                        "(mm, as the prompts ask them: the straight distance; each circle's gap, or chord when "
                        "--turn-deg is not 360), set at once")
    m.add_argument("--commanded-mm", metavar="S,L,R",
                   help="with --measured-mm: the runs' commanded distances as `--run` printed them "
                        "(default: the plan's for these options)")
    m.add_argument("--max-run-s", type=finite_float, default=None, metavar="S",
                   help="wall-clock limit of one run: past it the robot is stopped and the run refused (a robot "
                        f"whose status tick does not advance); default: twice the run's planned time plus "
                        f"{RUN_MARGIN_S:g} s")
    m.add_argument("--yes", action="store_true", help="set the gains without asking (default: ask)")
    m.add_argument("--json", action="store_true", help="print the result as JSON (with --run or --measured-mm)")
    m.set_defaults(func=cmd_motors)

    g = what.add_parser("gyro", help="the gyro (with [imu]): its bias at rest, and its scale from a turn by hand "
                                     "by a measured angle, or (--turn, with [encoders]) from two commanded circles "
                                     "measured by the wheel encoders (sets imu.gyro_scale_ppm)")
    add_port_args(g)
    g.add_argument("--still-s", type=finite_float, default=GYRO_STILL_S, metavar="S",
                   help=f"how long the robot is watched at rest for the rate's spread (default {GYRO_STILL_S:g} s)")
    g.add_argument("--bias-only", action="store_true", help="report the bias at rest and quit (no turn, nothing set)")
    g.add_argument("--angle-deg", type=finite_float, default=None, metavar="A",
                   help="the angle the robot is turned by hand, counter-clockwise seen from above positive "
                        f"(default: asked after the turn, {GYRO_TURN_DEG:g} offered); "
                        f"{GYRO_ANGLE_MIN_DEG:g}..{GYRO_ANGLE_MAX_DEG:g} degrees either way")
    g.add_argument("--turn", action="store_true",
                   help="the scale from a commanded turn instead of one by hand: the robot drives a circle to the "
                        "left and one to the right, measured by its wheel encoders (needs [encoders] and --free-mm)")
    g.add_argument("--turn-deg", type=finite_float, default=None, metavar="A",
                   help=f"with --turn: how far each circle turns (default {gyro_turn.TURN_DEG:g}; "
                        f"{gyro_turn.TURN_MIN_DEG:g}..{gyro_turn.TURN_MAX_DEG:g})")
    g.add_argument("--radius-mm", type=finite_float, default=None, metavar="R",
                   help="with --turn: the circles' radius (default: the robot's radius_min, rounded up)")
    g.add_argument("--speed-mm-s", type=finite_float, default=None, metavar="V",
                   help="with --turn: the circles' speed (default: 100 mm/s, at most the robot's "
                        "drive.max_speed_mm_s)")
    g.add_argument("--free-mm", type=finite_float, default=None, metavar="F",
                   help="with --turn: the floor is clear for F mm beyond the robot's outline all round: circles that "
                        "need more are refused before anything moves (required with --turn)")
    g.add_argument("--yes", action="store_true", help="set imu.gyro_scale_ppm without asking (default: ask; with "
                                                      "--turn also drive without asking)")
    g.set_defaults(func=cmd_gyro)
    for leaf in (s, m, g):     # `omnigen calibrate servos ... --debug` as for every other command
        leaf.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                          help="show a traceback on errors (default: off)")


# ---- servos --------------------------------------------------------------------------------------------
@dataclass
class Trims:
    """The trims in force (firmware units) and what they make of the straight-ahead pulses."""
    rb: object
    table: object
    q8: dict                 # module -> trim, 1/256 tick
    reversed: dict           # module -> bool (the robot's setting)

    def spec(self, m: str):
        return self.rb.spec(f"modules.{m}.trim_us")

    def pulse_us(self, m: str) -> float:
        from ..twin import kin
        from ..plan import tables
        mods = kin.kin_modules(self.table, dict(self.q8), dict(self.reversed))
        ocr, _ = kin.kin_lookup(self.table, [0], mods)
        return (int(ocr[MODULES.index(m), 0]) + 1) * tables.TICK_US

    def us(self, m: str) -> float:
        return self.spec(m).setting.from_fw(self.q8[m])

    def trim_for_measured_us(self, m: str, off_deg: float) -> float:
        """The trim that turns the wheel back by `off_deg`. The wheel sits at the output pulse,
        whole PWM ticks; the angle measured therefore holds the output's rounding of the
        straight-ahead pulse the trim means (exact to 1/256 tick), which is taken out, so that
        the trim set is the horn's offset itself, finer than a tick."""
        from ..model import kinematics
        robot = self.rb.robot
        i = MODULES.index(m)
        sign = -1.0 if self.reversed[m] else 1.0
        straight_deg = float(kinematics.inverse(robot.geometry, [0.0]).servo_deg[i, 0])
        meant_us = robot.servo.center_pulse_us + sign * straight_deg * robot.servo.us_per_deg + self.us(m)
        return self.us(m) - sign * off_deg * robot.servo.us_per_deg + (self.pulse_us(m) - meant_us)

    def set(self, m: str, q8: int) -> None:
        sp = self.spec(m)
        q8 = min(max(q8, sp.lo), sp.hi)
        if q8 != self.q8[m]:
            self.rb.link.set_setting(sp, q8)
            self.q8[m] = q8


def read_trims(rb, table) -> Trims:
    return Trims(rb, table, {m: rb.get(f"modules.{m}.trim_us") for m in MODULES},
                 {m: bool(rb.get(f"modules.{m}.reversed")) for m in MODULES})


def fmt_trim(us: float) -> str:
    return f"{us:+.1f} µs" if abs(us * 2 - round(us * 2)) < 1e-9 else f"{us:+.3f} µs"


def _module_values(option: str, texts, what: str, example: str) -> list[tuple[str, str, str]]:
    """(module, value text, the argument) of MODULE=VALUE arguments, each module once."""
    out, seen = [], set()
    for text in texts:
        m, eq, value = text.partition("=")
        m = m.strip().upper()
        if not eq or m not in MODULES:
            raise UserError(f"{option}: not MODULE={what} (got {text!r}; expected e.g. {example}, a module of "
                            f"{', '.join(MODULES)} and {'a trim in µs' if what == 'TRIM' else 'an angle in degrees'})")
        if m in seen:
            raise UserError(f"{option}: {m} given twice (got {text!r}; expected each module once)")
        seen.add(m)
        out.append((m, value, text))
    return out


def parse_measured(texts) -> list[tuple[str, float]]:
    out = []
    for m, value, text in _module_values("--measured-deg", texts, "DEG", "FL=+3.0"):
        try:
            deg = float(value)
        except ValueError:
            deg = math.nan
        if not math.isfinite(deg) or abs(deg) > 45.0:
            raise UserError(f"--measured-deg {text}: not an angle off straight ahead (got {value!r}; expected "
                            "degrees within ±45)")
        out.append((m, deg))
    return out


def parse_set(texts, rb) -> list[tuple[str, settings.Spec, int]]:
    out = []
    for m, value, text in _module_values("--set", texts, "TRIM", "FL=+3.5"):
        spec = rb.spec(f"modules.{m}.trim_us")
        try:
            out.append((m, spec, settings.parse_value(spec, value)))
        except UserError as e:
            raise UserError(f"--set {text}: {e}") from None
    return out


def measured_changes(rb, trims: Trims, measured, texts) -> list[tuple[str, settings.Spec, int]]:
    """The trims that cancel the measured angles, each checked against the firmware's range;
    a refusal names the --measured-deg argument as typed and the trim it would need."""
    out = []
    for (m, deg), text in zip(measured, texts):
        spec = rb.spec(f"modules.{m}.trim_us")
        need_us = trims.trim_for_measured_us(m, deg)
        value = spec.setting.to_fw(need_us)
        if not spec.lo <= value <= spec.hi:
            raise UserError(f"--measured-deg {text}: cancelling {deg:+g}° needs a trim of {fmt_trim(need_us)} "
                            f"(now {fmt_trim(trims.us(m))}), outside what the firmware accepts (expected "
                            f"{settings.describe_range(spec)}: re-seat the servo horn one spline nearer "
                            "straight ahead, then measure again)")
        out.append((m, spec, value))
    return out


def cmd_servos(args) -> int:
    robot, path = robot_file(args)
    if args.set and args.measured_deg:
        raise UserError(f"--measured-deg: not with --set (got --set {args.set[0]}; expected one of the two)")
    if args.set:        # checked before the port opens: a bad value sends nothing
        parse_set(args.set, Robot(None, robot, path, settings.specs(robot)))
    measured = parse_measured(args.measured_deg)
    if not (measured or args.set):      # the jog screen: curses on a terminal, checked before the port opens
        needs_a_terminal("calibrate servos", "for scripts use --set MODULE=TRIM or --measured-deg MODULE=DEG")
    from ..plan.compiled import compiled
    table = compiled(robot).table
    with connect(args, robot, path) as rb:
        if measured:
            hold_straight(rb.link)
            trims = read_trims(rb, table)
            changes = measured_changes(rb, trims, measured, args.measured_deg)
        elif args.set:
            changes = parse_set(args.set, rb)
        if measured or args.set:
            trims = read_trims(rb, table)
            before = {m: trims.pulse_us(m) for m, _, _ in changes}
            old = dict(trims.q8)
            done = apply(rb, [(spec, v) for _, spec, v in changes])
            for m, _, v in changes:
                trims.q8[m] = v
            for (m, spec, v), (_, o, _) in zip(changes, done):
                was = spec.setting.from_fw(old[m])
                print(f"{m}  trim {fmt_trim(was)} -> {fmt_trim(spec.setting.from_fw(v))}, straight-ahead pulse "
                      f"{before[m]:.1f} -> {trims.pulse_us(m):.1f} µs" + ("  (unchanged)" if o == v else ""))
            if any(o != v for _, o, v in done):
                print("stored in the robot's EEPROM (stg=ee)")
            return 0
        hold_straight(rb.link)
        trims = read_trims(rb, table)
        ui = ServoUI(rb, trims)
        try:
            with hangup_raises():
                code = curses.wrapper(ui.run)
        except (KeyboardInterrupt, Hangup) as e:
            ui.restore()
            print("interrupted: trims restored to " + ui.summary(ui.saved))
            return e.status if isinstance(e, Hangup) else 130
        except curses.error as e:       # the terminal failed under it: the trims as they were, motors off
            ui.restore()
            raise UserError(f"calibrate servos: the terminal failed (got {e}; expected a terminal of at least 12 "
                            "lines): trims restored to " + ui.summary(ui.saved)) from None
        print(ui.outcome)
        return code


class ServoUI:
    """The curses screen of `calibrate servos`: a table of modules, the selected one jogged."""

    def __init__(self, rb, trims: Trims):
        self.rb, self.trims = rb, trims
        self.start = dict(trims.q8)
        self.saved = dict(trims.q8)
        self.sel = 0
        self.msg = "every wheel holds straight ahead: jog a trim until its wheel points straight ahead"
        self.st = rb.link.status()
        self.outcome = ""

    def summary(self, q8: dict) -> str:
        return ", ".join(f"{m} {fmt_trim(self.trims.spec(m).setting.from_fw(q8[m]))}" for m in MODULES)

    def restore(self) -> None:
        for m in MODULES:
            self.trims.set(m, self.saved[m])
        self.rb.link.wait_settings_stored()

    def save(self) -> None:
        st = self.rb.link.wait_settings_stored()
        self.saved = dict(self.trims.q8)
        self.st = st
        self.msg = f"saved: {self.summary(self.saved)} (stored in EEPROM, stg={st['stg']})"

    def draw(self, scr) -> None:
        scr.erase()
        v = self.rb.link.version
        head = f"omnigen calibrate servos: {v['robot']} on {self.rb.link.port_name}"
        scr.addstr(0, 0, head[:curses.COLS - 1])
        scr.addstr(1, 0, f"mode {self.st['mode']}, settings stg={self.st['stg']}"[:curses.COLS - 1])
        scr.addstr(3, 0, "   module        trim         straight-ahead pulse")
        for i, m in enumerate(MODULES):
            mark = ">" if i == self.sel else " "
            changed = "*" if self.trims.q8[m] != self.saved[m] else " "
            line = (f" {mark} {m} {MODULE_NAMES[m]:<11} {fmt_trim(self.trims.us(m)):>10}{changed}  "
                    f"{self.trims.pulse_us(m):7.1f} µs")
            scr.addstr(4 + i, 0, line[:curses.COLS - 1], curses.A_REVERSE if i == self.sel else curses.A_NORMAL)
        keys = ("up/down or 1-4: module   left/right: trim -/+0.5 µs   PgDn/PgUp: -/+5 µs   "
                "0: trim 0   s: save   q: quit")
        scr.addstr(9, 0, keys[:curses.COLS - 1])
        scr.addstr(11, 0, self.msg[:curses.COLS - 1])
        scr.refresh()

    def ask(self, scr, question: str, keys: str) -> str:
        self.msg = question
        self.draw(scr)
        scr.timeout(-1)
        while True:
            ch = scr.getch()
            if ch >= 0 and chr(ch).lower() in keys:
                scr.timeout(int(POLL_S * 1000))
                return chr(ch).lower()

    def jog(self, m: str, delta_us: float) -> None:
        from ..plan import tables
        sp = self.trims.spec(m)
        want = self.trims.q8[m] + tables.trim_q8(delta_us)
        self.trims.set(m, want)
        if want != self.trims.q8[m]:
            self.msg = (f"{m} is at the trim limit {describe(sp)}: the horn is further off; move it one "
                        "spline on the servo and start again")
        else:
            self.msg = f"{m} trim {fmt_trim(self.trims.us(m))}: straight-ahead pulse {self.trims.pulse_us(m):.1f} µs"

    def run(self, scr) -> int:
        curses.curs_set(0)
        scr.keypad(True)
        scr.timeout(int(POLL_S * 1000))
        last = time.monotonic()
        while True:
            self.draw(scr)
            ch = scr.getch()
            if time.monotonic() - last >= POLL_S:
                self.st = self.rb.link.status()
                last = time.monotonic()
            if ch < 0:
                continue
            m = MODULES[self.sel]
            if ch in (curses.KEY_UP, ord("k")):
                self.sel = (self.sel - 1) % len(MODULES)
            elif ch in (curses.KEY_DOWN, ord("j")):
                self.sel = (self.sel + 1) % len(MODULES)
            elif ord("1") <= ch <= ord("4"):
                self.sel = ch - ord("1")
            elif ch in (curses.KEY_LEFT, ord("-")):
                self.jog(m, -TRIM_STEP_US)
            elif ch in (curses.KEY_RIGHT, ord("+")):
                self.jog(m, TRIM_STEP_US)
            elif ch == curses.KEY_NPAGE:
                self.jog(m, -TRIM_BIG_STEP_US)
            elif ch == curses.KEY_PPAGE:
                self.jog(m, TRIM_BIG_STEP_US)
            elif ch == ord("0"):
                self.trims.set(m, 0)
                self.msg = f"{m} trim 0"
            elif ch == ord("s"):
                self.save()
            elif ch in (ord("q"), 27):
                if self.trims.q8 != self.saved:
                    answer = self.ask(scr, "unsaved trims: save them? y: save, n: restore "
                                      f"{self.summary(self.saved)}, c: go on", "ync")
                    if answer == "c":
                        self.msg = "go on"
                        continue
                    if answer == "y":
                        self.save()
                    else:
                        self.restore()
                        self.outcome = f"not saved: trims restored to {self.summary(self.saved)}"
                        return 0
                self.outcome = (f"trims {self.summary(self.saved)} (stored in EEPROM)" if self.saved != self.start
                                else f"trims unchanged: {self.summary(self.saved)}")
                return 0


def describe(spec) -> str:
    return settings.describe_range(spec)


# ---- motors ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlannedRun:
    name: str                # straight, left, right
    radius_mm: float         # inf straight
    speed_mm_s: int
    drive_ticks: int
    commanded_mm: float      # the plan's
    space_mm: float          # the room it needs beyond the outline

    @property
    def drive_word(self) -> str:
        return "inf" if math.isinf(self.radius_mm) else str(int(self.radius_mm))

    def line(self, speed: int | None = None) -> str:
        return f"drive {self.drive_word} {self.speed_mm_s if speed is None else speed}"


@dataclass
class MotorSetup:
    rb: object
    table: object
    speed_mm_s: int
    radius_mm: int
    turn_deg: float
    accel_mm_s2: int
    timeout_ms: int
    runs: dict               # name -> PlannedRun

    @property
    def refresh_s(self) -> float:
        return min(0.25, self.timeout_ms / 1000 / 4)


def _three(text: str, option: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        vals = tuple(float(p) for p in parts)
        if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
            raise ValueError
    except ValueError:
        raise UserError(f"{option}: not three numbers (got {text!r}; expected S,L,R in mm: the straight, the left "
                        "and the right run, e.g. 1012,15,-12)") from None
    return vals


def _check_options(args) -> None:
    if args.turn_deg != FULL_TURN_DEG and not (
            TURN_MIN_DEG <= args.turn_deg <= TURN_MAX_DEG):
        raise UserError(f"--turn-deg: out of range (got {args.turn_deg:g}; expected 360, or "
                        f"{TURN_MIN_DEG:g}..{TURN_MAX_DEG:g} for a chord)")
    if not args.distance_mm >= 100:
        raise UserError(f"--distance-mm: too short (got {args.distance_mm:g}; expected at least 100 mm)")
    if args.speed_mm_s is not None and not args.speed_mm_s >= 10:
        raise UserError(f"--speed-mm-s: too slow (got {args.speed_mm_s:g}; expected at least 10 mm/s)")
    if args.free_mm is not None and not args.free_mm > 0:
        raise UserError(f"--free-mm: not positive (got {args.free_mm:g}; expected the clear distance in mm)")
    if args.commanded_mm and not args.measured_mm:
        raise UserError("--commanded-mm: only with --measured-mm (got it alone)")
    if args.measured_mm and args.run:
        raise UserError("--measured-mm: not with --run (got both; expected --run to drive, --measured-mm to compute)")
    if not args.measured_mm and args.free_mm is None:
        raise UserError("--free-mm: required to drive (got nothing; expected the clear distance around the robot "
                        "in mm, e.g. --free-mm 1500)")


def plan_runs(rb, table, args) -> MotorSetup:
    """The three runs for these options and the robot's settings, checked against its limits
    and (when driving) the free distance stated — before anything moves."""
    from ..gen import board
    from ..model import calibration
    robot = rb.robot
    max_speed, accel, timeout_ms, speed = _drive_limits(rb, args, "runs")
    rmin = table.radius_min_mm
    radius = args.radius_mm if args.radius_mm is not None else max(500.0, math.ceil(1.5 * rmin))
    radius = steerable_radius_mm(table, radius)
    step, a = calibration.step_q16(speed), calibration.accel_q16(accel)
    wheel_max = board.max_wheel_step_q16(robot)
    runs = {}
    for name, r in (("straight", math.inf), ("left", radius), ("right", -radius)):
        k = calibration.kappa_q32(r)
        if not calibration.wheel_ok(table, wheel_max, k, speed):
            raise UserError(f"--speed-mm-s: the outer wheels would exceed motor.max_wheel_speed_mm_s on the "
                            f"{radius} mm circle (got {speed}; expected a slower speed or a larger --radius-mm)")
        want = args.distance_mm if name == "straight" else radius * math.radians(args.turn_deg)
        check_run_time(name, want, speed, "--distance-mm" if name == "straight" else "--radius-mm")
        n = calibration.plan_ticks(step, a, want)
        mm = calibration.commanded_mm(calibration.run_speeds(step, a, n))
        runs[name] = PlannedRun(name, r, speed, n, mm, calibration.space_needed_mm(robot, r, mm))
    return MotorSetup(rb, table, speed, radius, args.turn_deg, accel, timeout_ms, runs)


def check_room(setup: MotorSetup, free_mm: float, names) -> None:
    from ..model import calibration
    for name in names:
        run = setup.runs[name]
        if run.space_mm > free_mm:
            raise UserError(f"--free-mm: the {name} run needs {math.ceil(run.space_mm)} mm of clear floor beyond the "
                            f"robot's outline (got {free_mm:g}; expected more room, or a shorter --distance-mm / "
                            f"smaller --radius-mm / --turn-deg; it allows {calibration.RUN_MARGIN:g} x the "
                            "commanded distance for gains that far off): nothing moved")


@dataclass(frozen=True)
class DrivenRun:
    planned: PlannedRun
    commanded_mm: float      # reconstructed from the firmware's ramp and the status samples
    spread_mm: float         # 0 when the samples pin the ticks down
    drive_ticks: int
    kappa_q32: int


RUN_MARGIN_S = 10.0          # --max-run-s default: 2 x the planned run + this (settle, ramps, the link)


def run_limit_s(run: PlannedRun, max_run_s: float | None = None) -> float:
    """The wall-clock limit of one run (--max-run-s, else twice its planned time plus a margin)."""
    from ..model import calibration
    if max_run_s is not None:
        if not (math.isfinite(max_run_s) and max_run_s > 0):
            raise UserError(f"--max-run-s: not positive (got {max_run_s:g}; expected seconds, e.g. 60)")
        return max_run_s
    return 2 * (SETTLE_S + run.drive_ticks / calibration.TICK_HZ) + RUN_MARGIN_S


def drive_run(setup: MotorSetup, run: PlannedRun, progress=None, steered=None,
              max_run_s: float | None = None, stopped=None) -> DrivenRun:
    """Drive one run: pre-steer, `drive R V` refreshed inside the deadman, `drive R 0` after the
    planned ticks, the status polled all along; the commanded distance from those samples. The
    robot is stopped on any way out. `steered()` is called once the wheels have steered, before
    anything rolls (the servos hold meanwhile): the person marks the start there, since
    steering an offset module slides the chassis sideways (10 mm at R = 500 mm for the paper
    robot), and a circle ends with the wheels as steered, so the slide is in neither mark.
    `stopped()` is called once the robot is at rest again, its wheels still as steered."""
    from ..model import calibration
    link = setup.rb.link
    clock = link.clock                       # the robot's time: settle, refreshes, the stop
    step, a = calibration.step_q16(run.speed_mm_s), calibration.accel_q16(setup.accel_mm_s2)
    speeds = calibration.run_speeds(step, a, run.drive_ticks)
    ramp_v = [calibration.status_v(s) for s in speeds]
    limit_s = run_limit_s(run, max_run_s)
    give_up = time.monotonic() + limit_s

    def in_time() -> None:
        if time.monotonic() > give_up:
            raise LinkError(f"the {run.name} run: not done after {limit_s:g} s of wall-clock time (the robot's "
                            "status tick or speed did not move as planned): stopped; check the robot, or raise "
                            "--max-run-s")
    try:
        hold_straight(link)
        link.command(run.line(0))           # the servos swing to the run's steering first
        clock.sleep(SETTLE_S)
        if steered:
            steered()
        st = link.status()
        kappa = st["k"]
        samples = [(st["t"], st["v"])]
        link.command(run.line())
        sent = clock.monotonic()
        st = link.status()
        samples.append((st["t"], st["v"]))
        start_window = range(samples[0][0] + 1, st["t"] + 2)
        t_start = st["t"] + 1                # refined from the first sample on the ramp
        last_refresh = sent
        while True:
            in_time()
            now = clock.monotonic()
            if now - last_refresh >= setup.refresh_s:
                link.command(run.line())
                last_refresh = now
            st = link.status()
            t_now, host_now = st["t"], clock.monotonic()
            samples.append((t_now, st["v"]))
            _check_moving(st, run)
            if 0 < st["v"] < ramp_v[min(len(ramp_v) - 1, run.drive_ticks - 1)] and st["v"] in ramp_v[:run.drive_ticks]:
                t_start = t_now - ramp_v.index(st["v"])
            if progress:
                progress(min(1.0, max(0.0, (t_now - t_start) / max(1, run.drive_ticks))))
            # the status line left the robot STATUS_LINE_CHARS before its end arrived here, its
            # tick half a tick before that on average: `drive R 0` should arrive mid-way
            # between the planned last tick and the one after
            lag = STATUS_LINE_CHARS * 10 / link.baud * calibration.TICK_HZ + 0.5
            wait_ticks = t_start + run.drive_ticks - 1 - t_now - lag
            if wait_ticks <= 5:
                clock.sleep(max(0.0, wait_ticks / calibration.TICK_HZ - (clock.monotonic() - host_now)))
                break
        samples_before = samples[-1][0]
        link.command(run.line(0))
        st = link.status()
        samples.append((st["t"], st["v"]))
        stop_window = range(samples_before + 1, st["t"] + 2)
        while st["v"] != 0:
            in_time()
            st = link.status()
            samples.append((st["t"], st["v"]))
            _check_moving(st, run, stopping=True)
        for _ in range(2):
            st = link.status()
            samples.append((st["t"], st["v"]))
        if stopped:
            stopped()
    finally:
        safe_stop(link)
    found = calibration.reconstruct(samples, step, a, start_window, stop_window)
    if not found:
        raise LinkError(f"the {run.name} run: its status samples fit no run of the firmware's ramp at "
                        f"drive.accel_mm_s2 = {setup.accel_mm_s2} (was a setting changed during it? run it again)")
    mm = [f.commanded_mm for f in found]
    mid = (min(mm) + max(mm)) / 2
    return DrivenRun(run, mid, (max(mm) - min(mm)) / 2, found[0].drive_ticks, kappa)


def _check_moving(st: dict, run: PlannedRun, stopping: bool = False) -> None:
    if st["obst"]:
        raise LinkError(f"the {run.name} run: an obstacle in front of an IR sensor stopped it (clear the way and "
                        "run it again)")
    if st["mode"] == "lowbat":
        raise LinkError(f"the {run.name} run: the battery is low (mode lowbat): charge it and run it again")
    if st["mode"] != "drive" and not stopping:
        raise LinkError(f"the {run.name} run: the robot left drive mode (mode {st['mode']}: the deadman, "
                        "drive.drive_timeout_ms, ran out between refreshes; run it again)")


def solve_gains(setup: MotorSetup, measured, commanded, source: str) -> tuple[calibration.Solution, dict]:
    """The side factors and the new gains (by setting key, firmware units) from the three
    measures (as the prompts ask them) and commanded distances; `source` names the measures in
    errors (--measured-mm, or the answers)."""
    from ..model import calibration
    r = setup.radius_mm
    arcs = [measured[0]]
    for name, radius, m in (("left", r, measured[1]), ("right", -r, measured[2])):
        try:
            arcs.append(calibration.arc_mm(radius, m, setup.turn_deg))
        except ParamError as e:
            raise e.renamed({"measured_mm": f"{source} ({name} circle)"}) from None
    f = [m / c for m, c in zip(arcs, commanded)]
    weights = [calibration.side_weights(setup.rb.robot, setup.table, calibration.kappa_q32(run.radius_mm))
               for run in setup.runs.values()]
    try:
        sol = calibration.solve(*f, *weights)
    except ParamError as e:
        raise e.renamed({"measured_mm": source, "radius_mm": "--radius-mm"}) from None
    gains = {}
    for side, e in (("left", sol.e_left), ("right", sol.e_right)):
        spec = setup.rb.spec(f"motor.{side}_gain")
        old = setup.rb.get(spec.setting.key)
        new = spec.setting.to_fw(spec.setting.from_fw(old) * e)
        if not spec.lo <= new <= spec.hi:
            raise UserError(f"{spec.setting.key}: the measures give {spec.setting.from_fw(new):.4f}, outside what the "
                            f"firmware accepts ({describe(spec)}; check the measures and the run's marks)")
        gains[spec.setting.key] = new
    return sol, gains


def _result_lines(setup, sol, gains, commanded, measured) -> list[str]:
    out = []
    for name, c, m in zip(RUNS, commanded, measured):
        what = "measured" if name == "straight" or setup.turn_deg != 360 else "gap"
        out.append(f"  {name:<8} commanded {c:8.1f} mm, {what} {m:g} mm")
    out.append(f"  left side runs {sol.e_left:.4f} x, right side {sol.e_right:.4f} x what is commanded; the circles "
               f"ran {sol.scrub:.4f} x what those predict (1: no loss on curves)")
    return out


def cmd_motors(args) -> int:
    _check_options(args)
    measured = _three(args.measured_mm, "--measured-mm") if args.measured_mm else None
    given_cmd = _three(args.commanded_mm, "--commanded-mm") if args.commanded_mm else None
    if given_cmd and not all(c > 0 for c in given_cmd):
        raise UserError(f"--commanded-mm: not positive (got {args.commanded_mm!r}; expected what --run printed)")
    robot, path = robot_file(args)
    from ..plan.compiled import compiled
    rbc = compiled(robot)
    table = rbc.table
    check_run_time("straight", args.distance_mm, guessed_speed_mm_s(robot, args), "--distance-mm")
    if args.radius_mm is not None:
        _check_circle(rbc, args)                    # before the port opens
    with connect(args, robot, path) as rb:
        # each run stops the robot at its own end: nothing more to send after one that ended well
        return run_stopping(rb.link, lambda: _motors(rb, table, args, measured, given_cmd),
                            "\ninterrupted: the robot is stopped; nothing set", stop_after=False)


@contextlib.contextmanager
def setting_off(rb, key: str, what: str):
    """A firmware's on/off setting `key` (a loop: imu.closed_loop, encoders.speed_loop) off for a
    calibration's runs, then back on; a firmware without it is left as it is. A link that fails on
    the way out with an error of its own leaves it off, and says so."""
    spec = rb.by_key.get(key)
    was = rb.get(spec.setting.key) if spec is not None else 0
    if was:
        rb.link.set_setting(spec, 0)
    ended = False
    try:
        yield
        ended = True
    finally:
        if was:
            try:
                rb.link.set_setting(spec, was)
                rb.link.wait_settings_stored()
            except (LinkError, OSError):
                if ended:
                    raise
                print(f"calibrate {what}: {key} could not be set back to {was} (the link failed): "
                      f"set it with omnigen config {key}=true", file=sys.stderr)


def speed_loop_off(rb, what: str):
    """The wheel-speed loop off: the motors measured as they are (the loop would trim away what a
    calibration measures)."""
    return setting_off(rb, "encoders.speed_loop", what)


def _motors(rb, table, args, measured, given_cmd) -> int:
    """The motors subcommand once the robot is open."""
    setup = plan_runs(rb, table, args)
    if measured is not None:
        commanded = given_cmd or tuple(setup.runs[n].commanded_mm for n in RUNS)
        sol, gains = solve_gains(setup, measured, commanded, "--measured-mm")
        return _set_gains(setup, sol, gains, commanded, measured, args, ask=False)
    check_room(setup, args.free_mm, [args.run] if args.run else RUNS)
    if args.run:
        with speed_loop_off(rb, "motors"), progress_bar(f"{args.run} run", total=100, unit="%") as bar:
            done = drive_run(setup, setup.runs[args.run], progress=lambda f: bar.set(round(f * 100)),
                             max_run_s=args.max_run_s)
        if args.json:
            print_json({"run": args.run, "commanded_mm": round(done.commanded_mm, 3),
                        "spread_mm": round(done.spread_mm, 3), "planned_mm": round(done.planned.commanded_mm, 3),
                        "drive_ticks": done.drive_ticks, "kappa_q32": done.kappa_q32,
                        "speed_mm_s": setup.speed_mm_s, "radius_mm": setup.radius_mm, "turn_deg": setup.turn_deg})
        else:
            print(f"{args.run} run: commanded {done.commanded_mm:.1f} mm{_spread(done)} (planned "
                  f"{done.planned.commanded_mm:.1f} mm); measure it as `calibrate motors` asks, then pass "
                  "--measured-mm and --commanded-mm")
        return 0
    with speed_loop_off(rb, "motors"):
        return _guided(setup, args)




def _spread(done: DrivenRun) -> str:
    return f" ± {done.spread_mm:.1f}" if done.spread_mm else ""


def _prompt(text: str) -> str:
    try:
        return input(text)
    except EOFError:
        raise UserError("calibrate motors: the terminal closed before the answer (expected a number; for scripts "
                        "use --run and --measured-mm)") from None


def _ask_mm(text: str) -> float:
    while True:
        answer = _prompt(text).strip()
        try:
            value = float(answer)
            if math.isfinite(value):
                return value
        except ValueError:
            pass
        print(f"  not a number of mm (got {answer!r}); again")


def _guided(setup: MotorSetup, args) -> int:
    rb = setup.rb
    print(f"calibrate motors: {rb.link.version['robot']} on {rb.link.port_name}; three runs at "
          f"{setup.speed_mm_s} mm/s (drive.accel_mm_s2 = {setup.accel_mm_s2} mm/s²):")
    for run in setup.runs.values():
        print(f"  {run.name:<8} {run.line()}: commands {run.commanded_mm:.0f} mm, needs {math.ceil(run.space_mm)} "
              f"mm of the {args.free_mm:g} mm free")
    print("Ctrl-C stops the robot at any time.")
    measured, commanded = [], []
    for run in setup.runs.values():
        if run.name == "straight":
            how = ("Put a mark on the floor under a point of the robot (its front edge's middle, say).")
            ask = "  distance from the start mark to the point's end position, mm: "
        else:
            turn = "full circle" if setup.turn_deg == 360 else f"{setup.turn_deg:g}° turn"
            how = (f"{run.name} circle: a {turn} of radius {setup.radius_mm} mm. The wheels steer first; then "
                   "mark the floor under the chassis centre A (midway between the four steering axes).")
            ask = ("  gap from the start mark to A's end position, mm (+ past the start, - short of it): "
                   if setup.turn_deg == 360 else "  distance from the start mark to A's end position (the chord), mm: ")
        print(f"\n{how}")
        answer = _prompt("  Enter: drive, q: quit ").strip().lower()
        if answer == "q":
            print("quit: nothing changed")
            return 0
        steered = None if run.name == "straight" else (
            lambda: _prompt("  the wheels have steered: mark the floor under A, then Enter: drive "))
        with progress_bar(f"  {run.name} run", total=100, unit="%") as bar:
            done = drive_run(setup, run, steered=steered, progress=lambda f: bar.set(round(f * 100)),
                             max_run_s=args.max_run_s)
        print(f"  commanded {done.commanded_mm:.1f} mm{_spread(done)}")
        commanded.append(done.commanded_mm)
        measured.append(_ask_mm(ask))
    sol, gains = solve_gains(setup, measured, commanded, "the measured distances")
    return _set_gains(setup, sol, gains, commanded, measured, args, ask=not args.yes)


def _set_gains(setup, sol, gains, commanded, measured, args, ask: bool) -> int:
    rb = setup.rb
    changes = [(rb.spec(k), v) for k, v in gains.items()]
    lines = _result_lines(setup, sol, gains, commanded, measured)
    if args.json:
        done = apply(rb, changes)
        print_json({"e_left": sol.e_left, "e_right": sol.e_right, "scrub": sol.scrub,
                    "commanded_mm": list(commanded), "measured_mm": list(measured),
                    "gains": {sp.setting.key: {"old": sp.setting.from_fw(old), "new": sp.setting.from_fw(new),
                                               "new_fw": new} for sp, old, new in done}})
        return 0
    print("\n".join(lines))
    if ask:
        proposal = ", ".join(f"{k} = {settings.shown(rb.spec(k), v)}" for k, v in gains.items())
        if _prompt(f"set {proposal}? [y/N] ").strip().lower() not in ("y", "yes"):
            print("not set: nothing changed")
            return 0
    print("\n".join(change_lines(apply(rb, changes))))
    print("stored in the robot's EEPROM (stg=ee); save them into the robot file with omnigen config --save-robot FILE")
    return 0


# ---- gyro ----------------------------------------------------------------------------------------------
def _gyro_working(rb):
    """The gyro's state once it works (its bring-up retried once a second meanwhile); an error
    naming why if it does not."""
    from ..link import bringup
    g = bringup.gyro(rb)
    end = time.monotonic() + 1.5 * bringup.GYRO_RETRY_S
    while not g.ready and time.monotonic() < end:
        time.sleep(0.1)
        g = bringup.gyro(rb)
    if not g.ready:
        raise UserError(f"calibrate gyro: the gyro failed: {g.fault(rb.robot)}")
    return g


def _bias_known(rb, g):
    """The gyro's state once the firmware knows its bias: the first 512 good reads after boot,
    10.24 s at the tick, taken with the robot at rest."""
    from ..link import bringup
    if g.bias_ready:
        return g
    left_s = max(0, bringup.GYRO_BIAS_READS - g.reads_ok) / TICK_HZ
    print(f"the firmware is still taking the bias at rest (for {left_s:.1f} s more): keep the robot still", flush=True)
    end = time.monotonic() + left_s + 5.0
    while not g.bias_ready:
        if time.monotonic() > end or not g.ready:
            raise UserError("calibrate gyro: the bias did not become known (expected after 512 good reads at boot: "
                            f"{g.reads_ok} so far, {g.reads_failed} failed; "
                            + (g.fault(rb.robot) if not g.ready else "the reads stopped") + ")")
        time.sleep(0.2)
        g = bringup.gyro(rb)
    return g


def _at_rest(rb, still_s: float):
    """The yaw rate over `still_s` at rest, one value per good read: (state, rates °/s)."""
    from ..link import bringup
    g = bringup.gyro(rb)
    rates, seen = [], g.reads_ok
    end = time.monotonic() + still_s
    while time.monotonic() < end or len(rates) < 2:
        time.sleep(GYRO_POLL_S)
        g = bringup.gyro(rb)
        if not g.ready:
            raise UserError(f"calibrate gyro: the gyro failed while at rest: {g.fault(rb.robot)}")
        if g.reads_ok != seen:
            seen = g.reads_ok
            rates.append(g.deg_s(g.raw))
        if time.monotonic() > end + 5.0:
            raise UserError("calibrate gyro: the gyro's reads stopped (expected one a tick; the firmware reports "
                            f"{g.reads_ok} good, {g.reads_failed} failed)")
    return g, rates


def bias_report(g, rates) -> tuple[list[str], str | None]:
    """Lines on the bias and the rate at rest; the reason the robot is not still (or None)."""
    import statistics
    mean = statistics.fmean(rates)
    sd = statistics.pstdev(rates)
    lines = [f"bias {g.bias_deg_s:+.4f} °/s: the firmware's, from its first 512 reads after boot, refined at stops "
             f"({g.bias_q8} in LSB/256, {g.lsb_per_deg_s:g} LSB per °/s)",
             f"at rest now: {mean:+.4f} °/s, spread {sd:.4f} °/s (sd), {min(rates):+.4f} .. {max(rates):+.4f} over "
             f"{len(rates)} reads"]
    if sd > GYRO_STILL_SD_DEG_S:
        return lines, (f"the rate spreads {sd:.2f} °/s (sd) over {len(rates)} reads, more than the "
                       f"{GYRO_STILL_SD_DEG_S:g} °/s of a gyro at rest: the robot is moving (keep it still, nothing "
                       "touching it, and run again)")
    off = mean - g.bias_deg_s
    if abs(off) > max(3 * sd, 0.05):
        lines.append(f"the rate at rest is {off:+.3f} °/s off the bias: the robot turns slowly, or it is just "
                     "stopped (a stop refines the bias within 1 °/s of it in about 2 s; a rate further off is "
                     "never taken as bias: reset the robot with it still to take the bias again)")
    return lines, None


def cmd_gyro(args) -> int:
    if not 0 < args.still_s <= GYRO_STILL_MAX_S:
        raise UserError(f"--still-s: outside 0..{GYRO_STILL_MAX_S:g} s (got {args.still_s:g}; expected e.g. "
                        f"{GYRO_STILL_S:g})")
    if args.angle_deg is not None and not GYRO_ANGLE_MIN_DEG <= abs(args.angle_deg) <= GYRO_ANGLE_MAX_DEG:
        raise UserError(f"--angle-deg: outside what a turn by hand measures well (got {args.angle_deg:g}; expected "
                        f"{GYRO_ANGLE_MIN_DEG:g}..{GYRO_ANGLE_MAX_DEG:g} degrees either way, e.g. "
                        f"{GYRO_TURN_DEG:g})")
    if args.bias_only and (args.angle_deg is not None or args.yes or args.turn):
        given_ = "--angle-deg" if args.angle_deg is not None else "--yes" if args.yes else "--turn"
        raise UserError(f"--bias-only: sets nothing (got {given_} with it; expected one or the other)")
    _check_turn_options(args)
    robot, path = robot_file(args)
    if robot.imu is None:
        raise UserError(f"--robot {path}: no [imu] table: the robot has no gyro to calibrate (expected a robot file "
                        "with [imu], its firmware built and flashed: docs/robot.md)")
    if args.turn and robot.encoders is None:
        raise UserError(f"--turn: --robot {path} has no [encoders] table: a commanded turn is measured by the wheel "
                        "encoders (expected a robot file with [encoders], or the turn by hand: without --turn)")
    if args.turn and args.radius_mm is not None:
        from ..plan.compiled import compiled
        _check_circle(compiled(robot), args)        # before the port opens and the bias is taken
    with connect(args, robot, path) as rb:
        return run_stopping(rb.link, lambda: _gyro(rb, args), "\ninterrupted: the robot is stopped; nothing set")


def _check_circle(rb, args) -> None:
    """A given --radius-mm's circle against the robot file (`rb` compiled), before the port
    opens: one the tables steer, that fits --free-mm, and that ends within a day."""
    check_circle_fits(rb, args.radius_mm, args.turn_deg, args.free_mm)
    check_run_time("left", abs(args.radius_mm) * math.radians(args.turn_deg), guessed_speed_mm_s(rb.robot, args),
                   "--radius-mm")


def check_circle_fits(rb, radius_mm: float, turn_deg: float, free_mm: float | None) -> None:
    """A calibration circle's --radius-mm before the port opens: one the tables steer, and (with
    --free-mm) one whose circle can fit the free floor at all. A circle of turn θ takes the chassis
    centre R·(1 − cos θ) sideways (2R from 180° on): the outline then lies at least that less its
    own size beyond where it started. Checked before the run's ticks are planned, which for a
    radius of kilometres would take that long. `rb`: the compiled robot (plan.compiled)."""
    from ..model import footprint, kinematics
    robot = rb.robot
    steerable_radius_mm(rb.table, radius_mm)
    if free_mm is None:
        return
    x0, y0, x1, y1 = footprint.footprint(robot, kinematics.inverse(robot.geometry, [0.0]).servo_deg[:, 0]).bounds
    aside_mm = abs(radius_mm) * (1 - math.cos(math.radians(min(abs(turn_deg), 180.0))))
    if aside_mm - math.hypot(x1 - x0, y1 - y0) > free_mm:
        aside = f"{aside_mm:.0f}" if aside_mm < 1e9 else f"{aside_mm:.3g}"
        raise UserError(f"--radius-mm: a {turn_deg:g}° circle of {abs(radius_mm):g} mm takes the robot {aside} mm "
                        f"sideways, beyond --free-mm {free_mm:g} (expected a smaller radius or more room)")


def _check_turn_options(args) -> None:
    """--turn's options, before the port opens."""
    turn_only = [o for o, v in (("--turn-deg", args.turn_deg), ("--radius-mm", args.radius_mm),
                                ("--speed-mm-s", args.speed_mm_s), ("--free-mm", args.free_mm)) if v is not None]
    if not args.turn:
        if turn_only:
            raise UserError(f"{turn_only[0]}: only with --turn (got it without; expected --turn for a commanded turn)")
        return
    if args.angle_deg is not None:
        raise UserError(f"--angle-deg: not with --turn (got --angle-deg {args.angle_deg:g}; expected --angle-deg for a "
                        "turn by hand, --turn for a commanded one)")
    if args.turn_deg is None:
        args.turn_deg = gyro_turn.TURN_DEG
    if not gyro_turn.TURN_MIN_DEG <= args.turn_deg <= gyro_turn.TURN_MAX_DEG:
        raise UserError(f"--turn-deg: out of range (got {args.turn_deg:g}; expected {gyro_turn.TURN_MIN_DEG:g}.."
                        f"{gyro_turn.TURN_MAX_DEG:g} degrees, e.g. {gyro_turn.TURN_DEG:g})")
    if args.speed_mm_s is not None and not args.speed_mm_s >= 10:
        raise UserError(f"--speed-mm-s: too slow (got {args.speed_mm_s:g}; expected at least 10 mm/s)")
    if args.radius_mm is not None and not args.radius_mm > 0:
        raise UserError(f"--radius-mm: not positive (got {args.radius_mm:g}; expected the circles' radius in mm)")
    if args.free_mm is None:
        raise UserError("--free-mm: required with --turn (got nothing; expected the clear distance around the robot "
                        "in mm, e.g. --free-mm 1500)")
    if not args.free_mm > 0:
        raise UserError(f"--free-mm: not positive (got {args.free_mm:g}; expected the clear distance in mm)")


def _gyro(rb, args) -> int:
    from ..link import bringup
    from ..twin import gyro_scale
    hold_straight(rb.link)           # nothing moves yet (a turn by hand, or --turn's circles after the bias)
    print(f"calibrate gyro: {rb.link.version['robot']} on {rb.link.port_name}, keep the robot still")
    g = _bias_known(rb, _gyro_working(rb))
    g, rates = _at_rest(rb, args.still_s)
    lines, moving = bias_report(g, rates)
    print("\n".join(lines))
    if moving:
        raise UserError(f"calibrate gyro: {moving}")
    if args.bias_only:
        return 0
    if args.turn:
        return _gyro_turn(rb, args)
    spec = rb.spec("imu.gyro_scale_ppm")
    ppm_now = rb.get(spec.setting.key)
    print(f"\nScale (imu.gyro_scale_ppm {ppm_now} now): put a mark on the floor against the robot (a tape along "
          "one side), then turn the robot by hand counter-clockwise, seen from above, by an angle you measure "
          "against it (a full turn back to the mark is the easiest), and let go.")
    if not _prompt_gyro("  at the mark and still? Enter: start, q: quit ", quit_ok=True):
        print("quit: nothing changed")
        return 0
    start = bringup.gyro(rb)
    _prompt_gyro("  turn it now; back at rest at the mark: Enter ")
    time.sleep(3 * GYRO_POLL_S)      # the heading is one read late
    end = bringup.gyro(rb)
    if not end.ready or end.reads_failed != start.reads_failed:
        raise UserError("calibrate gyro: the gyro failed during the turn (reads failed: "
                        f"{end.reads_failed - start.reads_failed}; {end.fault(rb.robot) or 'it works again now'}): "
                        "nothing set; run again")
    if abs(end.rate_deg_s) > GYRO_REST_DEG_S:
        raise UserError(f"calibrate gyro: the robot was still turning at {end.rate_deg_s:+.1f} °/s at Enter "
                        "(expected it at rest at the mark): nothing set; run again")
    read = end.turned_deg(start)
    print(f"  the gyro read {read:+.2f}°")
    angle = args.angle_deg if args.angle_deg is not None else _ask_angle()
    if abs(read) < 0.5 * GYRO_ANGLE_MIN_DEG:
        raise UserError(f"calibrate gyro: the gyro read only {read:+.1f}° for the {angle:+g}° turn (expected about "
                        "as much: imu.yaw_axis does not point up through the chassis, or the robot did not turn; "
                        "omnigen check tells which)")
    if (read > 0) != (angle > 0):
        raise UserError(f"calibrate gyro: the gyro read {read:+.1f}° for a {angle:+g}° turn: the other way "
                        "(expected the same sign: imu.yaw_sign is the other way, or the turn was not "
                        "counter-clockwise; omnigen check tells which)")
    new = round(gyro_scale.ppm_for(angle, read, ppm_now))
    print(f"  the gyro reads {read / angle:.5f} x the turn (with {ppm_now} ppm in force): "
          f"imu.gyro_scale_ppm {new:+d} (1° in the angle measured is {1e6 / abs(angle):.0f} ppm)")
    if not spec.lo <= new <= spec.hi:
        raise UserError(f"imu.gyro_scale_ppm: the turn gives {new:+d} ppm, outside what the firmware accepts "
                        f"({describe(spec)}: the part's tolerance; check the angle, and imu.full_scale_deg_s "
                        "against the part)")
    return _set_scale(rb, spec, new, args, _prompt_gyro)


def _set_scale(rb, spec, new: int, args, ask) -> int:
    """Both ways to the gyro's scale end alike: the user confirms (unless --yes), then it is set."""
    if not args.yes and ask(f"set imu.gyro_scale_ppm = {new}? [y/N] ").strip().lower() not in ("y", "yes"):
        print("not set: nothing changed")
        return 0
    done = apply(rb, [(spec, new)])
    print("\n".join(change_lines(done)))
    if any(old != value for _, old, value in done):
        print("stored in the robot's EEPROM (stg=ee); save it into the robot file with omnigen config "
              "--save-robot FILE")
    return 0


def _drive_limits(rb, args, what: str):
    """(max speed, accel, deadman, the speed to drive at) for a calibration that drives, checked:
    its `drive` lines are re-sent within the deadman, its speed within the robot's."""
    max_speed = rb.get("drive.max_speed_mm_s")
    accel = rb.get("drive.accel_mm_s2")
    timeout_ms = rb.get("drive.drive_timeout_ms")
    if timeout_ms < 200:
        raise UserError(f"drive.drive_timeout_ms: {timeout_ms} ms on the robot, too short for the {what}' refreshes "
                        "over the link (expected at least 200: omnigen config drive.drive_timeout_ms=1000)")
    speed = int(round(args.speed_mm_s)) if args.speed_mm_s is not None else min(RUN_SPEED_MM_S, max_speed)
    if speed > max_speed:
        raise UserError(f"--speed-mm-s: above the robot's drive.max_speed_mm_s (got {args.speed_mm_s:g}; expected at "
                        f"most {max_speed} mm/s)")
    return max_speed, accel, timeout_ms, speed


def _prompt_gyro(text: str, quit_ok: bool = False):
    try:
        answer = input(text)
    except EOFError:
        raise UserError("calibrate gyro: the terminal closed before the answer (expected Enter; a script passes "
                        "--angle-deg and --yes and sends Enter at the mark and after the turn)") from None
    if quit_ok:
        return answer.strip().lower() != "q"
    return answer


def _ask_angle() -> float:
    while True:
        answer = _prompt_gyro(f"  the angle it turned, degrees, counter-clockwise + [{GYRO_TURN_DEG:g}]: ").strip()
        try:
            value = float(answer) if answer else GYRO_TURN_DEG
        except ValueError:
            value = math.nan
        if math.isfinite(value) and GYRO_ANGLE_MIN_DEG <= abs(value) <= GYRO_ANGLE_MAX_DEG:
            return value
        print(f"  not an angle of {GYRO_ANGLE_MIN_DEG:g}..{GYRO_ANGLE_MAX_DEG:g} degrees either way (got {answer!r}); "
              "again")


# ---- gyro: the scale from a commanded turn (--turn; the maths: omnigen.model.gyro_turn) ----------------
GYRO_TURN_REST_S = 0.3      # after the stop: the gyro's read is a tick late, the encoders' last edges in


def check_circle(c, robot) -> None:
    """One error line for a circle the encoders did not measure as a turn of the steering."""
    enc = robot.encoders
    for k, side in enumerate(("left", "right")):
        want = c.commanded_mm[k] / gyro_turn.mm_per_count(robot)
        got = c.counts[k]
        if want and got / want < gyro_turn.SIDE_MIN_FRACTION:
            how = "backwards" if got < 0 else f"only {got}"
            raise UserError(f"calibrate gyro: the {side} encoder counted {how} in the {c.name} circle (expected about "
                            f"{want:+.0f}: check its wiring, encoders.{side}_a = {getattr(enc, side).a.name!r} and "
                            f"encoders.{side}_reversed; omnigen check tells which): nothing set")
    off = c.angle.sides_off
    if not abs(off) <= gyro_turn.SIDES_AGREE_MAX:
        raise UserError(f"calibrate gyro: in the {c.name} circle the left side rolled {off * 100:+.1f} % off a turn of "
                        "the steering with the right side's distance (expected within "
                        f"{gyro_turn.SIDES_AGREE_MAX * 100:g} %): a wheel slipped or a side's motor gain is that far "
                        "off (calibrate motors first, on a floor that grips): nothing set")
    if abs(c.gyro_deg) < 0.5 * abs(c.angle.turn_deg):
        raise UserError(f"calibrate gyro: the gyro read only {c.gyro_deg:+.1f}° for the {c.name} circle's "
                        f"{c.angle.turn_deg:+.1f}° by the encoders (expected about as much: imu.yaw_axis does not "
                        "point up through the chassis; omnigen check tells which): nothing set")
    if (c.gyro_deg > 0) != (c.angle.turn_deg > 0):
        raise UserError(f"calibrate gyro: the gyro read {c.gyro_deg:+.1f}° for the {c.name} circle's "
                        f"{c.angle.turn_deg:+.1f}° by the encoders: the other way (expected the same sign: "
                        "imu.yaw_sign is the other way; omnigen check tells which): nothing set")


INT32_MAX = 2**31 - 1        # `drive R V` takes R as an int32


def curved_radius_max_mm(table) -> int:
    """The largest whole-mm radius whose `drive R V` still steers a servo off straight ahead:
    beyond it κ = round(2³²/R) is so small that the firmware's lookup (the twin kin_lookup)
    gives every servo its straight-ahead pulse, so the robot drives straight, not a circle."""
    import numpy as np
    from ..model import calibration
    from ..twin import kin
    straight = kin.kin_lookup(table, np.array([0], dtype=np.int64))[0][:, :1]

    def curved(q: int) -> bool:
        return bool(np.any(kin.kin_lookup(table, np.array([q, -q], dtype=np.int64))[0] != straight))
    lo, hi = 0, table.kappa_max_q32          # straight at 0, curved at the tightest turn
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if curved(mid) else (mid, hi)
    lo_r, hi_r = 1, INT32_MAX + 1            # κ falls with R: the last R whose κ is still curved
    while hi_r - lo_r > 1:
        mid = (lo_r + hi_r) // 2
        lo_r, hi_r = (mid, hi_r) if calibration.kappa_q32(mid) >= hi else (lo_r, mid)
    return lo_r


def steerable_radius_mm(table, radius_mm: float) -> int:
    """A calibration circle's radius (--radius-mm, or a default) as the whole mm it drives,
    checked: one the robot's tables steer (a radius that rounds to 0 mm is no circle at all, one
    beyond `curved_radius_max_mm` drives straight). The robot file decides it, so the commands
    check a given --radius-mm before the port opens."""
    from ..model import calibration
    r_max = curved_radius_max_mm(table)
    if abs(radius_mm) > INT32_MAX or round(abs(radius_mm)) > r_max:
        raise UserError(f"--radius-mm: a circle the robot cannot steer (got {radius_mm:g}; expected at most "
                        f"{r_max} mm: beyond it every servo keeps its straight-ahead pulse and the robot drives "
                        "straight)")
    radius = int(round(abs(radius_mm)))
    if radius < 1 or calibration.kappa_q32(radius) > table.kappa_max_q32:
        raise UserError(f"--radius-mm: below the robot's radius_min (got {radius_mm:g}; expected at least "
                        f"{math.ceil(table.radius_min_mm)} mm)")
    return radius


RUN_SPEED_MM_S = 100        # the driving calibrations' speed unless --speed-mm-s (or the robot's limit)
RUN_S_MAX = 24 * 3600        # one calibration run of more than a day is a typo, not a calibration


def check_run_time(name: str, length_mm: float, speed_mm_s: float, option: str) -> None:
    """A run's commanded length at its speed within a day, before its ticks are planned (for a
    run of kilometres that alone takes long) and before anything moves."""
    seconds = length_mm / max(1.0, speed_mm_s)
    if seconds > RUN_S_MAX:
        raise UserError(f"{option}: the {name} run of {length_mm:.4g} mm at {speed_mm_s:g} mm/s would last "
                        f"{seconds / 3600:.3g} h (got a run of more than a day; expected a shorter run, e.g. the "
                        "defaults, or a faster --speed-mm-s)")


def guessed_speed_mm_s(robot, args) -> float:
    """The runs' speed as far as the robot file tells it, before the port opens: --speed-mm-s,
    else the default (the robot's live drive.max_speed_mm_s may lower it: checked again then)."""
    return round(args.speed_mm_s) if args.speed_mm_s is not None else min(RUN_SPEED_MM_S, math.floor(robot.drive.max_speed_mm_s))


def circle_radius_mm(table, radius_mm: float | None) -> int:
    """--turn's circles' radius: --radius-mm, else the robot's radius_min rounded up to one its
    tables steer."""
    from ..model import calibration
    if radius_mm is not None:
        return steerable_radius_mm(table, radius_mm)
    radius = math.ceil(table.radius_min_mm)
    while calibration.kappa_q32(radius) > table.kappa_max_q32:
        radius += 1
    return radius


def plan_circles(rb, table, args):
    """A left and a right circle of --turn-deg at --radius-mm (default the robot's radius_min,
    rounded up) and --speed-mm-s, as calibrate motors plans its circles: checked against the
    robot's limits and the free distance before anything moves."""
    from ..gen import board
    from ..model import calibration
    robot = rb.robot
    max_speed, accel, timeout_ms, speed = _drive_limits(rb, args, "circles")
    radius = circle_radius_mm(table, args.radius_mm)
    step, a = calibration.step_q16(speed), calibration.accel_q16(accel)
    runs = {}
    for name, r in (("left", radius), ("right", -radius)):
        if not calibration.wheel_ok(table, board.max_wheel_step_q16(robot), calibration.kappa_q32(r), speed):
            raise UserError(f"--speed-mm-s: the outer wheels would exceed motor.max_wheel_speed_mm_s on the "
                            f"{radius} mm circle (got {speed}; expected a slower speed or a larger --radius-mm)")
        check_run_time(name, radius * math.radians(args.turn_deg), speed, "--radius-mm")
        n = calibration.plan_ticks(step, a, radius * math.radians(args.turn_deg))
        mm = calibration.commanded_mm(calibration.run_speeds(step, a, n))
        runs[name] = PlannedRun(name, r, speed, n, mm, calibration.space_needed_mm(robot, r, mm))
    return MotorSetup(rb, table, speed, radius, args.turn_deg, accel, timeout_ms, runs)


def drive_circle(setup, run, trims, progress=None):
    """Drive one circle (calibrate motors' run: steer, roll, stop) and read the gyro and the
    encoders once the wheels have steered and again once the robot is at rest."""
    from ..link import bringup
    from ..model import calibration
    from ..twin import kin
    rb = setup.rb
    seen = {}

    def read(when: str):
        time.sleep(GYRO_TURN_REST_S)
        seen[when] = bringup.sensors(rb)
    done = drive_run(setup, run, progress=progress, steered=lambda: read("start"), stopped=lambda: read("end"))
    (g0, e0), (g1, e1) = seen["start"], seen["end"]
    if not g1.ready or g1.reads_failed != g0.reads_failed:
        raise UserError(f"calibrate gyro: the gyro failed during the {run.name} circle (reads failed: "
                        f"{g1.reads_failed - g0.reads_failed}; {g1.fault(rb.robot) or 'it works again now'}): "
                        "nothing set; run again")
    if abs(g1.rate_deg_s) > 2.0:
        raise UserError(f"calibrate gyro: the robot still turned at {g1.rate_deg_s:+.1f} °/s after the {run.name} "
                        "circle stopped (expected it at rest): nothing set; run again")
    robot = rb.robot
    deg = gyro_turn.steering_deg(robot, setup.table, done.kappa_q32, trims.q8, trims.reversed)
    counts = (e1[0] - e0[0], e1[1] - e0[1])
    cm = gyro_turn.mm_per_count(robot)
    angle = gyro_turn.turn_angle(robot.geometry, deg, counts[0] * cm, counts[1] * cm, cm)
    _, ratio = kin.kin_lookup(setup.table, [done.kappa_q32])
    side_mm = tuple(done.commanded_mm * int(ratio[k, 0]) / calibration.RATIO_ONE_Q14 for k in (0, 1))
    return gyro_turn.Circle(run.name, counts, g1.turned_deg(g0), side_mm, angle)


def _ask_turn(text: str) -> str:
    try:
        return input(text)
    except EOFError:
        raise UserError("calibrate gyro: the terminal closed before the answer (expected Enter to drive, or y to "
                        "set; a script passes --yes)") from None


def _gyro_turn(rb, args, ask=_ask_turn) -> int:
    """The scale from the circles; `ask(text)` asks the person (not called with --yes)."""
    from ..plan.compiled import compiled
    robot = rb.robot
    table = compiled(robot).table
    setup = plan_circles(rb, table, args)
    for run in setup.runs.values():
        if run.space_mm > args.free_mm:
            raise UserError(f"--free-mm: the {run.name} circle needs {math.ceil(run.space_mm)} mm of clear floor "
                            f"beyond the robot's outline (got {args.free_mm:g}; expected more room, or a smaller --radius-mm "
                            "or --turn-deg): nothing moved")
    spec = rb.spec("imu.gyro_scale_ppm")
    ppm_now = rb.get(spec.setting.key)
    print(f"\nScale (imu.gyro_scale_ppm {ppm_now} now) from a commanded turn: a {args.turn_deg:g}° circle to the "
          f"left, then one to the right, of radius {setup.radius_mm} mm at {setup.speed_mm_s} mm/s "
          f"(each needs {math.ceil(max(r.space_mm for r in setup.runs.values()))} mm of the {args.free_mm:g} mm "
          "free), measured by the wheel encoders; the heading hold is off meanwhile. Ctrl-C stops the robot.")
    if not args.yes and ask("  Enter: drive, q: quit ").strip().lower() == "q":
        print("quit: nothing changed")
        return 0
    trims = read_trims(rb, table)
    circles = []
    # open loop: the circle's steering is the one commanded; the motors as they are: their sides'
    # check below
    with setting_off(rb, "imu.closed_loop", "gyro"), speed_loop_off(rb, "gyro"):
        for run in setup.runs.values():
            with progress_bar(f"  {run.name} circle", total=100, unit="%") as bar:
                c = drive_circle(setup, run, trims, progress=lambda f: bar.set(round(f * 100)))
            circles.append(c)
            print(f"  {run.name} circle: the encoders turned {c.angle.turn_deg:+.3f}° (left {c.counts[0]:+d}, "
                  f"right {c.counts[1]:+d} counts; the sides agree with the steering to "
                  f"{c.angle.sides_off * 100:+.2f} %), the gyro read {c.gyro_deg:+.3f}°")
            check_circle(c, robot)
    s = gyro_turn.scale_of(circles, ppm_now)
    new = round(s.ppm)
    cm = gyro_turn.mm_per_count(robot)
    print(f"  the gyro reads {s.ratio:.5f} x the turn (left {s.ratios[0]:.5f}, right {s.ratios[1]:.5f}; with "
          f"{ppm_now} ppm in force): imu.gyro_scale_ppm {new:+d} ± {math.ceil(s.accuracy_ppm)} ppm (the encoders' "
          f"{robot.encoders.counts_per_rev} counts a wheel turn, {cm:.4f} mm a count: one count a side moves a "
          f"circle's angle by up to {max(c.angle.resolution_deg for c in circles):.4f}°; slip both sides see alike "
          "is in neither count)")
    if not spec.lo <= new <= spec.hi:
        raise UserError(f"imu.gyro_scale_ppm: the circles give {new:+d} ppm, outside what the firmware accepts "
                        f"({describe(spec)}: the part's tolerance; check imu.full_scale_deg_s against the "
                        "part, and the encoders' counts_per_rev against the wheel)")
    return _set_scale(rb, spec, new, args, ask)
