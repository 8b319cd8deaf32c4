"""Co-simulated physics: the firmware in simavr and the true robot's motion, stepped together.

`omnigen.run.sim` runs the firmware first and turns the pin record into a path afterwards. A
firmware that reads a gyro and wheel encoders needs the world during the run: here the harness
runs driven through its control channel (`omnigen-sim --control`, docs/harness.md), one servo
frame (20 ms) at a time, and after each frame

1. the frame's pins (servo OCRs, motor duty counts, direction pins, read from the trace's events
   exactly as sim.frames_from_trace reads a whole trace) step omnigen.model.physics.Physics;
2. the gyro (`gyro`) is set to the Pose's reading, Pose.gyro_deg_s (bias, noise and scale error
   from the true-robot file), on the robot file's [imu] axis and sign;
3. each side's new encoder edges (the Physics count's difference since the last frame; the
   counts are floors of the wheel's total rotation, so the fractions carry over and the totals
   are exact) go out as `quad` edges spread over the next frame.

So the sensors lag the motion by one frame (20 ms): the firmware integrates the frame's yaw
rate during the frame after it. That delays the heading, it does not bias it (docs/sim.md).

API (small on purpose):

    res = cosim.run(robot, elf, true, time_s=30, uart=[(11.0, b"run\\n")])
    res.path            # the true path from power-on (Physics.path(), drive_model.DrivenPath)
    res.trace           # the run's harness.Trace, as harness.run would give it
    res.poses           # one physics.Pose per stepped frame; res.frame_t_s their starts (s)
    res.lines           # the firmware's output lines

and `run_firmware(...)`, sim.run_firmware co-simulated: the SimResult `omnigen sim --true-robot`
reports, its path the co-simulated one.
"""
from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .. import progress
from ..errors import UserError
from ..model import drive_model, physics, true_robot
from ..plan.compiled import CompiledRobot
from ..target import ENCODER_MIN_EDGE_CYCLES, F_CPU_HZ, FRAME_S, SERVO_PRESCALER
from . import harness, sim

FRAME_CYCLES = round(FRAME_S * F_CPU_HZ)   # the servo frame: the 50 Hz tick
# The firmware reads a gyro's bias over its first 512 reads after boot (10.24 s at 50 Hz,
# docs/sensors.md) with the robot at rest: a robot with [imu] gets `run` after that.
RUN_AT_IMU_S = 11.0
MIN_EDGE_CYCLES = ENCODER_MIN_EDGE_CYCLES   # fewest cycles between two A edges (omnigen.target)
DIR_READ_CYCLES = F_CPU_HZ // 1000          # sim.frames_from_trace reads the direction pins here
SENSOR_SIDES = (("left", 0), ("right", 1))  # each side's encoder turns with its front wheel (FL, FR)


def robot_of(robot):
    """The Robot of a robot or a compiled robot (every function here takes either)."""
    return robot.robot if isinstance(robot, CompiledRobot) else robot


def sensed(robot) -> bool:
    """The robot has a sensor the firmware reads (a gyro or wheel encoders): co-simulate it."""
    robot = robot_of(robot)
    return robot.imu is not None or robot.encoders is not None


def describe_sensors(robot) -> str:
    """What the firmware reads, for the text report: "gyro", "wheel encoders" or both."""
    robot = robot_of(robot)
    return " and ".join(n for n, on in (("gyro", robot.imu is not None), ("wheel encoders", robot.encoders is not None))
                        if on)


def run_at_s(robot) -> float:
    """When `omnigen sim` sends `run`: after the gyro's bias at rest if the robot has one."""
    robot = robot_of(robot)
    return RUN_AT_IMU_S if robot.imu is not None else sim.RUN_AT_S


def counts_per_rev(robot, true) -> int | None:
    """The encoders' resolution the physics counts with: the true-robot file's [encoders] if it
    states one (the physical encoder), else the robot file's; None without encoders."""
    robot = robot_of(robot)
    if robot.encoders is None:
        return None
    stated = true.disturbance.encoder_counts_per_rev
    return robot.encoders.counts_per_rev if stated is None else stated


def max_counts_per_frame(robot, true, cpr: int) -> float:
    """The most encoder counts a frame can bring: a wheel at the robot file's per-wheel limit
    (motor.max_wheel_speed_mm_s, which the firmware's drive and schedules keep), times the true
    side gain over the one the firmware divides by, and the battery above its nominal voltage."""
    gain = max(true_robot.motor_gain(robot, true, s) / getattr(robot.motor, f"{s}_gain") for s in ("left", "right"))
    battery = 1.0
    if true.battery is not None and robot.battery is not None:
        battery = max(1.0, max(true.battery.voltage_v) / robot.battery.nominal_v)
    speed = robot.motor.max_wheel_speed_mm_s * gain * battery
    return speed * FRAME_S * cpr / (2 * math.pi * robot.geometry.wheel_radius_mm)


def _too_fine(side: str, counts: float, cpr: int, source: str) -> UserError:
    """`source`: the file whose encoders.counts_per_rev the physics counts with."""
    return UserError(
        f"{source}: encoders.counts_per_rev: the {side} encoder can turn {counts:.0f} counts in a 20 ms frame "
        f"(got {cpr} counts/rev; expected at most {FRAME_CYCLES // MIN_EDGE_CYCLES} a frame, what the firmware's "
        "encoder interrupt can count behind its tick: fewer counts_per_rev)")


def counts_source(robot, true) -> str:
    """The file counts_per_rev comes from: the true-robot file's [encoders], else the robot file."""
    return robot_of(robot).path if true.disturbance.encoder_counts_per_rev is None else true.path


@dataclass
class CosimResult:
    trace: harness.Trace
    physics: physics.Physics
    poses: list                        # physics.Pose per stepped frame
    frame_t_s: np.ndarray              # (F,) each stepped frame's start, s from power-on
    edges: np.ndarray                  # (F, 2) the encoder edges sent after each frame (left, right)
    lines: list                        # the firmware's output lines
    counts_per_rev: int | None

    @property
    def path(self) -> drive_model.DrivenPath:
        return self.physics.path()


class _Frames:
    """The trace's events, read one frame at a time as sim.frames_from_trace reads them all."""

    def __init__(self, n_servo: int, n_motor: int, n_dir: int):
        self.starts: list[int] = []            # servo channel 0's rising edges, cycles
        self.pulses = [[] for _ in range(n_servo)]          # (t, width) not yet assigned
        self.motor = [dict() for _ in range(n_motor)]       # frame start -> (duty, pulse_duty, cycles)
        self.dir = [[] for _ in range(n_dir)]               # (t, level), the latest kept

    def add(self, events: list[dict]) -> None:
        for e in events:
            ev = e["ev"]
            if ev == "servo":
                if e["ch"] == 0:
                    self.starts.append(e["t"])
                self.pulses[e["ch"]].append((e["t"], e["width_cycles"]))
            elif ev == "motor":
                pd = e["pulse_cycles"] / e["period_cycles"] if "period_cycles" in e else 0.0
                self.motor[e["ch"]][e["t"]] = (e["duty"], pd, e["frame_cycles"])
            elif ev == "dir":
                self.dir[e["ch"]].append((e["t"], e["level"]))

    def closed(self, j: int) -> bool:
        """Frame j's motor frames are written (at the next frame's start)."""
        return j < len(self.starts) and all(self.starts[j] in m for m in self.motor)

    def take(self, j: int):
        """Frame j's (servo OCRs, counts, forward) and its start cycle; frees what it used."""
        t0 = self.starts[j]
        nxt = t0 + self.motor[0][t0][2]            # the next frame's start: this one's end
        ocr = np.zeros(len(self.pulses), dtype=np.int64)
        for ch, pulses in enumerate(self.pulses):
            keep = []
            for t, width in pulses:
                if t + SERVO_PRESCALER * 4 >= nxt:
                    keep.append((t, width))
                elif t + SERVO_PRESCALER * 4 >= t0 or j == 0:
                    ocr[ch] = width // SERVO_PRESCALER - 1      # the frame's last pulse wins
            self.pulses[ch] = keep
        counts = np.zeros(len(self.motor), dtype=np.int64)
        for side, m in enumerate(self.motor):
            duty, pd, _ = m.pop(t0)
            for t in [t for t in m if t < t0]:
                del m[t]
            counts[side] = round(pd * 256) if pd > 0 and duty > pd / 2 else 0
        forward = np.zeros(len(self.dir), dtype=bool)
        probe = t0 + DIR_READ_CYCLES
        for ch, events in enumerate(self.dir):
            level = [lv for t, lv in events if t <= probe]
            forward[ch] = bool(level[-1]) if level else False
            # keep the last level at or before the probe and everything after it
            after = [(t, lv) for t, lv in events if t > probe]
            self.dir[ch] = ([(probe, level[-1])] if level else []) + after
        return t0, ocr, counts, forward


def _script_args(tmp: Path, uart, ir, adc) -> list[str]:
    args = []
    if uart:
        (tmp / "uart.txt").write_text("".join(f"{float(t)!r}\t{harness._escape(b)}\n" for t, b in uart),
                                      encoding="ascii")
        args += ["--uart-script", str(tmp / "uart.txt")]
    if ir:
        (tmp / "ir.txt").write_text("".join(f"{t!r} {ch} {lv}\n" for t, ch, lv in ir))
        args += ["--ir-scenario", str(tmp / "ir.txt")]
    if adc:
        (tmp / "adc.txt").write_text(harness.adc_script(adc))
        args += ["--adc-script", str(tmp / "adc.txt")]
    return args


def _gyro_command(robot, rate_deg_s: float) -> str:
    """The rate on the gyro's axis: the firmware reads the chassis' yaw as yaw_sign x that axis."""
    v = [0.0, 0.0, 0.0]
    v["xyz".index(robot.imu.yaw_axis)] = robot.imu.yaw_sign * rate_deg_s
    return "gyro " + " ".join(repr(float(x)) for x in v)


class Lockstep:
    """The physics beside a run, fed the run's trace events as they come (`feed`): each frame
    that closes steps Physics(robot, true), and `feed` returns the control commands that set the
    sensors from its Pose (`gyro`, `quad`), to send at once. Shared by the driven run (`run`)
    and a paced one (`Paced`)."""

    def __init__(self, robot, true=true_robot.IDEAL, servo_model: drive_model.ServoModel | None = None,
                 pose0=(0.0, 0.0, 0.0), edge_gap_cycles: int | None = None):
        self.robot = robot = robot_of(robot)
        self.cpr = counts_per_rev(robot, true)
        self._cpr_source = counts_source(robot, true)
        # the physics counts with the encoders' resolution (its Pose.encoder_counts)
        ptrue = true if self.cpr is None else replace(
            true, disturbance=replace(true.disturbance, encoder_counts_per_rev=self.cpr))
        if self.cpr is not None:                 # before any run: no half-done session
            most = max_counts_per_frame(robot, true, self.cpr)
            if most * MIN_EDGE_CYCLES > FRAME_CYCLES:
                raise _too_fine("left or right", most, self.cpr, self._cpr_source)
        self.physics = physics.Physics(robot, ptrue, drive_model.ServoModel.from_robot(robot)
                                       if servo_model is None else servo_model, pose0)
        self.frames: _Frames | None = None
        self.poses, self.starts, self.edges, self.stepped = [], [], [], []
        self._sent = [0, 0]
        # `quad`'s GAP (Paced): the harness stretches a command's span to at least this many cycles
        # an edge, so a late host's edges, several frames' at once, stay countable
        self._quad_gap = "" if edge_gap_cycles is None else f" {edge_gap_cycles}"

    @property
    def next_start(self) -> int | None:
        """The start (cycle) of the next frame to step, once its servo pulse is seen."""
        j = len(self.poses)
        return self.frames.starts[j] if self.frames is not None and j < len(self.frames.starts) else None

    def feed(self, events: list[dict]) -> list[str]:
        if self.frames is None:
            start = events[0]
            self.frames = _Frames(len(start["servo"]), len(start["motor"]), len(start["dir"]))
        self.frames.add(events)
        out = []
        while self.frames.closed(len(self.poses)):
            out += self._step(*self.frames.take(len(self.poses)))
        return out

    def _step(self, t0, ocr, counts, forward) -> list[str]:
        robot, enc = self.robot, self.robot.encoders
        pose = self.physics.step(ocr, counts, forward, t0 / F_CPU_HZ)
        self.poses.append(pose)
        self.starts.append(t0)
        self.stepped.append((ocr, counts, forward))
        out, new = [], [0, 0]
        if robot.imu is not None:
            out.append(_gyro_command(robot, pose.gyro_deg_s))
        if enc is not None:
            for k, (side, wheel) in enumerate(SENSOR_SIDES):
                n = pose.encoder_counts[wheel] - self._sent[k]
                if n == 0:
                    continue
                if abs(n) * MIN_EDGE_CYCLES > FRAME_CYCLES:      # beyond what __init__ checked
                    raise _too_fine(side, abs(n), self.cpr, self._cpr_source)
                e = getattr(enc, side)
                # the pins' sense: a reversed encoder turns the other way for the same wheel
                out.append(f"quad {e.a.name} {e.b.name} {-n if e.reversed else n} {FRAME_CYCLES}{self._quad_gap}")
                self._sent[k] += n
                new[k] = n
        self.edges.append(new)
        return out

    def finish(self, tr: harness.Trace) -> None:
        """The frames the run ended in (not closed yet, no sensor to feed any more) stepped as
        sim.frames_from_trace reads them; the stepped ones must be what it reads (the lockstep
        reading is the post-hoc one)."""
        if not len(tr.servo) or not len(tr.servo[0][0]):
            return
        t0s, cmds = sim.frames_from_trace(tr)
        f = len(self.poses)
        same = f <= len(t0s) and all(
            self.starts[k] == t0s[k] and np.array_equal(ocr, cmds.servo_ocr[:, k])
            and np.array_equal(counts, cmds.counts[:, k]) and np.array_equal(fwd, cmds.forward[:, k])
            for k, (ocr, counts, fwd) in enumerate(self.stepped))
        if not same and not tr.resets:       # across a reset frames end early (sim refuses such runs)
            raise RuntimeError("cosim: the frames read during the run differ from the trace's")
        for k in range(f, len(cmds.t_s)):
            self.poses.append(self.physics.step(cmds.servo_ocr[:, k], cmds.counts[:, k], cmds.forward[:, k],
                                                cmds.t_s[k]))
            self.starts.append(int(t0s[k]))
            self.edges.append([0, 0])


class Paced:
    """The sensors of a paced run (harness.Control(pty=True), `omnigen sim --pty`), fed from its
    events: each poll() fetches what the run wrote since the last, steps the frames that closed
    and sends their sensors' commands. Best effort: a paced run goes on while the host polls, and
    the harness acts on a command at the simulated millisecond it reads it, so a frame's
    readings reach the firmware later than in a driven run (by the host's polling interval and
    its load) and a frame's edges may still be pending when the next frame's come (they are
    added, so the counts stay exact). Not thread-safe: one caller at a time with the Control."""

    def __init__(self, control: harness.Control, robot, true=true_robot.IDEAL,
                 servo_model: drive_model.ServoModel | None = None, pose0=(0.0, 0.0, 0.0)):
        self.control = control
        # a late poll sends several frames' edges at once, on top of those still pending
        self.lockstep = Lockstep(robot, true, servo_model, pose0, edge_gap_cycles=MIN_EDGE_CYCLES)
        self._seen = 0

    def poll(self) -> int:
        """Steps the frames that closed; returns how many."""
        new = self.control.events_from(self._seen)
        self._seen += len(new)
        if not new:
            return 0
        n = len(self.lockstep.poses)
        cmds = self.lockstep.feed(new)
        if cmds:
            self.control.batch(cmds)
        return len(self.lockstep.poses) - n


def harness_args(robot) -> list[str]:
    """The harness options the robot's sensors need besides its pins: its gyro on the bus."""
    robot = robot_of(robot)
    return ["--imu", f"{robot.imu.address:#04x}"] if robot.imu is not None else []


def run(robot, elf, true=true_robot.IDEAL, *, time_s: float, uart=(), ir=(), adc=(), eeprom=None,
        servo_model: drive_model.ServoModel | None = None, pose0=(0.0, 0.0, 0.0), build_dir="build",
        on_frame=None) -> CosimResult:
    """Run `elf` for `time_s` simulated seconds beside Physics(robot, true): every frame the
    physics steps with the firmware's pins and the sensors the robot file has ([imu], [encoders])
    read the physics. uart: [(t_s, bytes)], ir: [(t_s, sensor, level)], adc: [(t_s, channel, mV)]
    as harness.run takes them; eeprom: an image file the harness loads (and saves at the end);
    pose0: the true robot's pose at power-on. on_frame(control, pose): called after each
    frame's sensors are set (a client's hook, e.g. to send UART bytes at a frame; it must not
    run the harness or drain its events)."""
    robot = robot_of(robot)
    ls = Lockstep(robot, true, servo_model, pose0)
    end_cycle = round(time_s * F_CPU_HZ)
    with tempfile.TemporaryDirectory(prefix="omnigen-cosim-") as tmp:
        args = harness_args(robot) + _script_args(Path(tmp), uart, ir, adc)
        with harness.Control(elf, robot=robot, eeprom=eeprom, build_dir=build_dir, args=args) as c, \
                progress.bar("simavr, co-simulated", total=round(time_s, 1), unit="s") as bar:
            log: list[dict] = c.events()
            pending = ls.feed(log)                         # the sensors' commands, sent with the next run
            while c.cycle < end_cycle:
                nxt = ls.next_start
                target = nxt + FRAME_CYCLES + 1 if nxt is not None else c.cycle + FRAME_CYCLES
                if target <= c.cycle:                      # late: look again a little later
                    target = c.cycle + FRAME_CYCLES // 20
                *_, r, ev = c.batch(pending + [f"run {min(target, end_cycle)}", "events"])
                bar.set(round(c.cycle / F_CPU_HZ, 1))
                log += ev["events"]
                if on_frame is None:
                    pending = ls.feed(ev["events"])
                else:                                      # frame by frame, the hook after each
                    pending = []
                    n = len(ls.poses)
                    cmds = ls.feed(ev["events"])
                    for pose in ls.poses[n:]:
                        if cmds:
                            c.batch(cmds)
                            cmds = []
                        on_frame(c, pose)
                if r.get("stop") == "core":
                    break
            lines = c.lines()
    tr = harness.trace_of_events(log)
    ls.finish(tr)
    return CosimResult(tr, ls.physics, ls.poses, np.array(ls.starts, dtype=float) / F_CPU_HZ,
                       np.array(ls.edges, dtype=np.int64).reshape(-1, 2), lines, ls.cpr)


def run_firmware(robot, sched, elf, servo_model, ir_events=(), uart_extra=(), eeprom=None,
                 true=true_robot.IDEAL, run_at: float | None = None) -> sim.SimResult:
    """sim.run_firmware co-simulated: the firmware runs beside Physics(robot, true) and its
    sensors read it; `run` goes out at run_at_s(robot) (after the gyro's bias at rest), or at
    `run_at` seconds (a longer rest first: the bias takes every read at rest). The result's path is the co-simulated one from the run's start (its pose at power-on the
    schedule's start pose), compared with the plan as sim compares any run."""
    robot = robot_of(robot)
    def runner(elf_, time_s, uart, ir, eeprom_, adc):
        res = run(robot, elf_, true, time_s=time_s, uart=uart, ir=ir, adc=adc, eeprom=eeprom_,
                  servo_model=servo_model, pose0=sched.path.pose0)
        return res.trace, sim.CoSimulated(true, res.path, servo_model)
    return sim.run_firmware(robot, sched, elf, servo_model, ir_events, uart_extra, eeprom, true,
                            run_at_s=run_at_s(robot) if run_at is None else run_at, runner=runner)
