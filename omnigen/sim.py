"""Firmware in the loop: the compiled ELF in simavr, its pins turned back into a driven path.

    robot + path -> schedule -> firmware ELF -> harness trace -> per-frame servo OCRs, motor
    counts, directions -> servo model + motor model + forward kinematics -> driven pose

`--model` produces the same per-frame commands from the bit-exact Python twin of the control
tick (omnigen.control_model) instead of simavr; both go through the same physics
(omnigen.drive_model), so their driven paths must agree. The driven path is compared with the
planned path (nearest-point distance, as `omnigen schedule` does for its replay) and with the
original ideal path (departure).
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import drive_model, harness, kinematics, tables
from .errors import UserError
from .paths import distance_to_polyline
from .resources import firmware_dir

F_CPU_HZ = 16_000_000
FRAME_S = 0.02
CYCLES_PER_TICK = 8            # servo timer: prescaler 8
RUN_AT_S = 0.5                 # `run` goes over the UART here (after boot and its checks)
MARGIN_S = 1.0                 # simulated beyond the schedule's duration
SIDE_OF_MODULE = (0, 1, 0, 1)  # FL, FR, RL, RR -> left, right motor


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

    def report(self) -> dict:
        worst = int(np.argmax(self.deviation_mm))
        return {
            "max_deviation_mm": round(float(self.deviation_mm.max()), 4),
            "rms_deviation_mm": round(float(np.sqrt(np.mean(self.deviation_mm**2))), 4),
            "max_servo_error_ticks": round(float(np.max(self.servo_error_ticks)), 4),
            "max_slip_mm_s": round(float(np.max(self.path.slip_mm_s)), 4),
            "stops": self.stops,
            "duration_s": round(self.duration_s, 3),
            "finished": self.finished,
            # beyond the contract, for the human report
            "worst_point_mm": [round(float(self.path.x_mm[worst]), 1), round(float(self.path.y_mm[worst]), 1)],
            "departure_mm": round(self.departure_mm, 3),
        }


# ---- building the firmware for a robot and a path ------------------------------------------------
def firmware_for(robot, sched, source_name: str, build_root: str | Path = "build/sim") -> Path:
    """The ELF for this robot and schedule: generated and built into build/sim/<key>/ unless an
    identical one is there (key = hash of every generated file and every firmware source)."""
    from .toolchain import compile_firmware
    from .generate import generated_files, write_generated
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
        write_generated(files, out / "gen")
        compile_firmware(out / "gen", out)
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
        idx = np.clip(np.searchsorted(t0, t + CYCLES_PER_TICK * 4, side="right") - 1, 0, n - 1)
        ocr[ch, idx] = width // CYCLES_PER_TICK - 1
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


def _run_start(robot, counts: np.ndarray) -> int:
    """The frame of the run's first tick, servos still straight (the plan's chassis path starts
    there too): the settle frames (servos steering, motors off) come before the first frame
    with motor PWM, and that tick's frame before them."""
    from .board import config_context
    settle = config_context(robot, "sim")["settle_ticks"]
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
def drive_commands(robot, cmds: FrameCommands, servo_model, pose0, servo_deg=None) -> drive_model.DrivenPath:
    """The driven path for the frames' commands (servo_deg: angles instead of the pulses')."""
    if servo_deg is None:
        pulse_us = (cmds.servo_ocr + 1) * 0.5
        servo_deg = np.stack([kinematics.servo_deg_from_pulse_us(robot, m, pulse_us[i])
                              for i, m in enumerate(kinematics.MODULES)])
    side = np.array(SIDE_OF_MODULE)
    wheel = robot.motor.full_duty_speed_mm_s * cmds.counts[side] / 256.0 * np.where(cmds.forward, 1.0, -1.0)
    return drive_model.drive(robot, cmds.t_s, servo_deg, wheel, servo_model, pose0=pose0)


def _compare(robot, sched, cmds, kappa_q32, servo_model, source, stops, trace=None,
             finished=True, servo_deg=None) -> SimResult:
    plan = sched.plan
    path = drive_commands(robot, cmds, servo_model, sched.path.pose0, servo_deg)
    # The planned chassis path from where the run starts, servos straight at pose0, through the
    # slide of the first steering (planner.chassis_path) to the first node, to where the end's
    # straightening of the servos slides it back by the swing offset.
    x0, y0, _ = sched.path.pose0
    th, back = plan.heading_rad[-1], float(plan.limits.swing_offset_mm(plan.kappa_per_mm[-1]))
    ref_x = np.concatenate([[x0], plan.chassis_x_mm, [plan.chassis_x_mm[-1] + np.sin(th) * back]])
    ref_y = np.concatenate([[y0], plan.chassis_y_mm, [plan.chassis_y_mm[-1] - np.cos(th) * back]])
    dev = distance_to_polyline(path.x_mm, path.y_mm, ref_x, ref_y)
    dep = distance_to_polyline(path.x_mm, path.y_mm, plan.ideal.x_mm, plan.ideal.y_mm)
    ideal, _ = tables.ideal_ocr(robot, kappa_q32)
    err = np.abs(cmds.servo_ocr[:, :len(kappa_q32)] - ideal)
    return SimResult(source, cmds, path, dev, float(dep.max()), err, stops,
                     float(cmds.t_s[-1] + FRAME_S), trace, finished)


def model_commands(robot, sched, table=None, ir_by_tick=None):
    """(FrameCommands from the run's start, kappa per frame) from the bit-exact twin;
    ir_by_tick(j) gives the IR bits its tick j sees (default: none)."""
    from .control_model import RunModel
    table = table or tables.tables_for(robot)
    fr = RunModel(robot, table, sched.image).frames(ir_by_tick)
    start = _run_start(robot, fr.counts)
    n = fr.servo_ocr.shape[1]
    cmds = FrameCommands(np.arange(n) * FRAME_S, fr.servo_ocr, fr.counts,
                         np.repeat(fr.forward[None, :], 4, axis=0))
    return _from(cmds, start), fr.kappa_q32[start:]


def run_model(robot, sched, servo_model, exact_servos: bool = False) -> SimResult:
    """The bit-exact twin's frames through the physics. exact_servos: each frame's servos at
    the float model's angles for the curvature it commanded, not at its pulses' (what the
    servo PWM resolution and the tables' rounding cost, measured apart)."""
    cmds, kappa = model_commands(robot, sched)
    servo_deg = None
    if exact_servos:
        n = cmds.servo_ocr.shape[1]
        k = np.zeros(n)
        k[:min(n, len(kappa))] = np.asarray(kappa[:n], dtype=float) / 2**32
        servo_deg = kinematics.inverse(robot.geometry, k).servo_deg
    return _compare(robot, sched, cmds, kappa, servo_model, "model", [], servo_deg=servo_deg)


def run_firmware(robot, sched, elf, servo_model, ir_events=(), uart_extra=(), eeprom=None) -> SimResult:
    """Run the ELF: `run` at RUN_AT_S, IR events [(t_s, sensor, level)], until the schedule's
    duration plus a margin (obstacle holds extend it). `sched` is the schedule the firmware
    runs: its built-in one, or the one stored in the `eeprom` image file."""
    hold_s = sum(max(0.0, robot.ir.clear_ms / 1000 + 0.5) for _, _, lv in ir_events
                 if lv == (0 if robot.ir.active_low else 1))
    time_s = RUN_AT_S + sched.duration_s + MARGIN_S + hold_s + (max((t for t, _, _ in ir_events), default=0))
    tr = harness.run(elf, time_s, robot=robot, uart=[(RUN_AT_S, b"run\n"), *uart_extra], ir=list(ir_events),
                     eeprom=eeprom)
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
    fw = _from(cmds, start, start + n)
    res = _compare(robot, sched, fw, kappa[:n], servo_model, "firmware", stops, tr, finished)
    return replace(res, twin=_from(model, 0, n))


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


# ---- plot --------------------------------------------------------------------------------------------
def plot_png(results: list[SimResult], sched) -> bytes:
    """Ideal, planned and driven paths; servo angles and wheel speeds over time, as PNG bytes.
    The rear servos mirror the front ones (RL = -FL, RR = -FR) and each side's wheels share a
    speed (FL with RL, FR with RR): colour tells the module, line style front (solid, wide)
    from rear (dashed, on top), so coinciding curves stay distinguishable. Legends sit
    outside the axes."""
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 9.5))
    grid = fig.add_gridspec(4, 2, height_ratios=[3.2, 3.2, 1.3, 1.3])
    ax_ideal = fig.add_subplot(grid[0:2, 0])
    ax_driven = fig.add_subplot(grid[0:2, 1])
    ax_servo = fig.add_subplot(grid[2, :])
    ax_speed = fig.add_subplot(grid[3, :], sharex=ax_servo)
    plan, ideal = sched.plan, sched.plan.ideal
    ax_ideal.plot(ideal.x_mm, ideal.y_mm, "k-", lw=1, label="ideal path")
    ax_ideal.plot(plan.chassis_x_mm, plan.chassis_y_mm, "b--", lw=1, label=f"planned ({plan.planner})")
    ax_ideal.set_title("(a) ideal and planned path")
    ax_driven.plot(plan.chassis_x_mm, plan.chassis_y_mm, "b-", lw=2.5, alpha=0.25, label="planned")
    for res, style in zip(results, ("r-", "g--", "m:")):
        r = res.report()
        ax_driven.plot(res.path.x_mm, res.path.y_mm, style, lw=0.9,
                       label=f"driven, {res.source} (max dev {r['max_deviation_mm']:.2f} mm)")
    ax_driven.set_title("(b) driven by the simulated firmware")
    for ax in (ax_ideal, ax_driven):
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x, mm")
        ax.set_ylabel("y, mm")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=2, frameon=False)
    res = results[0]
    t = res.path.t_s
    style = {"FL": ("tab:blue", "-", 2.2), "RL": ("tab:cyan", "--", 1.0),
             "FR": ("tab:red", "-", 2.2), "RR": ("tab:orange", "--", 1.0)}
    for i, m in enumerate(kinematics.MODULES):
        colour, ls, lw = style[m]
        ax_servo.plot(t, res.path.servo_deg[i], color=colour, ls=ls, lw=lw, label=m)
        ax_speed.plot(t, res.path.wheel_speed_mm_s[i], color=colour, ls=ls, lw=lw, label=m)
    ax_servo.set_ylabel("servo, deg")
    ax_speed.set_ylabel("wheel speed, mm/s")
    ax_speed.set_xlabel(f"time, s ({res.source}; front wheels solid, rear dashed)")
    for ax in (ax_servo, ax_speed):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.005, 0.5), frameon=False)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()
