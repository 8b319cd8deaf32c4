"""Calibration, measured: the paper's spiral on a simulated robot that is not calibrated, before
and after `omnigen calibrate` calibrated it, and with its battery sagging.

The true robot (omnigen.model.true_robot) has servo horns off by +3/-2/+4/-1 degrees and motor sides
at 0.94/1.03 of the model's speed. A script calibrates it as a person would, against the
compiled firmware on a pty (the harness at PACE x real time, the commands timing the robot by
its simulated clock, with an EEPROM file and a trace of the pins): it reads each wheel's angle at straight ahead from the simulator (the drive model of
the true robot at the pulses the pins carry) and sets the trims (`omnigen calibrate servos
--set`), then drives the three motor runs (`omnigen calibrate motors --run ...`), answers the
tape-measure questions from the true pose the trace gives, and sets the gains (`--measured-mm
... --commanded-mm ...`). The spiral is then driven in the unpaced harness: with a blank EEPROM
(before), with the calibrated EEPROM (after), and by a firmware regenerated from a robot file
holding the exact true values (what calibration can at best reach). Last, an ideal robot whose
pack sags 12.6 -> 10.5 V over the spiral, with and without the firmware's compensation.

    python tools/calibration_measurement.py docs/bringup.md docs/figures    # make docs-bringup

tests/test_calibration_measurement.py runs `measure` and holds its targets (TARGETS).
"""
from __future__ import annotations

import contextlib
import io
import json
import math
import multiprocessing
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from omnigen.gen import doc_sections, plotting  # noqa: E402
from omnigen.model import drive_model, kinematics, true_robot
from omnigen.run import harness, sim
from omnigen.plan import schedule
from omnigen.model.chassis import MODULES  # noqa: E402
from omnigen.model.robot import load, parse  # noqa: E402

ROBOT_FILE = REPO / "robots" / "zheng2013.toml"
OFFSETS_DEG = {"FL": 3.0, "FR": -2.0, "RL": 4.0, "RR": -1.0}
GAINS = {"left": 0.94, "right": 1.03}
UNCALIBRATED = ("[servo_offset_deg]\n" + "".join(f"{m} = {v}\n" for m, v in OFFSETS_DEG.items())
                + "[motor_gain]\n" + "".join(f"{s} = {v}\n" for s, v in GAINS.items()))
# the motor runs: full circles of the default radius, at the robot's top speed (shorter in real time)
MOTOR_ARGS = ["--free-mm", "2000", "--speed-mm-s", "120"]
BATTERY_V = (12.6, 10.5)
BATTERY_SECTION = '[battery]\npin = "PF3"\ndivider = 3.0\nnominal_v = 12.6\ncutoff_v = 9.0\n'
# the targets: calibrated within 1.5 x the exact values' deviation and within 3 mm; the
# battery compensation removing 90 % of the uncompensated deviation
TARGETS = {"after_over_exact": 1.5, "after_mm": 3.0, "battery_removed": 0.90}


@dataclass
class Measurement:
    trims_us: dict[str, float]         # set by the calibration
    exact_trims_us: dict[str, float]   # what cancels the true offsets exactly
    residual_deg: dict[str, float]     # each wheel's true angle at straight ahead, calibrated
    measured_mm: list[float]           # the tape's answers: straight distance, left and right gap
    commanded_mm: list[float]
    gains: dict[str, float]            # set by the calibration
    dev_mm: dict[str, float]           # max deviation from the plan per run
    drift_mm: dict[str, float]         # max distance from the calibrated robot at the same time
    paths: dict[str, tuple[np.ndarray, np.ndarray]]
    seconds: float

    @property
    def after_over_exact(self) -> float:
        return self.dev_mm["after"] / self.dev_mm["exact"]

    @property
    def battery_removed(self) -> float:
        return 1.0 - self.dev_mm["battery, compensated"] / self.dev_mm["battery, uncompensated"]


# ---- the robot on a pty ---------------------------------------------------------------------------
# The pty sessions run at PACE x real time: the commands time the robot (settle waits, refreshes
# inside the deadman, a run's stop) by its simulated clock, read over the harness's control
# channel, so a faster pace, or a loaded machine running it slower, changes no timing the
# firmware sees. What the pace shortens is how late, in wall time, the host may be with a drive
# refresh (every 0.25 s): the first session sets the deadman to DEADMAN_MS, so that at this pace
# it allows 0.69 s of wall time, as the robot file's 1 s does at real time (the deadman bounds
# `drive` lines only; the spiral's stored run does not see it).
PACE = 4.0
DEADMAN_MS = 3000


class PtyRobot:
    """The firmware on a pty with an EEPROM file, for one session; `close()` returns its trace."""

    def __init__(self, elf: Path, eeprom: Path, trace: Path, robot):
        self.trace_path = trace
        self.control = harness.Control(elf, robot=robot, eeprom=eeprom, pty=True, trace=trace,
                                       build_dir=REPO / "build", args=["--pace", f"{PACE:g}"])
        self.port = self.control.pty
        if not (self.port or "").startswith("/dev/"):
            self.control.close()
            raise RuntimeError(f"the harness gave no pty (got {self.port!r})")

    def omnigen(self, *args: str) -> str:
        """`omnigen ARGS --port PTY` in this process, timing the robot by its simulated clock."""
        from omnigen import cli
        from omnigen.link.session import robot_clock
        out, err = io.StringIO(), io.StringIO()
        with robot_clock(self.control.clock()), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            status = cli.main([*args, "--port", self.port])
        if status != 0:
            raise RuntimeError(f"omnigen {' '.join(args)}: {err.getvalue().strip()}")
        return out.getvalue()

    def close(self) -> harness.Trace:
        self.control.close()            # `quit`: the harness saves its EEPROM and trace, then exits
        return harness.parse_trace(self.trace_path.read_text())


def session(elf, eeprom, work: Path, robot, *commands) -> tuple[list[str], harness.Trace]:
    """Start the robot (power-on: A at the origin, heading +x), run the commands, stop it."""
    rb = PtyRobot(elf, eeprom, work / "trace.jsonl", robot)
    try:
        out = [rb.omnigen(*c) for c in commands]
    finally:
        tr = rb.close()
    return out, tr


SUBSTEPS = 10        # drive_model.drive's samples per frame


# ---- the calibration, as a person would do it -----------------------------------------------------
def wheel_off_straight_deg(robot, true, tr: harness.Trace) -> np.ndarray:
    """How far each wheel points off straight ahead at the session's last frame, the firmware
    holding it straight (the protractor's reading against the chassis' axis)."""
    _, cmds = sim.frames_from_trace(tr)
    seen = drive_model.servo_physical_deg(robot, true, (cmds.servo_ocr[:, -1:] + 1) * 0.5)[:, 0]
    return seen - kinematics.inverse(robot.geometry, [0.0]).servo_deg[:, 0]


def tape_reading_mm(robot, true, tr: harness.Trace, run: str) -> float:
    """What the prompt asks after the run, from the mark put down once the wheels had steered
    (the frame the motors start): the straight distance, or the signed gap from the mark to A's
    end position (+ past the start along the circle's way)."""
    _, cmds = sim.frames_from_trace(tr)
    mark = int(np.flatnonzero(cmds.counts.sum(axis=0) > 0)[0])
    p = sim.true_path(robot, tr, true)     # what `omnigen sim --pty --control` answers `pose` from
    i = mark * SUBSTEPS
    dx, dy = p.x_mm[-1] - p.x_mm[i], p.y_mm[-1] - p.y_mm[i]
    if run == "straight":
        return float(math.hypot(dx, dy))
    turned = abs(float(np.unwrap(p.theta_rad[i:])[-1] - p.theta_rad[i]))
    return (1.0 if turned > 2 * math.pi else -1.0) * float(math.hypot(dx, dy))


def calibrate(robot, true, elf: Path, eeprom: Path, work: Path):
    """Servo trims, then motor gains; every step one command of a person's session."""
    _, tr = session(elf, eeprom, work, robot, ("config", f"drive.drive_timeout_ms={DEADMAN_MS}"))
    seen = wheel_off_straight_deg(robot, true, tr)
    measured_deg = [a for i, m in enumerate(MODULES) for a in ("--measured-deg", f"{m}={seen[i]:+.4f}")]
    (out,), tr = session(elf, eeprom, work, robot, ("calibrate", "servos", *measured_deg))
    trims = {line[:2]: float(line.split("-> ")[1].split(" µs")[0]) for line in out.splitlines() if "trim" in line}
    residual = dict(zip(MODULES, map(float, wheel_off_straight_deg(robot, true, tr))))
    measured, commanded = [], []
    for run in ("straight", "left", "right"):
        (out,), tr = session(elf, eeprom, work, robot, ("calibrate", "motors", *MOTOR_ARGS, "--run", run, "--json"))
        commanded.append(json.loads(out)["commanded_mm"])
        measured.append(round(tape_reading_mm(robot, true, tr, run), 3))
    (out,), _ = session(elf, eeprom, work, robot,
                        ("calibrate", "motors", *MOTOR_ARGS, "--measured-mm", ",".join(map(str, measured)),
                         "--commanded-mm", ",".join(map(str, commanded)), "--yes", "--json"))
    sol = json.loads(out)
    return trims, residual, measured, commanded, {"left": sol["e_left"], "right": sol["e_right"]}


# ---- the robot files: exact values, a battery ----------------------------------------------------
def exact_robot(text: str):
    """The robot file regenerated with the true robot's values: trims cancelling the horn
    offsets, the sides' gains."""
    us = load(ROBOT_FILE).servo.us_per_deg
    for m, off in OFFSETS_DEG.items():
        text = text.replace(f"[modules.{m}]\ntrim_us = 0.0", f"[modules.{m}]\ntrim_us = {-off * us!r}")
    gains = f"left_gain = {GAINS['left']}\nright_gain = {GAINS['right']}\n"
    text = text.replace("max_wheel_speed_mm_s = 200.0", "max_wheel_speed_mm_s = 200.0\n" + gains.rstrip())
    return parse(text, "exact.toml")


def spiral_run(physics_robot, robot, true, eeprom: Path | None, work: Path, name: str):
    """The default spiral built into a firmware for `robot`, driven in the unpaced harness; the
    pins through the drive model of `true`, a true robot relative to `physics_robot` (the robot
    file the true robot was described against)."""
    sched = schedule.schedule_for(robot, schedule.default_path(robot))
    elf = sim.firmware_for(robot, sched, f"{name}.toml")
    ee = None
    if eeprom is not None:
        ee = work / f"{name}.eeprom.bin"
        shutil.copyfile(eeprom, ee)        # the harness writes the image back at the end
    res = sim.run_firmware(physics_robot, sched, elf, drive_model.ServoModel.from_robot(robot), eeprom=ee,
                           true=true)
    return res


def measure(work: Path) -> tuple[Measurement, schedule.Schedule]:
    t0 = time.perf_counter()
    work.mkdir(parents=True, exist_ok=True)
    text = ROBOT_FILE.read_text()
    robot = load(ROBOT_FILE)
    true = true_robot.parse(UNCALIBRATED, "uncalibrated.toml")
    sched = schedule.schedule_for(robot, schedule.default_path(robot))
    elf = sim.firmware_for(robot, sched, str(ROBOT_FILE))
    eeprom = work / "eeprom.bin"
    eeprom.unlink(missing_ok=True)               # a blank EEPROM: the robot as flashed
    battery_robot = parse(text + "\n" + BATTERY_SECTION, "battery.toml")
    end_s = sim.RUN_AT_S + sched.duration_s
    sag = true_robot.parse(f"[battery]\nvoltage_v = [[0, {BATTERY_V[0]}], [{end_s:.1f}, {BATTERY_V[1]}]]\n",
                           "sag.toml")
    uncompensated = parse(text + "\n" + BATTERY_SECTION + "compensate = false\n", "battery-off.toml")
    # The runs that need no calibration, unpaced, while the paced pty sessions of the calibration
    # wait on the clock (one at a time: the pty's pacing keeps a core of its own)
    independent = {"before": (robot, robot, true, "before"), "exact": (robot, exact_robot(text), true, "exact"),
                   "battery, uncompensated": (battery_robot, uncompensated, sag, "battery-off"),
                   "battery, compensated": (battery_robot, battery_robot, sag, "battery")}
    # in a process of their own: the commands of the calibration run in this one, and a thread
    # beside them would make them late (the interpreter's lock) by a multiple of the pace
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("fork")) as pool:
        pending = {k: pool.submit(spiral_run, phys, rob, tr, None, work, name)
                   for k, (phys, rob, tr, name) in independent.items()}
        trims, residual, measured, commanded, gains = calibrate(robot, true, elf, eeprom, work)
        after = spiral_run(robot, robot, true, eeprom, work, "after")
        done = {k: f.result() for k, f in pending.items()}
    runs = {"before": done["before"], "after": after, "exact": done["exact"],
            "battery, uncompensated": done["battery, uncompensated"],
            "battery, compensated": done["battery, compensated"]}
    reports = {k: r.report() for k, r in runs.items()}
    us = robot.servo.us_per_deg
    return Measurement(
        trims, {m: -v * us for m, v in OFFSETS_DEG.items()}, residual, measured, commanded, gains,
        {k: r["max_deviation_mm"] for k, r in reports.items()},
        {k: r["max_drift_mm"] for k, r in reports.items()},
        {k: (r.path.x_mm, r.path.y_mm) for k, r in runs.items()}, time.perf_counter() - t0), sched


# ---- the generated section -----------------------------------------------------------------------
BEGIN = "<!-- BEGIN GENERATED: calibration measurement -->"
END = "<!-- END GENERATED: calibration measurement -->"
FIGURE = "calibration_spiral.png"


def section(m: Measurement, sched) -> str:
    trims = ", ".join(f"{k} {m.trims_us[k]:+.3f} µs (exact {m.exact_trims_us[k]:+.3f})" for k in MODULES)
    residual = ", ".join(f"{k} {v:+.4f}°" for k, v in m.residual_deg.items())
    runs = ", ".join(f"{n} {c:.1f} mm" for n, c in zip(("straight", "left", "right"), m.commanded_mm))
    rows = [
        ("before: blank EEPROM (the robot file's values)", "before"),
        ("after `omnigen calibrate` (its EEPROM)", "after"),
        ("a firmware regenerated with the exact true values", "exact"),
        (f"battery {BATTERY_V[0]} → {BATTERY_V[1]} V, `battery.compensate = false`", "battery, uncompensated"),
        (f"battery {BATTERY_V[0]} → {BATTERY_V[1]} V, compensated", "battery, compensated"),
    ]
    table = "\n".join(f"| {label} | {m.dev_mm[k]:.2f} | {m.drift_mm[k]:.1f} |" for label, k in rows)
    return f"""
The true robot: servo horns {', '.join(f'{k} {v:+g}°' for k, v in OFFSETS_DEG.items())}, motor sides
left {GAINS['left']} and right {GAINS['right']} of the model's speed. The paper's spiral (the default
path, {sched.plan.length_mm / 1000:.1f} m in {sched.duration_s:.0f} s) driven by the compiled firmware in simavr:

| run | max deviation from the plan, mm | max drift from the calibrated robot, mm |
|---|---|---|
{table}

- Calibrated within {m.after_over_exact:.2f} × the exact values' deviation (target ≤
  {TARGETS['after_over_exact']:g} ×, and ≤ {TARGETS['after_mm']:g} mm); the battery compensation removes
  {100 * m.battery_removed:.1f} % of the uncompensated deviation (target ≥ {100 * TARGETS['battery_removed']:g} %).
- Trims set: {trims}; each wheel then points {residual} at straight ahead.
- Motor runs (`{' '.join(MOTOR_ARGS)}`): commanded {runs}; the tape read
  {m.measured_mm[0]:.2f} mm, gaps {m.measured_mm[1]:+.2f} and {m.measured_mm[2]:+.2f} mm; gains set
  left {m.gains['left']:.5f}, right {m.gains['right']:.5f} (true {GAINS['left']}, {GAINS['right']}).
- The drift is the distance to where the robot file's robot running the same firmware would be at
  the same instant: before calibration the spiral is driven 6 % slow on one side and the wheels
  crabbing, so the nearest-point deviation saturates near half the spiral's spacing while the
  drift keeps growing.
- Reproduce: `make docs-bringup` (`python tools/calibration_measurement.py docs/bringup.md
  docs/figures`, under a minute: the pty sessions run at {PACE:g} × real time, the commands
  timing the robot by its simulated clock); the targets are held by
  tests/test_calibration_measurement.py.

![the spiral before and after calibration](figures/{FIGURE})

"""


def main(doc: str, fig_dir: str) -> None:
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        m, sched = measure(Path(tmp))
    doc_sections.rewrite(doc, lambda text: doc_sections.replace_section(text, BEGIN, END, section(m, sched), doc))
    Path(fig_dir, FIGURE).write_bytes(plotting.calibration_png(sched, m.paths, m.dev_mm))


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit("usage: python tools/calibration_measurement.py docs/bringup.md docs/figures")
    main(*sys.argv[1:])
