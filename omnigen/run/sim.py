"""Firmware in the loop: the compiled ELF in simavr, its pins turned back into a driven path.

    robot + path -> schedule -> firmware ELF -> harness trace -> per-frame servo OCRs, motor
    counts, directions -> servo model + motor model + forward kinematics -> driven pose

`--model` produces the same per-frame commands from the bit-exact Python twin of the control
tick (omnigen.twin.control) instead of simavr; both go through the same physics
(omnigen.model.drive_model), so their driven paths must agree. The driven path is compared with the
planned path (nearest-point distance, as `omnigen schedule` does for its replay) and with the
original ideal path (departure).
"""
from __future__ import annotations

import copy
import hashlib
import math
import os
import shutil
import threading
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np

from ..model import drive_model, kinematics, physics, true_robot
from . import harness
from ..twin import settings
from ..plan import tables
from ..plan.compiled import compiled
from ..model.chassis import MODULES
from ..twin.control import run_frames
from ..errors import ParamError, UserError
from ..gen.generate import generated_files, write_generated
from ..plan.paths import distance_to_polyline
from ..resources import firmware_dir
from ..target import F_CPU_HZ, FRAME_S, SERVO_PRESCALER  # noqa: F401 - FRAME_S: sim.FRAME_S for callers
from .toolchain import compile_firmware

RUN_AT_S = 0.5                 # `run` goes over the UART here (after boot and its checks)
MARGIN_S = 1.0                 # simulated beyond the schedule's duration
SIDE_OF_MODULE = (0, 1, 0, 1)  # FL, FR, RL, RR -> left, right motor


COMPLETE_MM = 20.0          # a run this near the plan's length completed it...
COMPLETE_SHARE = 0.1        # ...or this share of it
MATCH_MM = 50.0             # the driven part: the plan up to its length (and the share) and this beyond


@dataclass(frozen=True)
class FrameCommands:
    """What the pins carry, frame by frame from the run's start (the idle frame before the
    first one with motor PWM)."""
    t_s: np.ndarray            # (F,) frame start, seconds from the first driven frame
    servo_ocr: np.ndarray      # (4, F)
    counts: np.ndarray         # (2, F) motor duty counts of 256, 0 = output off
    forward: np.ndarray        # (4, F) direction pins high


@dataclass(frozen=True)
class SimResult:
    source: str                            # "firmware" or "model"
    commands: FrameCommands
    path: drive_model.DrivenPath
    deviation_mm: np.ndarray               # driven pose -> planned path
    departure_mm: float                    # driven pose -> ideal path, max
    servo_error_ticks: np.ndarray          # (4, F) |OCR - float model at the commanded kappa|
    stops: list                            # [{"t_s", "latency_ms"}]
    duration_s: float
    trace: harness.Trace | None = None
    finished: bool = True                  # the schedule ran to its end within the simulated time
    twin: "FrameCommands | None" = None    # firmware runs: the bit-exact twin's frames, same sensor samples
    # With a true-robot file: at each sample, its pose's distance from the pose the robot
    # file's robot drives with the twin's commands (None without one)
    drift_mm: np.ndarray | None = None

    planned_mm: float = 0.0                # the schedule's length
    ir_abort: bool = False                 # the robot file's on_clear is "abort"
    deadband_residual_mm: float = 0.0      # driven path with the servo deadband vs without, max
    # the driven path's last pose against the plan's end: (distance mm, heading driven - planned °)
    end_error: tuple | None = None

    @property
    def driven_mm(self) -> float:
        return float(np.sum(np.hypot(np.diff(self.path.x_mm), np.diff(self.path.y_mm))))

    def completion(self) -> tuple[bool, str | None]:
        """(completed, why not): the run drove the plan's length (within COMPLETE_MM, or
        COMPLETE_SHARE of it: a true robot's wheels drive a few % more or less), else
        "obstacle" (held by one to the end of the simulation), "aborted" (an obstacle cleared
        with on_clear = abort ends the run), "timeout" (the simulation ended first), or
        "stopped" (it ended short for none of those)."""
        short = self.planned_mm - self.driven_mm > max(COMPLETE_MM, COMPLETE_SHARE * self.planned_mm)
        if self.finished and not (self.planned_mm and short):
            return True, None
        if any(s.get("cleared_t_s") is None for s in self.stops):
            return False, "obstacle"
        if self.stops and self.ir_abort:
            return False, "aborted"
        return False, "timeout" if not self.finished else "stopped"

    def report(self) -> dict:
        worst = int(np.argmax(self.deviation_mm))
        drift = {} if self.drift_mm is None else {
            "max_drift_mm": round(float(self.drift_mm.max()), 4),
            "end_drift_mm": round(float(self.drift_mm[-1]), 4),
        }
        completed, reason = self.completion()
        return {
            "completed": completed, "reason": reason,
            "driven_mm": round(self.driven_mm, 1), "planned_mm": round(self.planned_mm, 1),
            "max_deviation_mm": round(float(self.deviation_mm.max()), 4),
            "rms_deviation_mm": round(float(np.sqrt(np.mean(self.deviation_mm**2))), 4),
            "deadband_residual_mm": round(self.deadband_residual_mm, 4),
            "max_servo_error_ticks": round(float(np.max(self.servo_error_ticks)), 4),
            "max_slip_mm_s": round(float(np.max(self.path.slip_mm_s)), 4),
            "stops": self.stops,
            "duration_s": round(self.duration_s, 3),
            "finished": self.finished,
            # beyond the contract, for the human report
            "worst_point_mm": [round(float(self.path.x_mm[worst]), 1), round(float(self.path.y_mm[worst]), 1)],
            "departure_mm": round(self.departure_mm, 3),
            **drift,
            **({} if self.end_error is None else {"end_offset_mm": round(self.end_error[0], 3),
                                                  "end_heading_deg": round(self.end_error[1], 4)}),
        }


# ---- building the firmware for a robot and a path ------------------------------------------------
def firmware_for(robot, sched, source_name: str, build_root: str | Path = "build/sim") -> Path:
    """The ELF for this robot and schedule: generated and built into build/sim/<key>/ unless an
    identical one is there (key = hash of every generated file and every firmware source)."""
    files = generated_files(robot, source_name, sched)
    h = hashlib.sha256()
    for name in sorted(files):
        data = files[name]
        h.update(name.encode() + b"\0" + (data.encode() if isinstance(data, str) else data))
    for src in sorted(firmware_dir().rglob("*.[ch]")):
        h.update(str(src.relative_to(firmware_dir())).encode() + b"\0" + src.read_bytes())
    out = Path(build_root) / h.hexdigest()[:16]
    elf = out / "omnigen.elf"
    if not elf.exists():
        # built aside and renamed into place: a build of the same key running beside this one
        # (the test suite's workers) never sees a half-written directory
        tmp = out.with_name(f"{out.name}.tmp{os.getpid()}-{threading.get_ident()}")
        shutil.rmtree(tmp, ignore_errors=True)
        write_generated(files, tmp / "gen")
        compile_firmware(tmp / "gen", tmp)
        if out.exists() and not elf.exists():
            shutil.rmtree(out, ignore_errors=True)          # left by a build that was killed
        try:
            tmp.rename(out)
        except OSError:                                     # the other build won: the same files
            shutil.rmtree(tmp, ignore_errors=True)
    return elf


def with_presteer(robot, presteer_ms: float | None):
    if presteer_ms is None:
        return robot
    if not (math.isfinite(presteer_ms) and 0 <= presteer_ms <= 1000):
        raise UserError(f"--presteer-ms: out of range (got {presteer_ms!r}; expected 0..1000 ms)")
    return replace(robot, servo=replace(robot.servo, presteer_ms=presteer_ms))


# ---- reading the pins ----------------------------------------------------------------------------
def frames_from_trace(tr: harness.Trace) -> tuple[np.ndarray, FrameCommands]:
    """Per-frame commands from a harness trace (frames = servo channel 0's pulses)."""
    t0, _ = tr.servo[0]
    n = len(t0)
    ocr = np.zeros((4, n), dtype=np.int64)
    for ch, (t, width) in enumerate(tr.servo):
        idx = np.clip(np.searchsorted(t0, t + SERVO_PRESCALER * 4, side="right") - 1, 0, n - 1)
        ocr[ch, idx] = width // SERVO_PRESCALER - 1   # CPU cycles per servo timer tick
    counts = np.zeros((2, n), dtype=np.int64)
    for side, m in enumerate(tr.motor):
        idx = np.searchsorted(t0, m["t"])
        ok = (idx < n) & (t0[np.minimum(idx, n - 1)] == m["t"])
        pd = np.nan_to_num(m["pulse_duty"], nan=0.0)
        # A frame in which the tick stopped the motors carries a few PWM periods before the
        # stop: count it as off (its mean duty is a fraction of its last period's duty).
        on = (pd > 0) & (m["duty"] > pd / 2)
        counts[side, idx[ok]] = np.where(on, np.round(pd * 256), 0)[ok].astype(np.int64)
    forward = np.zeros((4, n), dtype=bool)
    probe_t = t0 + F_CPU_HZ // 1000          # the latch sets the pins at the frame's start
    for ch, events in enumerate(tr.dir):
        if events:
            et = np.array([e[0] for e in events])
            lv = np.array([e[1] for e in events], dtype=bool)
            k = np.searchsorted(et, probe_t, side="right") - 1
            forward[ch] = np.where(k >= 0, lv[np.maximum(k, 0)], False)
    return t0, FrameCommands(t0 / tr.freq_hz, ocr, counts, forward)


def true_path(robot, tr: harness.Trace, true=true_robot.IDEAL) -> drive_model.DrivenPath | None:
    """Where the true robot went over a whole session from power-on (point A at the origin,
    heading +x): the pins' frames through the drive model of `true`; None before the first
    servo frame."""
    if not len(tr.servo) or not len(tr.servo[0][0]):
        return None
    _, cmds = frames_from_trace(tr)
    return drive_commands(robot, cmds, drive_model.ServoModel.from_robot(robot), (0.0, 0.0, 0.0), true)


def true_pose(robot, tr: harness.Trace, true=true_robot.IDEAL) -> dict:
    """The true robot's pose at the session's last frame (true_path): x, y of point A in mm,
    heading in degrees (counter-clockwise from +x, unwrapped: turns count), its simulated time."""
    p = true_path(robot, tr, true)
    if p is None:
        return {"x_mm": 0.0, "y_mm": 0.0, "heading_deg": 0.0, "t_s": 0.0}
    heading = float(np.degrees(np.unwrap(p.theta_rad)[-1]))
    return {"x_mm": round(float(p.x_mm[-1]), 3), "y_mm": round(float(p.y_mm[-1]), 3),
            "heading_deg": round(heading, 4), "t_s": round(float(p.t_s[-1]), 4)}


class TruePose:
    """true_pose for a session that goes on: a disturbed true robot's frames are stepped once
    (omnigen.model.physics), not again at every question, so a `pose` late in a long session
    costs its new frames only. The session's last frame may still be growing (its PWM not all
    traced yet): it is stepped on a copy, for the answer alone."""

    def __init__(self, robot, true=true_robot.IDEAL):
        self.robot, self.true = robot, true
        self._phys = physics.Physics(robot, true, drive_model.ServoModel.from_robot(robot))
        self._done = 0                       # frames stepped for good

    def pose(self, tr: harness.Trace) -> dict:
        if not self.true.disturbed:          # the planner's model: the whole record, vectorised
            return true_pose(self.robot, tr, self.true)
        if not len(tr.servo) or not len(tr.servo[0][0]):
            return {"x_mm": 0.0, "y_mm": 0.0, "heading_deg": 0.0, "t_s": 0.0}
        _, cmds = frames_from_trace(tr)
        n = len(cmds.t_s)
        for j in range(self._done, n - 1):
            self._phys.step(cmds.servo_ocr[:, j], cmds.counts[:, j], cmds.forward[:, j], cmds.t_s[j])
        self._done = max(self._done, n - 1)
        samples, self._phys._samples = self._phys._samples, self._phys._samples[-1:]
        try:                                 # the copy without the path so far: O(1), not O(session)
            last = copy.deepcopy(self._phys)
        finally:
            self._phys._samples = samples
        p = last.step(cmds.servo_ocr[:, -1], cmds.counts[:, -1], cmds.forward[:, -1], cmds.t_s[-1])
        return {"x_mm": round(p.x_mm, 3), "y_mm": round(p.y_mm, 3), "heading_deg": round(math.degrees(p.theta_rad), 4),
                "t_s": round(p.t_s, 4)}


def _run_start(robot, counts: np.ndarray) -> int:
    """The frame of the run's first tick, servos still straight (the plan's chassis path starts
    there too): the settle frames (servos steering, motors off) come before the first frame
    with motor PWM, and that tick's frame before them."""
    settle = compiled(robot).config.settle_ticks
    on = np.flatnonzero(counts.sum(axis=0) > 0)
    if not len(on) or on[0] < settle + 1:
        raise UserError("sim: the run did not start as `run` starts it (got motor PWM too early or "
                        "never; expected the settle frames, then the motors)")
    return int(on[0]) - settle - 1


def _from(cmds: FrameCommands, start: int, stop: int | None = None) -> FrameCommands:
    sl = slice(start, stop)
    return FrameCommands(cmds.t_s[sl] - cmds.t_s[start], cmds.servo_ocr[:, sl], cmds.counts[:, sl],
                         cmds.forward[:, sl])


# ---- the physics and the comparison ----------------------------------------------------------------
def end_error(path: drive_model.DrivenPath, x_mm: float, y_mm: float, theta_rad: float) -> tuple[float, float]:
    """The driven path's last pose from a planned end pose: (distance mm, heading error °, in
    (-180, 180], counter-clockwise > 0)."""
    dth = (float(path.theta_rad[-1]) - theta_rad + math.pi) % (2 * math.pi) - math.pi
    return float(math.hypot(path.x_mm[-1] - x_mm, path.y_mm[-1] - y_mm)), math.degrees(dth)


@dataclass(frozen=True)
class CoSimulated:
    """A true robot whose path was stepped beside the firmware (omnigen.run.cosim): `driven`, the
    Physics path from power-on (times from power-on), with `servo_model`. drive_commands returns
    its part over the commands' frames instead of driving them again; asked for anything else
    (another servo model, exact servo angles) it drives `true` after the run, as without it.
    Every other attribute is the true robot's."""
    true: true_robot.TrueRobot
    driven: drive_model.DrivenPath
    servo_model: drive_model.ServoModel

    def __getattr__(self, name):
        if name.startswith("__") or name == "true":     # copy/pickle probes; `true` before it is set
            raise AttributeError(name)
        return getattr(self.true, name)

    def over(self, cmds: FrameCommands, t0_s: float) -> drive_model.DrivenPath:
        """The samples from the commands' first frame (at t0_s) to the end of their last, timed
        from t0_s as drive_commands' paths are."""
        p = self.driven
        eps = 1e-9
        k = (p.t_s >= t0_s - eps) & (p.t_s <= t0_s + float(cmds.t_s[-1]) + FRAME_S + eps)
        return drive_model.DrivenPath(p.t_s[k] - t0_s, p.x_mm[k], p.y_mm[k], p.theta_rad[k], p.servo_deg[:, k],
                                      p.wheel_speed_mm_s[:, k], p.slip_mm_s[k])


def drive_commands(robot, cmds: FrameCommands, servo_model, pose0, true=true_robot.IDEAL,
                   t0_s: float = 0.0, servo_deg=None) -> drive_model.DrivenPath:
    """The chassis path of the commands, on the true robot; t0_s = the simulated time of the
    run's first frame (the battery's clock); servo_deg: these angles instead of the pulses'.
    A true robot with disturbances (a floor, slip, yaw) goes through the disturbed forward model
    (omnigen.model.physics), stepped frame by frame; one without, through the planner's. A
    CoSimulated one has its path already (the pose0 it started from is its own)."""
    if isinstance(true, CoSimulated):
        if servo_deg is None and servo_model == true.servo_model:
            return true.over(cmds, t0_s)
        true = true.true
    if true.disturbed:
        if servo_deg is not None:
            raise ParamError("true", "exact servo angles are not modelled with disturbances (got a true robot "
                             "with disturbances and servo_deg; expected one or the other)")
        path, _ = physics.drive(robot, cmds.t_s, cmds.servo_ocr, cmds.counts, cmds.forward, servo_model, true,
                                pose0, t0_s)
        return path
    if servo_deg is None:
        servo_deg = drive_model.servo_physical_deg(robot, true, (cmds.servo_ocr + 1) * 0.5)
    wheel = drive_model.wheel_speed_mm_s(robot, true, cmds.counts, cmds.forward, t0_s + cmds.t_s)
    return drive_model.drive(robot, cmds.t_s, servo_deg, wheel, servo_model, pose0=pose0)


def _compare(robot, sched, cmds, kappa_q32, servo_model, source, stops, trace=None,
             finished=True, true=true_robot.IDEAL, t0_s: float = 0.0, reference=None,
             servo_deg=None) -> SimResult:
    """`reference`: the twin's commands for the same frames, the drift's reference (default:
    cmds, the twin's own in a model run). `servo_deg`: see drive_commands."""
    plan = sched.plan
    path = drive_commands(robot, cmds, servo_model, sched.path.pose0, true, t0_s, servo_deg)
    # what the servos' deadband alone costs, open loop: the same commands without it
    residual = 0.0
    if servo_model.deadband_deg > 0:
        free = drive_commands(robot, cmds, replace(servo_model, deadband_deg=0.0), sched.path.pose0, true, t0_s,
                              servo_deg)
        residual = float(np.max(np.hypot(path.x_mm - free.x_mm, path.y_mm - free.y_mm)))
    # The planned chassis path from where the run starts, servos straight at pose0, through the
    # slide of the first steering (planner.chassis_path) to the first node, to where the end's
    # straightening of the servos slides it back by the swing offset.
    x0, y0, _ = sched.path.pose0
    th, back = plan.heading_rad[-1], float(plan.limits.swing_offset_mm(plan.kappa_per_mm[-1]))
    ref_x = np.concatenate([[x0], plan.chassis_x_mm, [plan.chassis_x_mm[-1] + np.sin(th) * back]])
    ref_y = np.concatenate([[y0], plan.chassis_y_mm, [plan.chassis_y_mm[-1] - np.cos(th) * back]])
    end = end_error(path, float(ref_x[-1]), float(ref_y[-1]), float(th))     # the plan's end, all of it
    # over the driven part only: the plan up to where the run got (a run stopped short is
    # not measured against the rest, nor its end against the plan's end)
    driven = float(np.sum(np.hypot(np.diff(path.x_mm), np.diff(path.y_mm))))
    upto = int(np.searchsorted(plan.s_mm, driven * (1 + COMPLETE_SHARE) + MATCH_MM))
    if upto < len(plan.s_mm):
        ref_x, ref_y = ref_x[:upto + 2], ref_y[:upto + 2]
    dev = distance_to_polyline(path.x_mm, path.y_mm, ref_x, ref_y)
    dep = distance_to_polyline(path.x_mm, path.y_mm, plan.ideal.x_mm, plan.ideal.y_mm)
    ideal, _ = tables.ideal_ocr(robot, kappa_q32)
    err = np.abs(cmds.servo_ocr[:, :len(kappa_q32)] - ideal)
    drift = None
    if true.path is not None:                # a true-robot file was given, even an ideal one
        # where the robot file's robot is at each sample, running what the plan's twin commands:
        # corrections the firmware makes (EEPROM settings, the battery scale) count as such
        calibrated = drive_commands(robot, cmds if reference is None else reference, servo_model,
                                    sched.path.pose0)
        drift = np.hypot(path.x_mm - calibrated.x_mm, path.y_mm - calibrated.y_mm)
    return SimResult(source, cmds, path, dev, float(dep.max()), err, stops,
                     float(cmds.t_s[-1] + FRAME_S), trace, finished, drift_mm=drift,
                     planned_mm=float(sched.length_mm), ir_abort=robot.ir.on_clear == "abort",
                     deadband_residual_mm=residual,
                     end_error=end)


def model_commands(rb, sched, ir_by_tick=None, tail_frames: int = 0):
    """(FrameCommands from the run's start, kappa per frame) from the bit-exact twin of the
    compiled robot `rb` (a Robot is compiled); ir_by_tick(j) gives the IR bits its tick j sees
    (default: none). `tail_frames` more frames after the run's end hold its last one (servos as
    the end left them, motors off), as the firmware's idle frames do."""
    rb = compiled(rb)
    robot = rb.robot
    fr = run_frames(rb, sched.image, ir_by_tick)
    start = _run_start(rb, fr.counts)
    ocr, counts, fwd = fr.servo_ocr, fr.counts, fr.forward
    if tail_frames:
        ocr = np.concatenate([ocr, np.repeat(ocr[:, -1:], tail_frames, axis=1)], axis=1)
        counts = np.concatenate([counts, np.zeros((2, tail_frames), dtype=counts.dtype)], axis=1)
        fwd = np.concatenate([fwd, np.repeat(fwd[-1:], tail_frames)])
    n = ocr.shape[1]
    # the direction pins: the twin's direction, inverted where the robot file's motor is wired
    # reversed (the firmware's default motor_reversed settings)
    inverted = np.array([robot.modules[m].motor_reversed for m in MODULES])[:, None]
    cmds = FrameCommands(np.arange(n) * FRAME_S, ocr, counts, np.repeat(fwd[None, :], 4, axis=0) != inverted)
    return _from(cmds, start), fr.kappa_q32[start:]


def _comparison(sched, true=true_robot.IDEAL, t0_s: float = 0.0, reference=None):
    """How a schedule's driven path is measured, and how long after its end: a schedule may
    bring its own (a room's coverage schedule: by arc length, with the swept area, and the
    servos' straightening at the end: omnigen.plan.cover_schedule). Those do not drive a true robot."""
    own, tail = getattr(sched, "compare_driven", None), getattr(sched, "tail_frames", 0)
    if own is None:
        return partial(_compare, true=true, t0_s=t0_s, reference=reference), tail
    return partial(own, true=true, t0_s=t0_s), tail


def run_model(robot, sched, servo_model, true=true_robot.IDEAL, exact_servos: bool = False) -> SimResult:
    """The twin's commands through the physics, on the true robot `true`. On the battery's clock
    the twin's run starts at the first tick after `run` arrives, RUN_AT_S + a frame (the
    firmware's starts there too, give or take the phase of its frames). exact_servos: each
    frame's servos at the float model's angles for the curvature it commanded, not at its
    pulses' (what the servo PWM resolution and the tables' rounding cost, measured apart)."""
    compare, tail = _comparison(sched, true, RUN_AT_S + FRAME_S)
    cmds, kappa = model_commands(robot, sched, tail_frames=tail)
    if not exact_servos:
        return _planned(compare(robot, sched, cmds, kappa, servo_model, "model", []), sched)
    n = cmds.servo_ocr.shape[1]
    k = np.asarray(kappa[:n], dtype=float) / 2**32
    k = np.pad(k, (0, n - len(k)), mode="edge")           # the tail holds the last frame's
    servo_deg = kinematics.inverse(robot.geometry, k).servo_deg
    return _planned(compare(robot, sched, cmds, kappa, servo_model, "model", [], servo_deg=servo_deg), sched)


def _planned(res: SimResult, sched) -> SimResult:
    """A result whose comparison was a schedule's own (a room's) still knows the planned length."""
    return res if res.planned_mm else replace(res, planned_mm=float(sched.length_mm),
                                              ir_abort=res.ir_abort)


def run_firmware(robot, sched, elf, servo_model, ir_events=(), uart_extra=(), eeprom=None,
                 true=true_robot.IDEAL, run_at_s: float = RUN_AT_S, runner=None) -> SimResult:
    """Run the ELF: `run` at run_at_s, IR events [(t_s, sensor, level)], until the schedule's
    duration plus a margin (obstacle holds extend it). `sched` is the schedule the firmware
    runs: its built-in one, or the one stored in the `eeprom` image file (which the harness
    saves back at the end: pass a copy to keep the file). `true`: the true robot the pins
    drive; its battery reaches the firmware's ADC pin. `runner(elf, time_s, uart, ir, eeprom,
    adc)` -> (trace, the true robot to compare with): another way to run it (omnigen.run.cosim's
    co-simulation); default harness.run, then the pins driven through `true` afterwards."""
    hold_s = sum(max(0.0, robot.ir.clear_ms / 1000 + 0.5) for _, _, lv in ir_events
                 if lv == (0 if robot.ir.active_low else 1))
    time_s = run_at_s + sched.duration_s + MARGIN_S + hold_s + (max((t for t, _, _ in ir_events), default=0))
    ee_bytes = Path(eeprom).read_bytes() if eeprom is not None else None
    uart = [(run_at_s, b"run\n"), *uart_extra]
    adc = true_robot.adc_points(robot, true)
    if runner is None:
        tr = harness.run(elf, time_s, robot=robot, uart=uart, ir=list(ir_events), eeprom=eeprom, adc=adc)
    else:
        tr, true = runner(elf, time_s, uart, list(ir_events), eeprom, adc)
    if tr.resets:
        raise UserError(f"sim: the firmware reset during the run (got {tr.resets[0][1]} at "
                        f"{tr.resets[0][0] / F_CPU_HZ:.3f} s; expected none)")
    t0, cmds = frames_from_trace(tr)
    start = _run_start(robot, cmds.counts)
    stops = _stops(tr, robot, ir_events)
    # The twin sees the sensors as the firmware's ticks sample them (just after each frame's
    # start); its frames, and the curvature each one's servos were looked up for, are then the
    # firmware's (tests require the two command sequences to be equal).
    ir_by_tick = _ir_sampler(robot, ir_events, t0[start:] / tr.freq_hz) if ir_events else None
    model, kappa = model_commands(robot, sched, ir_by_tick=ir_by_tick)
    # An obstacle that never clears holds the run past the simulated time: the firmware's
    # frames end before the twin's, the run did not finish, and both are compared as far as
    # the firmware got.
    frames = len(cmds.t_s) - start
    finished = len(model.t_s) <= frames
    n = min(len(model.t_s), frames)
    compare, tail = _comparison(sched, true, float(t0[start] / tr.freq_hz), _from(model, 0, n))
    fw = _from(cmds, start, start + min(n + tail, frames) if finished else start + n)
    res = _planned(compare(robot, sched, fw, kappa[:n], servo_model, "firmware", stops, tr, finished), sched)
    if ee_bytes is not None:
        # the pulses against the trims in force: the EEPROM's settings, not the robot file's
        pulses_robot = settings.robot_in_force(robot, ee_bytes)
        ideal, _ = tables.ideal_ocr(pulses_robot, kappa[:n])
        res = replace(res, servo_error_ticks=np.abs(fw.servo_ocr[:, :len(kappa[:n])] - ideal))
    return replace(res, twin=_from(model, 0, n), ir_abort=robot.ir.on_clear == "abort")


def _ir_sampler(robot, ir_events, tick_t_s):
    """IR bits (bit i = module i sees an obstacle) at tick j, from the scenario's levels."""
    active = 0 if robot.ir.active_low else 1
    events = sorted(ir_events)
    sample_s = 100e-6                       # the tick reads the pins this soon after the frame starts

    def bits(j: int) -> int:
        if j >= len(tick_t_s):
            # beyond the simulated time (only a run still held there gets this far): clear, so
            # the twin's run ends; run_firmware compares no frame past the firmware's last
            return 0
        t = tick_t_s[j] + sample_s
        level = [1 - active] * 4
        for te, ch, lv in events:
            if te <= t:
                level[ch] = lv
        return sum(1 << ch for ch in range(4) if level[ch] == active)
    return bits


def _stops(tr: harness.Trace, robot, ir_events) -> list:
    """For each obstacle appearing: time, latency until the motor PWM stopped, and when that
    sensor read clear again (None: never, within the scenario)."""
    active = 0 if robot.ir.active_low else 1
    stops = []
    events = sorted(ir_events)
    for k, (t_s, sensor, level) in enumerate(events):
        if level != active:
            continue
        cleared = next((round(t, 4) for t, ch, lv in events[k + 1:] if ch == sensor and lv != active), None)
        t_cyc = int(round(t_s * F_CPU_HZ))
        m = tr.motor[0]
        # the first frame starting after the sensor went active whose PWM stops early
        for j in np.flatnonzero(m["t"] >= t_cyc):
            pd = 0.0 if np.isnan(m["pulse_duty"][j]) else m["pulse_duty"][j]
            if pd == 0 or m["duty"][j] <= pd / 2:
                # it ran high_cycles at duty pd in this frame before the stop
                ran = m["high"][j] / pd if pd > 0 else 0
                latency = (m["t"][j] + ran - t_cyc) / F_CPU_HZ
                stops.append({"t_s": round(t_s, 4), "latency_ms": round(latency * 1000, 3),
                              "cleared_t_s": cleared})
                break
    return stops


