"""The heading hold in simavr (firmware/control.c with a gyro, core/heading.h) against the
harness's MPU-6050: the gyro at rest for the bias, then a constant rate (`gyro Z` on the control
channel). The robot does not move in the harness, so the rate is a yaw no correction ever
cancels: the firmware's commanded curvature (or crab angle) turns the other way and grows to its
bound. Open loop (cl=0, the plan's commands) before the bias is known and without a gyro. The
tick with the loop closed stays within its 1,000 cycles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import REPO
from test_imu import F_CPU, build_imu, fw_imu, imu_robot, raw_lsb  # noqa: F401 (fw_imu: the module's fixture)

from omnigen.link import protocol
from omnigen.model import robot as robot_mod
from omnigen.plan.compiled import compiled
from omnigen.model.chassis import MODULES
from omnigen.plan import schedule
from omnigen.run import harness, sim
from omnigen.twin import control, settings

pytestmark = pytest.mark.simavr

P = compiled(imu_robot()).config.heading
BIAS_S = 10.6           # bring-up and 512 reads at rest (docs/sensors.md)
SENSORS_ROBOT = REPO / "robots" / "zheng2013_sensors.toml"


def _drive(c, line: str, seconds: float, every_s: float = 0.2) -> list[dict]:
    """`line` re-sent every `every_s` (within the deadman), a status after each; the statuses."""
    out = []
    for _ in range(round(seconds / every_s)):
        c.uart(f"{line}\n?\n".encode())
        c.run_for(every_s)
    for text in c.lines():
        if text.startswith("status "):
            out.append(protocol.parse_status(text))
    return out


@pytest.mark.parametrize("line, rate_dps, sign", [("drive inf 100", 0.5, -1), ("drive inf 100", -0.5, 1),
                                                  ("drive inf -100", 0.5, 1)],
                         ids=["fwd-ccw", "fwd-cw", "rev-ccw"])
def test_a_measured_yaw_turns_the_commanded_curvature_the_other_way_bounded(fw_imu, line, rate_dps, sign):  # noqa: F811
    planned = 0
    with harness.Control(fw_imu, args=["--imu", "0x68", "--gyro-dps", "0"]) as c:
        before = _drive(c, line, 1.0)                  # the bias not known yet: open loop
        c.run_for(BIAS_S - 1.0)
        at_rest = _drive(c, line, 1.0)                 # no rate: nothing to correct
        c.command(f"gyro {rate_dps!r}")
        turning = _drive(c, line, 5.0)
    assert all((s["cl"], s["k"]) == (0, planned) for s in before)
    assert all((s["cl"], s["k"]) == (1, planned) for s in at_rest[1:])
    dk = [s["k"] - planned for s in turning]
    assert all(s["cl"] == 1 for s in turning)
    assert all(d * sign >= 0 and abs(d) <= P.dkappa_max_q32 for d in dk)
    # the error grows by the rate's reads a tick (256·raw), so the correction by (256·raw·gain) >> 16 a tick:
    # 10 ticks between statuses, until its bound (an error of 1.43° at 50 mm)
    per_tick = (256 * abs(raw_lsb(rate_dps)) * P.gain_mul) >> 16
    grow = [abs(b - a) for a, b in zip(dk, dk[1:]) if abs(b) < P.dkappa_max_q32]
    assert len(grow) >= 5 and all(abs(g - 10 * per_tick) <= 10 for g in grow[1:]), grow
    assert [abs(d) for d in dk[-5:]] == [P.dkappa_max_q32] * 5


def test_a_crab_holds_its_direction_of_travel_against_a_measured_yaw(fw_imu):  # noqa: F811
    """`crab 1000 100` with +0.5 °/s measured: the chassis turns counter-clockwise, so the angle
    falls by the turn since the crab started moving (50 cdeg a second), to its 5° bound."""
    with harness.Control(fw_imu, args=["--imu", "0x68", "--gyro-dps", "0"]) as c:
        c.run_for(BIAS_S)
        c.command("gyro 0.5")
        statuses = _drive(c, "crab 1000 100", 14.0)
    moving = [s for s in statuses if s["v"] != 0]
    assert all(s["cl"] == 1 for s in statuses[1:])
    phis = [s["phi"] for s in moving]
    assert phis[0] >= 1000 - 10 and all(a >= b for a, b in zip(phis, phis[1:]))
    # a status every 0.2 s: 10 cdeg each, within a tick's turn (1 cdeg) and the floor
    steps = np.diff(phis[:40])
    assert np.all(np.abs(steps - (-10)) <= 2), steps
    assert phis[-1] == 1000 - P.dphi_max_cdeg


def test_without_a_gyro_the_robot_drives_open_loop(fw_imu):  # noqa: F811
    with harness.Control(fw_imu, args=[]) as c:      # no part on the bus: IMU_FAULT, retried
        c.run_for(BIAS_S)
        statuses = _drive(c, "drive inf 100", 1.0)
    assert statuses and all((s["cl"], s["k"], s["v"] > 0) == (0, 0, True) for s in statuses[1:])


def test_tick_cycles_with_the_loop_closed(fw_imu):  # noqa: F811
    """The tick (PD7, interrupts inside its window taken out, as tests/test_imu.py does) with the
    heading hold correcting every tick against a measured yaw: a straight drive, an arc, a crab
    and the built-in schedule."""
    with harness.Control(fw_imu, args=["--imu", "0x68", "--gyro-dps", "0", "--probe", "PD7", "--isr-trace"]) as c:
        c.run_for(BIAS_S)
        c.command("gyro 0.7")
        marks, statuses = {}, []
        for line, seconds in (("drive inf 100", 1.0), ("drive 500 100", 1.0), ("crab 1000 100", 1.6)):
            t0 = c.seconds()
            statuses += _drive(c, line, seconds)
            marks[line] = (t0 + 0.3, c.seconds())
        t0 = c.seconds()
        c.uart(b"run\n")
        c.run_for(6.0)
        marks["run"] = (t0 + 0.1, c.seconds())
        tr = c.trace()
    rise = np.array([t for t, _, level in tr.probe if level == 1])
    fall = np.array([t for t, _, level in tr.probe if level == 0])
    n = min(len(rise), len(fall))
    rise, widths = rise[:n], fall[:n] - rise[:n]
    starts = np.array([a for a, _, _ in tr.isr])
    lengths = np.array([b - a for a, b, _ in tr.isr])
    ticks = np.array([w - lengths[(starts >= r) & (starts < r + w)].sum() for r, w in zip(rise, widths)])
    s = rise / F_CPU
    report = {k: (int(np.median(ticks[(s > a) & (s < b)])), int(ticks[(s > a) & (s < b)].max()))
              for k, (a, b) in marks.items()}
    print("\ntick cycles with the loop closed (median, max): " + ", ".join(f"{k} {v}" for k, v in report.items()))
    assert all(st["cl"] == 1 for st in statuses[1:])
    assert any(st["k"] != 0 and st["k"] != round(2**32 / 500) for st in statuses)
    assert all(mx <= 1000 for _, mx in report.values()), report
    assert ticks[s > 0.02].max() <= 1000


@pytest.fixture(scope="module")
def fw_sensors(tmp_path_factory):
    """robots/zheng2013_sensors.toml: [imu] (±250 °/s, its own constants in config.h) and its settings."""
    return build_imu(tmp_path_factory.mktemp("fw_sensors"), SENSORS_ROBOT)


def test_the_setting_opens_and_closes_the_loop(fw_sensors):
    """imu.closed_loop = 0 (`set N 0`): open loop at once, the plan's curvature; 1 again: the loop
    starts from the heading then (no step), the correction growing as before. The robot file's
    gyro scale sets the constants (config.h), so the growth is its LSB's."""
    robot = robot_mod.load(SENSORS_ROBOT)
    p = compiled(robot).config.heading
    sid = next(s.id for s in settings.specs(robot) if s.setting.key == "imu.closed_loop")
    raw = math.floor(0.5 * robot.imu.lsb_per_deg_s + 0.5)
    per_tick = (256 * raw * p.gain_mul) >> 16
    with harness.Control(fw_sensors, args=["--imu", f"0x{robot.imu.address:02x}", "--gyro-dps", "0"]) as c:
        c.run_for(BIAS_S)
        c.command("gyro 0.5")
        closed = _drive(c, "drive inf 100", 1.0)
        c.uart(f"set {sid} 0\n".encode())
        c.run_for(0.05)
        opened = _drive(c, "drive inf 100", 1.0)
        c.uart(f"set {sid} 1\n".encode())
        c.run_for(0.05)
        again = _drive(c, "drive inf 100", 1.0)
    assert all(s["cl"] == 1 for s in closed[1:]) and closed[-1]["k"] < 0
    grow = [a["k"] - b["k"] for a, b in zip(closed[1:], closed[2:])]
    assert all(abs(g - 10 * per_tick) <= 10 for g in grow), (grow, per_tick)
    assert all((s["cl"], s["k"]) == (0, 0) for s in opened)
    assert again[0]["k"] > closed[-1]["k"] and all(s["cl"] == 1 for s in again)
    assert all(abs(a["k"] - b["k"] - 10 * per_tick) <= 10 for a, b in zip(again[1:], again[2:]))


def run_at_measured_rate(elf, rate_dps: float, run_s: float):
    """`run` (the firmware's schedule) with the gyro measuring a constant rate from after the bias
    at rest (0) is known: the run's trace, and the heading the firmware integrates at each of the
    run's ticks (one read a tick of 256·raw from the rate's first read on), for the control twin's
    heading_by_tick. The rate must be beyond the 1 °/s band a stop refines the bias in."""
    raw = raw_lsb(rate_dps)
    with harness.Control(elf, args=["--imu", "0x68", "--gyro-dps", "0"]) as c:
        c.run_for(BIAS_S)
        c.command(f"gyro {rate_dps!r}")
        c.run_for(0.5)
        c.uart(b"?\nversion\n")
        c.run_for(0.1)
        c.uart(b"run\n?\n")
        c.run_for(run_s)
        lines = c.lines()
        tr = c.trace()
    (t1, tr_run), versions = [protocol.parse_status(t)["t"] for t in lines if t.startswith("status ")], \
        [t for t in lines if t.startswith("version ")]
    heading1 = int(versions[0].rsplit(",", 1)[1])
    assert heading1 % (256 * raw) == 0
    n1 = heading1 // (256 * raw)                   # reads at the rate taken by tick t1
    first = tr_run + 1                             # the run's first tick

    def heading_by_tick(j):
        return (n1 + first + j - t1) * 256 * raw
    return tr, heading_by_tick


def test_the_firmwares_closed_loop_run_is_its_twins_frame_for_frame(fw_imu):  # noqa: F811
    """The built-in schedule run with the loop closed against a constant measured rate: the
    compiled firmware's servo pulses and motor duty, frame by frame, are the control twin's with
    its heading hold (omnigen.twin.control, heading_by_tick) fed the heading the firmware
    integrates: one read a tick of 256·raw from the rate's first read on (the bias at rest 0; the
    rate, 1.5 °/s, is beyond the 1 °/s band a stop refines the bias in, so it stays 0)."""
    robot = imu_robot()
    rb = compiled(robot)
    tr, heading_by_tick = run_at_measured_rate(fw_imu, 1.5, 8.0)
    twin = control.run_frames(rb, schedule.default_schedule(robot).image, heading_by_tick=heading_by_tick)
    _, fw = sim.frames_from_trace(tr)
    start = sim._run_start(robot, fw.counts)
    n = min(len(twin.counts[0]), fw.servo_ocr.shape[1] - start) - 1
    assert n >= 300
    inverted = np.array([robot.modules[m].motor_reversed for m in MODULES])[:, None]
    assert np.array_equal(fw.servo_ocr[:, start:start + n], twin.servo_ocr[:, :n])
    assert np.array_equal(fw.counts[:, start:start + n], twin.counts[:, :n])
    driven = twin.counts[:, :n].sum(axis=0) > 0          # the direction pins matter while a motor runs
    pins = np.repeat(twin.forward[None, :n], 4, axis=0) != inverted
    assert np.array_equal(fw.forward[:, start:start + n][:, driven], pins[:, driven])
    # and the loop did correct: the twin's commanded curvature is not the plan's
    plain = control.run_frames(rb, schedule.default_schedule(robot).image)
    assert not np.array_equal(plain.servo_ocr[:, :n], twin.servo_ocr[:, :n])
