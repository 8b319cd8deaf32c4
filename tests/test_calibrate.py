"""`omnigen calibrate servos|motors` (omnigen/commands/calibrate.py) and the motor calibration's
maths (omnigen/model/calibration.py): the twins of the live drive's arithmetic, the reconstruction of
a run from its status samples, the side weights and the solution; then the commands against the
compiled firmware in simavr on a pty — the interactive forms in a real terminal (tests/tmux.py),
the script forms as subprocesses — checked against what the pins did (the harness trace)."""
from __future__ import annotations

import json
import math
import re
import time

import numpy as np
import pytest
from conftest import REPO, assert_one_error_line, run_omnigen
from hypothesis import given
from hypothesis import settings as hsettings
from hypothesis import strategies as st
from test_link import harness_pty
from tmux import Terminal

from omnigen.gen import board
from omnigen.run import harness, sim
from omnigen.twin import kin, settings
from omnigen.model import kinematics
from omnigen.link import session as link
from omnigen.plan import paths, schedule, tables
from omnigen.model import calibration as C
from omnigen.model.chassis import MODULES
from omnigen.model.robot import load

ROBOT_FILE = REPO / "robots" / "zheng2013.toml"
ROBOT = load(ROBOT_FILE)
SPECS = settings.specs(ROBOT)
ID = {s.setting.key: s.id for s in SPECS}
CYCLES_PER_TICK = 8          # servo timer: 0.5 µs at 16 MHz


@pytest.fixture(scope="module")
def table():
    return tables.tables_for(ROBOT)


def omnigen(*args, timeout=180):
    return run_omnigen(*args, timeout=timeout)


# ---- the twins of the live drive ---------------------------------------------------------------------
def test_the_twins_agree_with_the_firmware_config():
    assert C.accel_q16(ROBOT.drive.accel_mm_s2) == board.accel_step_q16(ROBOT)
    assert C.step_q16(ROBOT.drive.max_speed_mm_s) == board.max_step_q16(ROBOT)
    assert C.kappa_q32(math.inf) == 0 and C.kappa_q32(-500) == -C.kappa_q32(500) == -round(2**32 / 500)
    assert C.status_v(C.step_q16(100)) == 100 and C.status_v(C.step_q16(120)) == 119     # truncated, as the C


def test_a_run_ramps_up_cruises_and_ramps_down():
    step, a = C.step_q16(100), C.accel_q16(200)
    speeds = C.run_speeds(step, a, 100)
    up = math.ceil(step / a)
    assert speeds[:up - 1] == [a * (k + 1) for k in range(up - 1)] and speeds[up - 1:100] == [step] * (101 - up)
    assert speeds[-1] == 0 and all(x > y for x, y in zip(speeds[100:], speeds[101:]))
    # ramps: v²/2a each way, the rest at speed
    assert C.commanded_mm(speeds) == pytest.approx(100 * step / 2**16, abs=step / 2**16)
    n = C.plan_ticks(step, a, 1000.0)
    assert abs(C.commanded_mm(C.run_speeds(step, a, n)) - 1000.0) <= step / 2**17


def test_reconstruct_pins_the_ticks_down_from_the_ramp_samples():
    step, a = C.step_q16(100), C.accel_q16(200)
    speeds = C.run_speeds(step, a, 300)
    t0 = 1000
    samples = [(t0 - 2, 0)] + [(t0 + k, C.status_v(s)) for k, s in enumerate(speeds) if k % 3 == 1] + \
              [(t0 + len(speeds) + 1, 0)]
    found = C.reconstruct(samples, step, a, range(t0 - 1, t0 + 3), range(t0 + 297, t0 + 304))
    assert [(r.start_tick, r.drive_ticks) for r in found] == [(t0, 300)]
    assert found[0].commanded_mm == C.commanded_mm(speeds)
    # no sample on the ramps: every start and stop in the windows fits
    cruise = [(t0 + k, C.status_v(s)) for k, s in enumerate(speeds) if 40 <= k <= 280 and k % 20 == 0]
    assert len(C.reconstruct(cruise, step, a, range(t0 - 1, t0 + 2), range(t0 + 299, t0 + 301))) == 6


def test_side_weights(table):
    assert C.side_weights(ROBOT, table, 0) == (0.5, 0.5)
    for r in (350, 500, 1000, 3000):
        wl, wr = C.side_weights(ROBOT, table, C.kappa_q32(r))
        assert wl < 0.5 < wr                                 # a left turn: the left side is inner, lighter
        assert C.side_weights(ROBOT, table, C.kappa_q32(-r)) == pytest.approx((wr, wl), abs=2e-4)
        assert wl + wr == pytest.approx(1.0, abs=2e-3)       # the firmware's ratios are the model's


@given(e_left=st.floats(0.8, 1.2), e_right=st.floats(0.8, 1.2), scrub=st.floats(0.9, 1.05),
       radius=st.sampled_from([400, 500, 800]))
@hsettings(max_examples=60, deadline=None)
def test_solve_recovers_the_side_factors_whatever_the_circles_lose(e_left, e_right, scrub, radius):
    tb = _TABLE
    w = [(0.5, 0.5), C.side_weights(ROBOT, tb, C.kappa_q32(radius)), C.side_weights(ROBOT, tb, C.kappa_q32(-radius))]
    f = [w[0][0] * e_left + w[0][1] * e_right] + [scrub * (x[0] * e_left + x[1] * e_right) for x in w[1:]]
    sol = C.solve(*f, *w)
    assert sol.e_left == pytest.approx(e_left, rel=1e-9) and sol.e_right == pytest.approx(e_right, rel=1e-9)
    assert sol.scrub == pytest.approx(scrub, rel=1e-9)


_TABLE = tables.tables_for(ROBOT)


def test_what_the_person_measures_becomes_the_arc():
    assert C.arc_mm(500, 0.0, 360) == pytest.approx(2 * math.pi * 500)
    assert C.arc_mm(-500, 12.0, 360) == pytest.approx(500 * (2 * math.pi + 2 * math.asin(12 / 1000)))
    assert C.arc_mm(500, -12.0, 360) < 2 * math.pi * 500
    assert C.arc_mm(400, 2 * 400 * math.sin(math.radians(45)), 90) == pytest.approx(400 * math.pi / 2)
    for bad in ((500, 600.0, 360), (400, 900.0, 90), (400, 0.0, 90)):
        with pytest.raises(Exception, match="measured_mm"):
            C.arc_mm(*bad)


def test_the_room_a_run_needs():
    # straight: the outline translates RUN_MARGIN times the distance
    assert C.space_needed_mm(ROBOT, math.inf, 1000.0) == pytest.approx(1250.0, abs=1e-6)
    # a full circle of 500 mm: twice the radius across, plus the outline swinging about it
    full = C.space_needed_mm(ROBOT, 500, 2 * math.pi * 500)
    assert 1000.0 < full < 1000.0 + 2 * 150
    assert C.space_needed_mm(ROBOT, -500, 2 * math.pi * 500) == pytest.approx(full, abs=0.5)
    assert C.space_needed_mm(ROBOT, 400, 400 * math.radians(30)) < full


# ---- on the simulated robot ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def elf():
    return sim.firmware_for(ROBOT, schedule.schedule_for(ROBOT, paths.line(150.0)), str(ROBOT_FILE))


class Robot:
    """A fresh simulated robot on a pty (blank EEPROM) with a trace of its pins."""

    def __init__(self, elf, tmp_path):
        self.trace_path = tmp_path / "trace.jsonl"
        self.sim = harness_pty(elf, tmp_path / "eeprom.bin", self.trace_path)
        self.port = self.sim.port

    def get(self, key: str) -> int:
        with link.Link(self.port) as ln:
            return ln.get_setting(SPECS[ID[key]])

    def trace(self) -> harness.Trace:
        """The pins' trace, once the simulation has ended."""
        self.sim.close()
        return harness.parse_trace(self.trace_path.read_text())


@pytest.fixture
def robot(elf, tmp_path):
    r = Robot(elf, tmp_path)
    yield r
    r.sim.close()


def wheel_travel_mm(tr) -> np.ndarray:
    """Each side's wheel travel the motor pins commanded (the model's speed at each frame's duty)."""
    _, cmds = sim.frames_from_trace(tr)
    sign = np.where(cmds.forward[[0, 1]], 1.0, -1.0)
    return (cmds.counts * sign).sum(axis=1) * ROBOT.motor.full_duty_speed_mm_s / 256 / 50


@pytest.mark.simavr
def test_a_run_commands_the_distance_the_pins_drive(robot, table):
    proc = omnigen("calibrate", "motors", "--port", robot.port, "--free-mm", "400", "--run", "straight",
                   "--distance-mm", "150", "--speed-mm-s", "120", "--json")
    assert proc.returncode == 0, proc.stderr
    straight = json.loads(proc.stdout)
    assert straight["spread_mm"] == 0 and abs(straight["commanded_mm"] - straight["planned_mm"]) <= 2 * 120 / 50
    proc = omnigen("calibrate", "motors", "--port", robot.port, "--free-mm", "2000", "--run", "left",
                   "--radius-mm", "400", "--turn-deg", "30", "--speed-mm-s", "120", "--json")
    assert proc.returncode == 0, proc.stderr
    left = json.loads(proc.stdout)
    assert left["kappa_q32"] == C.kappa_q32(400) and left["spread_mm"] == 0
    travel = wheel_travel_mm(robot.trace())
    _, ratio = kin.kin_lookup(table, [C.kappa_q32(400)])
    c = ratio[:, 0] / 2**14
    # per side: the straight run's distance plus the circle's times the side's ratio, to a
    # fraction of a duty count (the firmware's duty multiplier is exact to 2e-5)
    want = straight["commanded_mm"] + left["commanded_mm"] * c
    assert np.allclose(travel, want, atol=0.05 + 2e-4 * want), (travel, want)


@pytest.mark.simavr
def test_a_run_that_needs_more_room_is_refused_and_nothing_moves(robot):
    proc = omnigen("calibrate", "motors", "--port", robot.port, "--free-mm", "900")
    assert_one_error_line(proc, "--free-mm", "straight run needs 1250 mm", "nothing moved")
    proc = omnigen("calibrate", "motors", "--port", robot.port, "--free-mm", "800", "--run", "left")
    assert_one_error_line(proc, "--free-mm", "left run needs")
    proc = omnigen("calibrate", "motors", "--port", robot.port, "--free-mm", "5000", "--speed-mm-s", "200")
    assert_one_error_line(proc, "--speed-mm-s", "at most 120 mm/s")
    tr = robot.trace()
    assert all(not np.nan_to_num(m["pulse_duty"]).any() for m in tr.motor)
    assert {line.split()[0] for line in tr.lines()} <= {"sync", "ok", "version", "val"}


def _measures(setup_weights, commanded, e_left, e_right, radius, turn_deg):
    """What a tape would read after runs with sides at e times their commanded speed."""
    ws, wl, wr = setup_weights
    s = commanded[0] * (ws[0] * e_left + ws[1] * e_right)
    arcs = [commanded[1] * (wl[0] * e_left + wl[1] * e_right), commanded[2] * (wr[0] * e_left + wr[1] * e_right)]
    if turn_deg == 360:
        return [s] + [2 * radius * math.sin((a / radius - 2 * math.pi) / 2) for a in arcs]
    return [s] + [2 * radius * math.sin(a / radius / 2) for a in arcs]


@pytest.mark.simavr
def test_measured_distances_set_the_gains(robot, table):
    """No run: the plan's commanded distances (1000 mm, full circles of 500 mm at 100 mm/s)."""
    step, a = C.step_q16(100), C.accel_q16(200)
    commanded = [C.commanded_mm(C.run_speeds(step, a, C.plan_ticks(step, a, d)))
                 for d in (1000.0, 2 * math.pi * 500, 2 * math.pi * 500)]
    w = [(0.5, 0.5), C.side_weights(ROBOT, table, C.kappa_q32(500)), C.side_weights(ROBOT, table, C.kappa_q32(-500))]
    measured = [round(m, 2) for m in _measures(w, commanded, 0.96, 1.03, 500, 360)]
    proc = omnigen("calibrate", "motors", "--port", robot.port, "--measured-mm", ",".join(map(str, measured)),
                   "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["commanded_mm"] == pytest.approx(commanded)
    assert out["e_left"] == pytest.approx(0.96, abs=2e-4) and out["e_right"] == pytest.approx(1.03, abs=2e-4)
    assert robot.get("motor.left_gain") == round(out["e_left"] * 2**14)
    assert robot.get("motor.right_gain") == round(out["e_right"] * 2**14)
    # measures that would need gains the firmware does not take, or a gap longer than the
    # radius: refused, the gains as they were
    proc = omnigen("calibrate", "motors", "--port", robot.port, "--measured-mm", "100,0,0")
    assert_one_error_line(proc, "motor.left_gain: the measures give 0.0", "0.75 .. 1.25")
    proc = omnigen("calibrate", "motors", "--port", robot.port, "--measured-mm", "1000,900,-12")
    assert_one_error_line(proc, "--measured-mm (left circle)", "gap of 900 mm")
    assert robot.get("motor.left_gain") == round(out["e_left"] * 2**14)


@pytest.mark.simavr
def test_servo_trims_from_a_script(robot, table):
    proc = omnigen("calibrate", "servos", "--port", robot.port, "--set", "FL=+3.5", "--set", "rr=-1")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("FL  trim +0.0 µs -> +3.5 µs, straight-ahead pulse")
    assert lines[-1] == "stored in the robot's EEPROM (stg=ee)"
    assert robot.get("modules.FL.trim_us") == 1792 and robot.get("modules.RR.trim_us") == -512
    proc = omnigen("calibrate", "servos", "--port", robot.port, "--set", "FL=51")
    assert_one_error_line(proc, "--set FL=51", "-50 .. 50 µs")
    proc = omnigen("calibrate", "servos", "--port", robot.port, "--set", "FX=1")
    assert_one_error_line(proc, "--set", "MODULE=TRIM")
    shown = {m: float(re.search(r"-> ([0-9.]+) µs$", line).group(1)) for m, line in zip(("FL", "RR"), lines)}
    tr = robot.trace()
    for m, pulse in shown.items():
        _, width = tr.servo[MODULES.index(m)]
        assert width[-1] / CYCLES_PER_TICK * 0.5 == pulse          # the pins carry the pulse shown


@pytest.mark.simavr
def test_servo_trims_from_measured_angles(robot, table):
    """The trim that turns a wheel measured d degrees off straight ahead back: -d x us_per_deg,
    plus the output pulse's rounding of the straight-ahead pulse meant (whole ticks at the pins),
    to 1/512 µs: the wheel straight for the exact horn offset, not for its rounding."""
    us = ROBOT.servo.us_per_deg
    straight = kinematics.inverse(ROBOT.geometry, [0.0]).servo_deg[:, 0]
    meant = {m: ROBOT.servo.center_pulse_us + straight[i] * us for i, m in enumerate(MODULES)}
    out = {m: (int(kin.kin_lookup(table, [0])[0][i, 0]) + 1) * tables.TICK_US for i, m in enumerate(MODULES)}
    proc = omnigen("calibrate", "servos", "--port", robot.port, "--measured-deg", "FL=+3.015", "--measured-deg",
                   "RL=-1.2")
    assert proc.returncode == 0, proc.stderr
    for m, deg in (("FL", 3.015), ("RL", -1.2)):
        want = -deg * us + (out[m] - meant[m])
        assert abs(robot.get(f"modules.{m}.trim_us") / 512 - want) <= 1 / 1024, m
    assert robot.get("modules.FR.trim_us") == 0
    for bad, fragments in ((["--measured-deg", "FL=abc"], ("--measured-deg FL=abc", "degrees within ±45")),
                           (["--measured-deg", "XX=1"], ("--measured-deg", "MODULE=DEG")),
                           (["--measured-deg", "FL=1", "--set", "FR=1"], ("--measured-deg", "not with --set")),
                           (["--measured-deg", "FL=10"], ("--measured-deg FL=10", "-50 .. 50 µs", "horn"))):
        proc = omnigen("calibrate", "servos", "--port", robot.port, *bad)
        assert_one_error_line(proc, *fragments)
        assert "--set" not in proc.stderr or "not with --set" in proc.stderr     # the option typed, not another
    assert abs(robot.get("modules.FL.trim_us") / 512 - (-3.015 * us + out["FL"] - meant["FL"])) <= 1 / 1024


@pytest.mark.simavr
def test_the_servo_ui_jogs_saves_and_restores(robot):
    with Terminal("calibrate", "servos", "--port", robot.port) as term:
        term.wait_for("every wheel holds straight ahead")
        term.keys("Right", "Right", "Right")
        term.wait_for("FL trim +1.5 µs")
        term.keys("Down", "PageUp")
        screen = term.wait_for("FR trim +5.0 µs")
        assert re.search(r"> FR front right\s+\+5\.0 µs\*", screen)
        term.keys("s")
        term.wait_for("saved: FL +1.5 µs, FR +5.0 µs, RL +0.0 µs, RR +0.0 µs")
        shown = float(re.search(r"FL front left\s+\+1\.5 µs\s+([0-9.]+) µs", term.screen()).group(1))
        term.keys("q")
        assert term.exit_status() == 0
        assert "trims FL +1.5 µs, FR +5.0 µs" in term.screen()
    assert robot.get("modules.FL.trim_us") == 768 and robot.get("modules.FR.trim_us") == 2560
    with Terminal("calibrate", "servos", "--port", robot.port) as term:
        term.wait_for("every wheel holds straight ahead")
        term.keys("4", "Left", "Left")
        term.wait_for("RR trim -1.0 µs")
        term.keys("q")
        term.wait_for("unsaved trims: save them?")
        term.keys("n")
        assert term.exit_status() == 0
        assert "not saved: trims restored to FL +1.5 µs, FR +5.0 µs, RL +0.0 µs, RR +0.0 µs" in term.screen()
    assert robot.get("modules.RR.trim_us") == 0
    _, width = robot.trace().servo[0]
    assert width[-1] / CYCLES_PER_TICK * 0.5 == shown


@pytest.mark.simavr
def test_guided_motor_calibration_in_a_terminal(robot, table):
    """Three short runs; after each the tape's reading for sides at 0.97 and 1.02 times their
    commanded speed is typed in; the gains set are those the maths gives for what was typed."""
    e_left, e_right, radius = 0.97, 1.02, 400
    w = [(0.5, 0.5), C.side_weights(ROBOT, table, C.kappa_q32(radius)),
         C.side_weights(ROBOT, table, C.kappa_q32(-radius))]
    with Terminal("calibrate", "motors", "--port", robot.port, "--free-mm", "1000", "--distance-mm", "150",
                  "--radius-mm", str(radius), "--turn-deg", "30", "--speed-mm-s", "120") as term:
        term.wait_for("Ctrl-C stops the robot")
        commanded, measured = [], []
        for n, (wl, wr) in enumerate(w):
            term.wait_count("Enter: drive, q: quit", n + 1)
            term.keys("Enter")
            if n:                                   # a circle: the wheels steer, then the mark
                term.wait_count("mark the floor under A, then Enter: drive", n)
                term.keys("Enter")
            screen = term.wait_count("  commanded ", n + 1, timeout_s=30)
            c = float(re.findall(r"  commanded ([0-9.]+) mm", screen)[n])
            travelled = c * (wl * e_left + wr * e_right)
            m = round(travelled if n == 0 else 2 * radius * math.sin(travelled / radius / 2), 2)
            term.wait_for("(the chord), mm:" if n else "end position, mm:")
            term.line(str(m))
            commanded.append(c)
            measured.append(m)
        term.wait_for("[y/N]")
        term.line("y")
        assert term.exit_status(timeout_s=20) == 0
        screen = term.screen(history=True)
    assert "stored in the robot's EEPROM (stg=ee)" in screen
    assert commanded[0] == pytest.approx(150, abs=2.5)
    assert all(c == pytest.approx(radius * math.radians(30), abs=2.5) for c in commanded[1:])
    arcs = [measured[0], C.arc_mm(radius, measured[1], 30), C.arc_mm(-radius, measured[2], 30)]
    sol = C.solve(*(a / c for a, c in zip(arcs, commanded)), *w)
    assert sol.e_left == pytest.approx(e_left, abs=1e-3) and sol.e_right == pytest.approx(e_right, abs=1e-3)
    # the tool used the exact commanded distances, the screen shows them to 0.1 mm
    assert abs(robot.get("motor.left_gain") - round(sol.e_left * 2**14)) <= 8
    assert abs(robot.get("motor.right_gain") - round(sol.e_right * 2**14)) <= 8


def _wait_until_driving(trace_path, timeout_s: float = 60.0) -> None:
    """Until the pins' trace (flushed as the pty run goes) shows a motor's duty above 0."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for line in trace_path.read_text().splitlines():
            try:
                event = json.loads(line)
            except ValueError:
                continue                          # the line being written
            if event.get("ev") == "motor" and event.get("duty", 0) > 0:
                return
        time.sleep(0.1)
    raise AssertionError(f"the robot did not drive within {timeout_s} s")


@pytest.mark.simavr
def test_closing_the_terminal_mid_run_stops_the_robot(robot):
    """The deadman set to 30 s: the robot found idle right after was stopped by the tool."""
    assert omnigen("config", "--port", robot.port, "drive.drive_timeout_ms=30000").returncode == 0
    term = Terminal("calibrate", "motors", "--port", robot.port, "--free-mm", "2000", "--run", "straight")
    try:
        _wait_until_driving(robot.trace_path)     # started and driving (however long the start takes)
    finally:
        term.close()                              # SIGHUP
    end = time.monotonic() + 5
    while True:
        try:
            with link.Link(robot.port) as ln:
                st = ln.status()
            break
        except link.LinkError:
            assert time.monotonic() < end
            time.sleep(0.1)
    assert st["mode"] == "idle" and st["v"] == 0
    _, cmds = sim.frames_from_trace(robot.trace())
    assert cmds.counts[0].max() > 0               # it did drive before
