"""`omnigen check`: the wiring check of a freshly built robot (docs/bringup.md#check-the-wiring).

    omnigen check --port P [--robot FILE] [--only servos,directions,motors,ir,gyro,encoders]

Each servo swings a few degrees alone (its trim moved and put back), then all four turn to a
crab angle; the motors turn forward, then back, slowly; the IR sensors show live. The person
answers y/n for each; a wrong answer names what to change: a setting (`reversed`,
`motor_reversed`, `ir.active_low`), which the tool offers to set, or a `[pins]` key or a wire,
which needs a rebuild (`omnigen flash`). Any exit stops the robot and puts the trims back.
With `[imu]` and `[encoders]` in the robot file: the gyro works and knows its bias, a turn to
the left by hand reads positive, and a push forward by hand counts up on both encoders; else the
robot-file key to change (`imu.yaw_sign`, `imu.yaw_axis`, `encoders.*_reversed`) or the wire.
"""
from __future__ import annotations

import math
import os
import select
import sys
import termios
import time
import tty

from ..twin import settings
from ..model.chassis import BY_NAME, MODULE_NAMES, MODULES
from ..errors import UserError
from ..link.session import run_stopping, safe_stop
from ..link.bringup import apply, hold_straight
from ..target import TICK_HZ
from .args import add_port_args, connect, robot_file

STEPS = ("servos", "directions", "motors", "ir", "gyro", "encoders")
SENSOR_TABLE = {"gyro": "imu", "encoders": "encoders"}   # the steps of a robot file with that table only
SWEEP_US = 40.0              # a servo's swing either way (~3.6° at 11.1 µs/°), within the trim range
SWEEP_HOLD_S = 0.35
SWEEPS = 2
CRAB_DEG = 15.0              # at most; within the robot's crab range
MOTOR_SPEED_MM_S = 40
MOTOR_TURN_S = 0.8
REFRESH_S = 0.2
IR_POLL_S = 0.15
GYRO_TURN_SEEN_DEG = 30.0    # of the quarter turn asked: less is an axis that does not point up
ENCODER_SEEN_COUNTS = 10     # of a 10 cm push (~750 counts on the reference robot): less did not count


def register(sub) -> None:
    p = sub.add_parser("check", help="the wiring check: servos, their directions, motors, IR sensors, one by one",
                       description="The wiring check, actuator by actuator. Its wall-clock limit is built in: "
                                   f"a motor turns {MOTOR_TURN_S:g} s at a time at {MOTOR_SPEED_MM_S} mm/s at most, "
                                   "and the motors are stopped before every question, so nothing moves while "
                                   "it waits for an answer.")
    add_port_args(p)
    p.add_argument("--only", default=None, metavar="STEPS",
                   help=f"the steps to run, comma-separated (default: all of {','.join(STEPS)} the robot "
                        "file has: gyro with [imu], encoders with [encoders])")
    p.set_defaults(func=cmd_check)


class Check:
    """One session: the robot, what was found, what was set."""

    def __init__(self, rb):
        self.rb = rb
        self.link = rb.link
        self.robot = rb.robot
        self.advice: list[str] = []
        self.set: list[str] = []

    # -- the person --
    def say(self, text: str = "") -> None:
        print(text, flush=True)

    def ask(self, question: str, answers: str = "yn") -> str:
        """One key word of `answers` (y/n, or the letters given)."""
        while True:
            try:
                got = input(f"{question} [{'/'.join(answers)}] ").strip().lower()
            except EOFError:
                raise UserError("check: the terminal closed before the answer (expected y or n)") from None
            if got[:1] in answers and got:
                return got[:1]
            self.say(f"  answer one of {', '.join(answers)}")

    def ask_modules(self, question: str) -> list[str]:
        while True:
            try:
                got = input(f"{question} ").replace(",", " ").split()
            except EOFError:
                raise UserError("check: the terminal closed before the answer (expected module names)") from None
            names = [g.upper() for g in got]
            bad = [n for n in names if n not in MODULES and n != "NONE"]
            if not bad:
                return [n for n in names if n != "NONE"]
            self.say(f"  not a module: {' '.join(bad)} (expected FL, FR, RL, RR or none)")

    def offer(self, key: str, value_text: str, why: str) -> None:
        """A setting that fixes what was found: set it (stored) when the person says so."""
        spec = self.rb.spec(key)
        try:
            value = settings.parse_value(spec, value_text)
        except UserError:
            self.note(f"{why}: {key} cannot be {value_text} on this robot ({settings.describe_range(spec)}): "
                      "change the hardware instead")
            return
        if self.ask(f"  {why}: set {key} = {value_text} now?") == "y":
            apply(self.rb, [(spec, value)])
            self.set.append(f"{key} = {value_text}")
            self.say(f"  set {key} = {value_text} (stored)")
        else:
            self.advice.append(f"{why}: set {key} = {value_text} (omnigen config --port {self.link.port_name} "
                               f"{key}={value_text})")

    def note(self, text: str) -> None:
        self.advice.append(text)
        self.say(f"  {text}")

    def rebuild(self, text: str, table: str = "pins") -> None:
        """Advice whose fix may be a `[pins]` key (or another robot-file key, not a setting): that
        one needs the firmware built again."""
        self.note(text + f" (a changed [{table}] key: regenerate and reflash, omnigen flash)")

    # -- the robot --
    def drive_for(self, line: str, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.link.command(line)
            time.sleep(min(REFRESH_S, max(0.0, end - time.monotonic())))

    def value(self, key: str) -> int:
        return self.rb.get(key)

    # -- the steps --
    def servos(self) -> None:
        self.say("\nServos: each one swings a few degrees alone, the others hold straight ahead.")
        hold_straight(self.link)
        for m in MODULES:
            while True:
                self.say(f"  {m} ({MODULE_NAMES[m]}) swings now")
                self.sweep(m)
                got = self.ask(f"  did the {MODULE_NAMES[m]} wheel swing, and only it? (r: again)", "ynr")
                if got != "r":
                    break
            if got == "y":
                continue
            which = self.ask_modules("  which wheels swung (FL, FR, RL, RR, or none)?")
            pin = self.robot.pins.servo[m].name
            others = [o for o in which if o != m]
            if not which:
                self.note(f"{m}'s servo did not move on pins.servo_{m} = {pin}: check its plug, its power and "
                          f"the signal wire to {pin} (docs/wiring.md)")
            elif m in which and others:
                self.note(f"{m}'s pulse moved {' and '.join(which)}: their signal wires touch, or share {pin}: "
                          "check the servo plugs")
            elif others:
                o = others[0]
                self.rebuild(f"pins.servo_{m} ({pin}) drives the {MODULE_NAMES[o]} servo: swap the servo plugs "
                             f"of {m} and {o}, or set pins.servo_{m} = "
                             f"\"{self.robot.pins.servo[o].name}\" and pins.servo_{o} = \"{pin}\"")

    def sweep(self, m: str) -> None:
        """The module's trim moved up and down about its value and put back: only its pulse moves."""
        spec = self.rb.spec(f"modules.{m}.trim_us")
        t0 = self.value(spec.setting.key)
        swing = spec.setting.to_fw(SWEEP_US)
        hi, lo = min(spec.hi, t0 + swing), max(spec.lo, t0 - swing)
        try:
            for _ in range(SWEEPS):
                for v in (hi, lo):
                    self.link.set_setting(spec, v)
                    time.sleep(SWEEP_HOLD_S)
        finally:
            self.link.set_setting(spec, t0)
        self.link.wait_settings_stored()

    def directions(self) -> None:
        from ..model import kinematics
        phi = min(CRAB_DEG, 0.6 * kinematics.crab_range_deg(self.robot))
        self.say(f"\nServo directions: every wheel turns {phi:.0f}° counter-clockwise (seen from above): each "
                 "should point to the front-left.")
        self.link.command(f"crab {round(phi * 100)} 0")
        try:
            if self.ask("  do all four point to the front-left?") == "n":
                wrong = self.ask_modules("  which point to the front-right instead (e.g. FR RL)?")
                for m in wrong:
                    now = bool(self.value(f"modules.{m}.reversed"))
                    self.offer(f"modules.{m}.reversed", "false" if now else "true",
                               f"{m}'s servo turns the other way")
        finally:
            hold_straight(self.link)

    def motors(self) -> None:
        speed = min(MOTOR_SPEED_MM_S, self.value("drive.max_speed_mm_s"))
        self.say("\nMotors: lift the robot so that its wheels turn freely (or leave it with 10 cm clear ahead "
                 "and behind). The firmware drives both sides together: watch one side at a time.")
        self.ask("  ready?", "y")
        for side in ("left", "right"):
            mods = [m for m in MODULES if BY_NAME[m].side == side]
            while True:
                self.say(f"  watch the {side} wheels ({' and '.join(mods)}): forward, then back")
                try:
                    self.drive_for(f"drive inf {speed}", MOTOR_TURN_S)
                    self.drive_for("drive inf 0", 0.4)
                    self.drive_for(f"drive inf {-speed}", MOTOR_TURN_S)
                    self.drive_for("drive inf 0", 0.4)
                finally:
                    safe_stop(self.link)
                answers = {m: self.ask(f"  did {m} ({MODULE_NAMES[m]}) turn forward first, then back? (r: again)",
                                       "ynr") for m in mods}
                if "r" not in answers.values():
                    break
            still = []
            for m in mods:
                if answers[m] == "y":
                    continue
                how = self.ask(f"  {m}: b = back first, then forward; s = the same way both times; n = not at all",
                               "bsn")
                if how == "b":
                    now = bool(self.value(f"modules.{m}.motor_reversed"))
                    self.offer(f"modules.{m}.motor_reversed", "false" if now else "true",
                               f"{m}'s motor turns the other way")
                elif how == "s":
                    pin = self.robot.pins.dir[m].name
                    self.rebuild(f"{m}'s motor ignores its direction pin pins.dir_{m} = {pin}: check the wire from "
                                 f"{pin} to its driver's direction input, or set pins.dir_{m} to the pin it is on")
                else:
                    still.append(m)
            pwm = (self.robot.pins.motor_left if side == "left" else self.robot.pins.motor_right).name
            if len(still) == len(mods):
                self.rebuild(f"no {side} motor turned: check the PWM wire from pins.motor_{side} = {pwm} to the "
                             "drivers' enable inputs, their power and the key")
            for m in (still if len(still) < len(mods) else ()):
                self.note(f"{m}'s motor did not turn while the other {side} one did: check its wires to the "
                          "driver and the driver's output")

    def ir_bits(self) -> str:
        return self.link.status()["ir"]

    def ir(self) -> None:
        self.say("\nIR sensors: they show live (FL* = an obstacle seen).")
        self.ask("  nothing in front of any sensor now?", "y")
        idle = self.ir_bits()
        lit = [m for m, b in zip(MODULES, idle) if b == "1"]
        self.say(f"  with nothing in front: {show_ir(idle)}")
        if len(lit) == len(MODULES):
            now = bool(self.value("ir.active_low"))
            self.offer("ir.active_low", "false" if now else "true",
                       "every sensor reads an obstacle with nothing in front: their output is the other polarity")
            idle = self.ir_bits()
            lit = [m for m, b in zip(MODULES, idle) if b == "1"]
        for m in lit:
            self.note(f"sensor {m} reads an obstacle with nothing in front: turn its range down (the pot), or "
                      f"check its wire to pins.ir_{m} = {self.robot.pins.ir[m].name}")
        for m in MODULES:
            got, seen = self.live(f"  cover the {MODULE_NAMES[m]} sensor: y when {m} alone shows *, n if not:", idle)
            if got == "y":
                continue
            others = [o for o in MODULES if o != m and o in seen]
            pin = self.robot.pins.ir[m].name
            if m not in seen and others:
                o = others[0]
                self.rebuild(f"covering {m} lit {o}: pins.ir_{m} ({pin}) and pins.ir_{o} "
                             f"({self.robot.pins.ir[o].name}) are swapped: swap the two wires or the two keys")
            elif m not in seen:
                self.note(f"sensor {m} never showed an obstacle: check its power and its output wire to "
                             f"pins.ir_{m} = {pin}, and its range (the pot)")

    def live(self, question: str, idle: str) -> tuple[str, set]:
        """The IR bits live on one line until y or n; which sensors changed meanwhile."""
        seen: set = set()
        interactive = sys.stdin.isatty()
        fd = sys.stdin.fileno()
        old = termios.tcgetattr(fd) if interactive else None
        try:
            if interactive:
                tty.setcbreak(fd)
            while True:
                bits = self.ir_bits()
                seen |= {m for m, b, b0 in zip(MODULES, bits, idle) if b != b0}
                sys.stdout.write(f"\r\x1b[2K{question} {show_ir(bits)} ")
                sys.stdout.flush()
                ready, _, _ = select.select([sys.stdin], [], [], IR_POLL_S)
                if not ready:
                    continue
                ch = os.read(fd, 1).decode("latin-1").lower() if interactive else sys.stdin.readline()[:1].lower()
                if not interactive and not ch:
                    raise UserError("check: the terminal closed before the answer (expected y or n)")
                if ch in ("y", "n"):
                    sys.stdout.write(ch + "\n")
                    return ch, seen
        finally:
            if interactive:
                termios.tcsetattr(fd, termios.TCSADRAIN, old)

    # -- the sensors (robot files with [imu], [encoders]) --
    def gyro(self) -> None:
        from ..link import bringup
        imu = self.robot.imu
        self.say(f"\nGyro: at imu.address 0x{imu.address:02x}, axis {imu.yaw_axis}, sign {imu.yaw_sign:+d}. "
                 "Keep the robot still until asked to turn it.")
        g = bringup.gyro(self.rb)
        end = time.monotonic() + 1.5 * bringup.GYRO_RETRY_S      # a failed bring-up is retried once a second
        while not g.ready and time.monotonic() < end:
            time.sleep(0.1)
            g = bringup.gyro(self.rb)
        if not g.ready:
            self.note(f"gyro: {g.fault(self.robot)}")
            return
        self.say(f"  present: WHO_AM_I 0x{g.who:02x}, {g.reads_ok} good reads, {g.reads_failed} failed")
        if not g.bias_ready:
            left_s = max(0, bringup.GYRO_BIAS_READS - g.reads_ok) / TICK_HZ
            self.say(f"  the firmware takes the bias at rest for {left_s:.1f} s more: keep the robot still")
            end = time.monotonic() + left_s + 5.0
            while not g.bias_ready and g.ready and time.monotonic() < end:
                time.sleep(0.2)
                g = bringup.gyro(self.rb)
            if not g.bias_ready:
                self.note("gyro: its bias did not become known (the first 512 good reads after boot): "
                          + (g.fault(self.robot) if not g.ready else "its reads stopped; reset the robot"))
                return
        self.say(f"  bias known: {g.bias_deg_s:+.3f} °/s")
        start = bringup.gyro(self.rb)
        self.ask("  now turn the robot by hand to the left (counter-clockwise seen from above), about a quarter "
                 "turn, and let go; done?", "y")
        time.sleep(0.1)                          # the heading is one read (a tick) late
        end = bringup.gyro(self.rb)
        turned = end.turned_deg(start)
        if not end.ready:
            self.note(f"gyro: it failed during the turn: {end.fault(self.robot)}")
        elif turned >= GYRO_TURN_SEEN_DEG:
            self.say(f"  the gyro read {turned:+.0f}°: its sign and axis are right")
        elif turned <= -GYRO_TURN_SEEN_DEG:
            self.rebuild(f"the gyro read the left turn as {turned:+.0f}°: its sign is the other way: set "
                         f"imu.yaw_sign = {-imu.yaw_sign} in the robot file", "imu")
        else:
            others = " or ".join(a for a in ("x", "y", "z") if a != imu.yaw_axis)
            self.rebuild(f"the gyro read only {turned:+.1f}° for a quarter turn: imu.yaw_axis = \"{imu.yaw_axis}\" "
                         f"does not point up through the chassis: set imu.yaw_axis to the one that does ({others}: "
                         "how the board is mounted)", "imu")

    def encoders(self) -> None:
        from ..link import bringup
        enc = self.robot.encoders
        per_mm = enc.counts_per_rev / (2 * math.pi * self.robot.geometry.wheel_radius_mm)
        hold_straight(self.link)                # the wheels straight ahead, the motors off
        self.say("\nEncoders: the wheels point straight ahead and the motors are off; the robot on the floor.")
        self.ask("  ready, the robot at rest?", "y")
        before = bringup.encoder_counts(self.rb)
        self.ask("  now push the robot forward by hand about 10 cm; done?", "y")
        after = bringup.encoder_counts(self.rb)
        for side, b, a in zip(("left", "right"), before, after):
            d = a - b
            e = getattr(enc, side)
            if d >= ENCODER_SEEN_COUNTS:
                self.say(f"  {side}: {d:+d} counts ({d / per_mm:.0f} mm): forward counts up")
            elif d <= -ENCODER_SEEN_COUNTS:
                self.rebuild(f"the {side} encoder counted {d:+d} for the push forward: set encoders.{side}_reversed "
                             f"= {'false' if e.reversed else 'true'} in the robot file", "encoders")
            else:
                self.rebuild(f"the {side} encoder counted {d:+d} for the push forward: check its supply and its "
                             f"channel A wire to encoders.{side}_a = {e.a.name} (the one that counts) and B to "
                             f"encoders.{side}_b = {e.b.name}", "encoders")


def show_ir(bits: str) -> str:
    return " ".join(f"{m}{'*' if b == '1' else '-'}" for m, b in zip(MODULES, bits))


def cmd_check(args) -> int:
    robot, path = robot_file(args)
    has = [s for s in STEPS if s not in SENSOR_TABLE or getattr(robot, SENSOR_TABLE[s]) is not None]
    if args.only is None:
        steps = has
    else:
        steps = [s.strip() for s in args.only.split(",") if s.strip()]
        bad = [s for s in steps if s not in STEPS]
        if bad or not steps:
            raise UserError(f"--only: not a step (got {args.only!r}; expected some of {','.join(has)})")
        lacks = [s for s in steps if s not in has]
        if lacks:
            raise UserError(f"--only: {lacks[0]}: the robot file {path} has no [{SENSOR_TABLE[lacks[0]]}] (got "
                            f"{args.only!r}; expected some of {','.join(has)})")
    with connect(args, robot, path) as rb:
        c = Check(rb)
        c.say(f"omnigen check: the wiring of {rb.link.version['robot']} on {rb.link.port_name}, as {path} says. "
              "Answer each question; Ctrl-C stops the robot and quits.")
        def walk():
            for step in STEPS:
                if step in steps:
                    getattr(c, step)()

        code = run_stopping(rb.link, walk, "\ninterrupted: the robot is stopped", c.say)
        if code is not None:
            return code
        c.say("\nDone.")
        if c.set:
            c.say("Set (stored in the robot): " + "; ".join(c.set))
        if c.advice:
            c.say("To change:")
            for a in c.advice:
                c.say(f"  - {a}")
        else:
            c.say("Nothing to change in the wiring." if not c.set else "Nothing else to change.")
    return 0

