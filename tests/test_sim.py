"""Firmware in the loop: the compiled ELF in simavr against the float model and the plan."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import numpy as np
import procs
import pytest
import serial
from conftest import assert_one_error_line, run_omnigen

from omnigen.model import drive_model, kinematics
from omnigen.run import harness, sim
from omnigen.plan import paths, schedule, tables
from omnigen.model.robot import load

pytestmark = pytest.mark.simavr

ROBOT = load("robots/zheng2013.toml")
# `run` steers the servos to the start's curvature before the motors go (docs/sim.md)
SETTLE_S = math.ceil((ROBOT.servo.dead_time_ms / 1000 + 2 * ROBOT.servo.max_deg / ROBOT.servo.slew_deg_per_s)
                     * 50) / 50
IDEAL = drive_model.ServoModel.ideal()
SLEW = drive_model.ServoModel.from_robot(ROBOT)


@pytest.fixture(scope="module")
def spiral():
    sched = schedule.schedule_for(ROBOT, schedule.default_path(ROBOT))
    return sched, sim.firmware_for(ROBOT, sched, "robots/zheng2013.toml")


@pytest.fixture(scope="module")
def lane():
    sched = schedule.schedule_for(ROBOT, paths.lane_change(300.0, 1500.0))
    return sched, sim.firmware_for(ROBOT, sched, "robots/zheng2013.toml")


def test_firmware_and_twin_command_the_same_frames(lane):
    sched, elf = lane
    fw = sim.run_firmware(ROBOT, sched, elf, IDEAL)
    mo = sim.run_model(ROBOT, sched, IDEAL)
    assert fw.commands.servo_ocr.shape == mo.commands.servo_ocr.shape
    np.testing.assert_array_equal(fw.commands.servo_ocr, mo.commands.servo_ocr)
    np.testing.assert_array_equal(fw.commands.counts, mo.commands.counts)
    on = fw.commands.counts[np.array(sim.SIDE_OF_MODULE)] > 0      # direction matters while driven
    np.testing.assert_array_equal(fw.commands.forward[on], mo.commands.forward[on])
    assert fw.report()["max_servo_error_ticks"] <= 1.0


def test_spiral_firmware_vs_model_and_bounds(spiral):
    sched, elf = spiral
    fw = sim.run_firmware(ROBOT, sched, elf, IDEAL)
    mo = sim.run_model(ROBOT, sched, IDEAL)
    gap = np.hypot(fw.path.x_mm - mo.path.x_mm, fw.path.y_mm - mo.path.y_mm)
    assert gap.max() <= 0.1
    rep = fw.report()
    print("spiral, ideal servos:", json.dumps(rep))
    assert rep["max_servo_error_ticks"] <= 1.0
    assert rep["duration_s"] == pytest.approx(SETTLE_S + sched.duration_s, abs=0.05)


def test_spiral_with_the_servo_slew_model(spiral):
    # docs/sim.md's bound: the paper's spiral with the robot file's servo model, <= 5 mm.
    sched, elf = spiral
    rep = sim.run_firmware(ROBOT, sched, elf, SLEW).report()
    print("spiral, robot servo model:", json.dumps(rep))
    assert rep["max_servo_error_ticks"] <= 1.0
    assert rep["max_deviation_mm"] <= 5.0


def test_presteer_lowers_the_deviation_under_the_slew_model(spiral):
    sched, elf = spiral
    with_tau = sim.run_firmware(ROBOT, sched, elf, SLEW).report()["max_deviation_mm"]
    robot0 = sim.with_presteer(ROBOT, 0.0)
    elf0 = sim.firmware_for(robot0, sched, "robots/zheng2013.toml")
    without = sim.run_firmware(robot0, sched, elf0, SLEW).report()["max_deviation_mm"]
    print(f"slew model: max deviation {without:.3f} mm at tau = 0, {with_tau:.3f} mm at "
          f"tau = {ROBOT.servo.presteer_ms:g} ms")
    assert with_tau < without


@pytest.mark.parametrize("radius_mm", [None, 5000.0, -5000.0, 1500.0, -1500.0, 800.0, -800.0,
                                       500.0, -500.0, "min", "-min"])
def test_drive_pulses_match_the_float_model(radius_mm, tmp_path_factory, lane):
    _, elf = lane
    rmin = tables.tables_for(ROBOT).radius_min_mm
    if radius_mm == "min":
        radius_mm = math.ceil(rmin)
    elif radius_mm == "-min":
        radius_mm = -math.ceil(rmin)
    cmd = b"drive inf 80\n" if radius_mm is None else f"drive {radius_mm:.0f} 80\n".encode()
    tr = harness.run(elf, 1.2, robot=ROBOT, uart=[(0.5, cmd)])
    assert tr.lines()[-1] == "ok"
    _, cmds = sim.frames_from_trace(tr)
    last = slice(-10, -1)
    kappa = 0.0 if radius_mm is None else 1 / radius_mm
    st = kinematics.inverse(ROBOT.geometry, [kappa])
    for i, m in enumerate(kinematics.MODULES):
        pulse_ticks = (cmds.servo_ocr[i, last] + 1)
        model_ticks = float(kinematics.servo_pulse_us(ROBOT, m, st.servo_deg[i, 0])) / 0.5
        assert np.all(np.abs(pulse_ticks - model_ticks) <= 1.0), (m, pulse_ticks, model_ticks)
    # duties over the frames (error diffusion): their ratio is the wheels' speed ratio
    counts = cmds.counts[:, last].sum(axis=1)
    ratio = st.speed_ratio[[0, 1], 0]
    assert counts[0] / counts[1] == pytest.approx(ratio[0] / ratio[1], rel=0.03)
    mean_speed = counts.mean() / 9 / 256 * ROBOT.motor.full_duty_speed_mm_s / ratio.mean()
    assert mean_speed == pytest.approx(80.0, rel=0.03)


def test_reset_state_straight_and_motors_off(lane):
    _, elf = lane
    tr = harness.run(elf, 0.3, robot=ROBOT)
    _, cmds = sim.frames_from_trace(tr)
    straight = tables.tables_for(ROBOT).straight_ocr
    for i, m in enumerate(kinematics.MODULES):
        assert np.all(cmds.servo_ocr[i] == straight[m])
    assert np.all(cmds.counts == 0)


def test_obstacle_mid_run_stops_within_a_tick_and_the_run_finishes(spiral):
    sched, elf = spiral
    ir = [(40.0107, 0, 0), (41.0107, 0, 1)]  # FL sees an obstacle for 1 s, mid-frame
    res = sim.run_firmware(ROBOT, sched, elf, SLEW, ir)
    rep = res.report()
    print("obstacle:", json.dumps(rep))
    assert len(rep["stops"]) == 1 and rep["stops"][0]["latency_ms"] <= 20.0
    # held for the obstacle plus the clear time, then ramped back (v / 2a lost): the whole
    # spiral is driven, and the firmware's frames are the twin's with the same sensor samples
    catch_up_s = ROBOT.drive.max_speed_mm_s / (2 * ROBOT.drive.accel_mm_s2)
    assert rep["duration_s"] == pytest.approx(SETTLE_S + sched.duration_s + 1.0 + ROBOT.ir.clear_ms / 1000
                                              + catch_up_s, abs=0.1)          # frames of 20 ms either side
    # exactly: the firmware's frames are the twin's, fed the sensor samples its ticks saw
    np.testing.assert_array_equal(res.commands.servo_ocr, res.twin.servo_ocr)
    np.testing.assert_array_equal(res.commands.counts, res.twin.counts)
    assert rep["max_deviation_mm"] <= 5.0          # the spiral's bound, obstacle or not
    assert rep["max_servo_error_ticks"] <= 1.0


def test_garbage_on_the_uart_mid_run_leaves_the_pulses_alone(lane):
    sched, elf = lane
    rng = np.random.default_rng(3)
    # anything but the realtime bytes (the stop, the cancel: tests/test_protocol.py)
    garbage = bytes(b for b in rng.integers(0, 256, 1100, dtype=np.uint8) if b not in (0x03, 0x18))[:1000]
    clean = sim.run_firmware(ROBOT, sched, elf, IDEAL)
    noisy = sim.run_firmware(ROBOT, sched, elf, IDEAL, uart_extra=[(sim.RUN_AT_S + 3.0, garbage)])
    assert not noisy.trace.resets
    np.testing.assert_array_equal(clean.commands.servo_ocr, noisy.commands.servo_ocr)


def test_pty_with_a_firmware_still_checks_a_path_option_typed(lane):
    """`sim --pty --firmware ELF` plans no path (the firmware holds its schedule), but a path option
    typed with it is checked as ever, before any harness starts."""
    _, elf = lane
    assert_one_error_line(run_omnigen("sim", "--pty", "--firmware", elf, "--line-mm", "-5"), "--line-mm", "-5")


def test_pty_status_with_pyserial(lane):
    _, elf = lane
    proc = subprocess.Popen([sys.executable, "-m", "omnigen.cli", "sim", "--pty", "--firmware", str(elf)],
                            stdout=subprocess.PIPE, text=True)
    try:
        port_name = proc.stdout.readline().strip()
        assert port_name.startswith("/dev/")
        with serial.Serial(port_name, ROBOT.mcu.baud, timeout=3) as port:
            port.reset_input_buffer()
            port.write(b"?\n")
            status = port.readline().decode()
            ok = port.readline().decode()
        assert status.startswith("status") or "mode=" in status, status
        assert ok.strip() == "ok"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.mark.parametrize("how", ["kill", "terminate"])
def test_the_pty_harness_never_outlives_omnigen_sim(lane, how):
    """SIGKILL of `omnigen sim --pty` (nothing can pass it on): the harness stops with its
    parent; SIGTERM the moment the port is printed: passed on, both exit."""
    _, elf = lane
    proc = subprocess.Popen([sys.executable, "-m", "omnigen.cli", "sim", "--pty", "--firmware", str(elf)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith("/dev/")
        (harness,) = procs.descendants(proc.pid)                  # (pid, start time)
        getattr(proc, how)()
        proc.wait(timeout=10)
        end = time.monotonic() + 10
        while harness in procs.descendants():                     # adopted by this process, then gone
            assert time.monotonic() < end, "the harness is still running"
            time.sleep(0.05)
        procs.reap(harness[0])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_sim_json_contract_and_bad_scenario(tmp_path, lane):
    _, elf = lane
    out = run_omnigen("sim", "--model", "--lane-change", "300", "--length", "1500", "--json", check=True).stdout
    rep = json.loads(out)
    assert list(rep) == ["completed", "reason", "driven_mm", "planned_mm", "max_deviation_mm", "rms_deviation_mm",
                         "deadband_residual_mm", "max_servo_error_ticks", "max_slip_mm_s", "stops", "duration_s", "finished"]
    assert rep["finished"] is True and rep["completed"] is True and rep["reason"] is None
    assert abs(rep["driven_mm"] - rep["planned_mm"]) < 20
    bad = tmp_path / "bad.txt"
    bad.write_text("1.0 FL 0\nsoon FL 1\n")
    proc = run_omnigen("sim", "--firmware", elf, "--line", "300", "--scenario", bad)
    assert_one_error_line(proc, "--scenario", "bad.txt:2")
