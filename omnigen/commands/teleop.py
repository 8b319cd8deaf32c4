"""`omnigen teleop`: drive the robot from the keyboard (docs/bringup.md#drive-it-from-the-keyboard).

    omnigen teleop --port P [--robot FILE] [--speed-step-mm-s V] [--turn-steps N]

Up/down change the speed in steps (through zero into reverse), left/right the curvature on a
ladder of N steps each way up to the tables' tightest radius, a/d the crab angle (every wheel
parallel, the chassis translating; four-wheel steering) on a ladder of N steps each way up to
the crab range; every change is sent at once and the command is refreshed inside the deadman.
Space stops (the realtime stop byte), q stops and quits. The status line and where the robot
is (x, y, heading dead-reckoned from the status, omnigen.link.pose) show live. Any way out (q,
Ctrl-C, the terminal closing, an error) stops the robot.
"""
from __future__ import annotations

import curses
import math
import time

from ..errors import UserError
from ..link.pose import DeadReckoning
from ..link.bringup import format_status
from ..link.session import run_stopping
from .args import add_port_args, connect, finite_float, needs_a_terminal, robot_file

STATUS_S = 0.3               # how often the status line is read
IDLE_STOP_S = 60.0           # --idle-stop-s default: a person who walked away stops the robot


def register(sub) -> None:
    p = sub.add_parser("teleop", help="drive from the keyboard: arrows change speed and curvature, a/d crab, "
                                      "space stops, q stops and quits")
    add_port_args(p)
    p.add_argument("--speed-step-mm-s", type=finite_float, default=None, metavar="V",
                   help="speed change per key press (default: a sixth of drive.max_speed_mm_s)")
    p.add_argument("--turn-steps", type=int, default=5, metavar="N",
                   help="curvature (and crab) steps each way up to the tightest radius (and the crab range; "
                        "default 5)")
    p.add_argument("--idle-stop-s", type=finite_float, default=IDLE_STOP_S, metavar="S",
                   help=f"the wall-clock limit of a drive nobody steers: the robot stops when no key was pressed "
                        f"for S seconds (default {IDLE_STOP_S:g}; the UI stays, a key drives again)")
    p.set_defaults(func=cmd_teleop)


def radius_ladder(table, steps: int) -> list[float]:
    """The radii of curvature steps -steps..steps (index `steps` straight): κ = k/steps · κ_max,
    each rounded to a whole mm the firmware's κ = round(2³²/R) keeps within the tables."""
    from ..model import calibration
    out = []
    r_min = 2**32 / table.kappa_max_q32
    for k in range(-steps, steps + 1):
        if k == 0:
            out.append(math.inf)
            continue
        r = math.ceil(r_min * steps / abs(k))
        while calibration.kappa_q32(r) > table.kappa_max_q32:
            r += 1
        out.append(float(r if k > 0 else -r))
    return out


def crab_ladder(table, steps: int) -> list[int]:
    """The crab angles of steps -steps..steps (index `steps`: no crab), in 0.01°, within the
    firmware's crab range."""
    top = int(table.crab.max_cdeg)
    return [int(math.copysign(math.floor(abs(k) * top / steps), k)) for k in range(-steps, steps + 1)]


class Teleop:
    def __init__(self, rb, table, speed_step: int, steps: int, idle_stop_s: float = IDLE_STOP_S):
        from ..gen import board
        self.rb, self.link, self.table = rb, rb.link, table
        self.idle_stop_s = idle_stop_s
        self.last_key = time.monotonic()
        self.max_speed = rb.get("drive.max_speed_mm_s")
        timeout_ms = rb.get("drive.drive_timeout_ms")
        self.refresh_s = min(0.25, timeout_ms / 1000 / 4)
        self.wheel_max = board.max_wheel_step_q16(rb.robot)
        self.radii = radius_ladder(table, steps)
        self.turn = steps               # index into radii: straight
        self.crabs = crab_ladder(table, steps)
        self.crab = steps               # index into crabs: no crab
        self.reckoning = DeadReckoning()
        self.steps = steps
        self.speed_step = speed_step
        self.speed = 0
        self.sent = None                # the drive line in force
        self.last_sent = 0.0
        self.st = self.link.status()
        self.reckoning.update(self.st)
        self.last_status = time.monotonic()
        self.msg = ""

    @property
    def radius(self) -> float:
        return self.radii[self.turn]

    @property
    def crab_cdeg(self) -> int:
        return self.crabs[self.crab]

    def limited(self, speed: int) -> int:
        """The speed within drive.max_speed_mm_s and, on this arc, the wheel limit."""
        from ..model import calibration
        speed = max(-self.max_speed, min(self.max_speed, speed))
        k = 0 if self.crab_cdeg else calibration.kappa_q32(self.radius)     # crabbing: every wheel at V
        while speed and not calibration.wheel_ok(self.table, self.wheel_max, k, abs(speed)):
            speed -= 1 if speed > 0 else -1
        return speed

    def line(self) -> str:
        if self.crab_cdeg:
            return f"crab {self.crab_cdeg} {self.speed}"
        r = "inf" if math.isinf(self.radius) else str(int(self.radius))
        return f"drive {r} {self.speed}"

    def send(self) -> None:
        """The drive in force, sent again (refresh) or new; at speed 0 the robot is stopped."""
        if self.speed == 0:
            if self.sent is not None:
                self.halt()
            return
        r = self.link.request(self.line())
        if not r.ok:
            self.msg = f"refused: `{self.line()}`: {r.reply}"
            self.speed = 0
            self.halt()
            return
        self.sent, self.last_sent = self.line(), time.monotonic()

    def halt(self) -> None:
        self.link.stop()
        self.sent = None

    def key(self, ch: int) -> bool:
        """Act on one key; False to quit."""
        if ch in (ord("q"), ord("Q")):
            return False
        if ch == ord(" "):
            self.speed = 0
            self.halt()
            self.msg = "stopped (space)"
            return True
        if ch == curses.KEY_UP:
            want = self.speed + self.speed_step
        elif ch == curses.KEY_DOWN:
            want = self.speed - self.speed_step
        elif ch in (curses.KEY_LEFT, curses.KEY_RIGHT):
            if self.crab_cdeg:          # out of the crab, back onto the arcs from straight
                self.crab = self.steps
            else:
                self.turn = max(0, min(len(self.radii) - 1, self.turn + (1 if ch == curses.KEY_LEFT else -1)))
            want = self.speed
        elif ch in (ord("a"), ord("A"), ord("d"), ord("D")):
            self.turn = self.steps      # a crab steers every wheel parallel: no arc
            self.crab = max(0, min(len(self.crabs) - 1, self.crab + (1 if ch in (ord("a"), ord("A")) else -1)))
            want = self.speed
        else:
            return True
        self.speed = self.limited(want)
        self.msg = "" if self.speed == max(-self.max_speed, min(self.max_speed, want)) else \
            f"speed held at {self.speed} mm/s: the limits of this arc"
        self.send()
        return True

    def draw(self, scr) -> None:
        scr.erase()
        v = self.link.version
        r = self.radius
        turn = "straight" if math.isinf(r) else f"R = {abs(r):.0f} mm {'left' if r > 0 else 'right'}"
        crab = "none" if not self.crab_cdeg else \
            f"{abs(self.crab_cdeg) / 100:.2f}° {'left' if self.crab_cdeg > 0 else 'right'}"
        rows = [f"omnigen teleop: {v['robot']} on {self.link.port_name}",
                "",
                f"speed  {self.speed:+5d} mm/s   (up/down: {self.speed_step:+d}; at most {self.max_speed})",
                f"turn   {turn:<18} (left/right; {self.turn - self.steps:+d} of ±{self.steps}, tightest "
                f"{abs(self.radii[-1]):.0f} mm)",
                f"crab   {crab:<18} (a/d; {self.crab - self.steps:+d} of ±{self.steps}, widest "
                f"{abs(self.crabs[-1]) / 100:.2f}°)",
                f"sent   {self.sent or '(stopped)'}",
                f"pose   {self.reckoning.pose.text()}   (dead-reckoned from the status)",
                "",
                *format_status(self.st)[:5],
                "",
                "space: stop   q: stop and quit",
                self.msg]
        for i, row in enumerate(rows):
            if i < curses.LINES - 1:
                scr.addstr(i, 0, row[:curses.COLS - 1])
        scr.refresh()

    def run(self, scr) -> int:
        curses.curs_set(0)
        scr.keypad(True)
        scr.timeout(50)
        while True:
            self.draw(scr)
            ch = scr.getch()
            if ch >= 0:
                self.last_key = time.monotonic()
                if not self.key(ch):
                    return 0
            now = time.monotonic()
            if self.sent is not None and now - self.last_key >= self.idle_stop_s:
                self.speed = 0
                self.halt()
                self.msg = f"stopped: no key for {self.idle_stop_s:g} s (--idle-stop-s)"
            if self.sent is not None and now - self.last_sent >= self.refresh_s:
                self.send()
            if now - self.last_status >= STATUS_S:
                self.st = self.link.status()
                self.reckoning.update(self.st)
                self.last_status = now
                if self.sent is not None and self.st["mode"] != "drive":
                    self.msg = f"the robot stopped by itself (mode {self.st['mode']}" + \
                               (", an obstacle" if self.st["obst"] else "") + ")"
                    self.speed, self.sent = 0, None


def _ui(teleop) -> int:
    try:
        return curses.wrapper(teleop.run)
    except curses.error as e:           # the terminal failed under it: the robot is stopped on the way out
        raise UserError(f"teleop: the terminal failed (got {e}; expected a terminal of at least 40x10)") from None


def cmd_teleop(args) -> int:
    from ..plan import tables
    needs_a_terminal("teleop", "for scripts use `omnigen drive` and `omnigen stop`")
    if not (math.isfinite(args.idle_stop_s) and 0 < args.idle_stop_s <= 3600):
        raise UserError(f"--idle-stop-s: out of range (got {args.idle_stop_s:g}; expected 0 < S <= 3600)")
    if not 1 <= args.turn_steps <= 20:
        raise UserError(f"--turn-steps: out of range (got {args.turn_steps}; expected 1..20)")
    robot, path = robot_file(args)
    from ..plan.compiled import compiled
    table = compiled(robot).table
    with connect(args, robot, path) as rb:
        max_speed = rb.get("drive.max_speed_mm_s")
        step = args.speed_step_mm_s if args.speed_step_mm_s is not None else max(1, round(max_speed / 6))
        if not 1 <= step <= max_speed:
            raise UserError(f"--speed-step-mm-s: out of range (got {step:g}; expected 1..{max_speed} mm/s, the "
                            "robot's drive.max_speed_mm_s)")
        code = run_stopping(rb.link, lambda: _ui(Teleop(rb, table, int(round(step)), args.turn_steps,
                                                             args.idle_stop_s)),
                            "stopped the robot (Ctrl-C)")
        if code:                        # cut short (the UI's own end, q, is 0)
            return code
    print("stopped the robot (q)")
    return 0
