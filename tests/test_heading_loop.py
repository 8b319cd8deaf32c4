"""The heading hold closed through the disturbed forward model, in Python: the bit-exact twin of
the control tick with its heading hold (omnigen.twin.control, heading=True) steps
omnigen.model.physics.Physics one frame at a time, and the physics' gyro reading feeds the twin
of the firmware's gyro estimate (omnigen.twin.gyro) with the firmware's timing: one read a tick,
the read of frame j taken into the heading after tick j + 2 (docs/control.md). Until the
co-simulation runs the compiled firmware against the physics, this is how the law and its gain
are measured. A 10 m straight at 100 mm/s (what `drive inf 100` commands, as a schedule) under
a steady 0.05 °/s yaw ends within 30 mm of its line closed loop; open loop it drifts ~0.4 m."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from conftest import DEFAULT_ROBOT

from omnigen.model import physics
from omnigen.model import robot as robot_mod
from omnigen.model import true_robot
from omnigen.model.chassis import MODULES
from omnigen.plan import paths
from omnigen.plan.compiled import compiled
from omnigen.plan.schedule import schedule_for
from omnigen.twin import control, gyro, kin

LSB_PER_DPS = 65.5          # imu.h's default full scale (±500 °/s), as a -DOMNIGEN_IMU build of the default robot


def raw_lsb(rate_dps: float) -> int:
    """The part's register value for a rate (the harness's rounding: half away from zero)."""
    v = math.copysign(math.floor(abs(rate_dps) * LSB_PER_DPS + 0.5), rate_dps)
    return int(max(-32768, min(32767, v)))


def closed_loop(robot, image: bytes, true, heading: bool, rest_frames: int = gyro.BIAS_SAMPLES + 4):
    """The run's poses (one per frame) with the loop closed (heading) or open, after
    `rest_frames` at rest for the gyro's bias."""
    rb = compiled(robot)
    c = control.Control(rb, image, heading=heading)
    inverted = np.array([robot.modules[m].motor_reversed for m in MODULES])
    straight = tuple(int(v) for v in kin.kin_lookup(rb.table, [0], c.modules)[0][:, 0])
    # At rest for the bias, as at boot: the gyro's own errors, without the floor's yaw (the
    # physics turns a robot at rest by it too; a floor's yaw comes from driving on it).
    still = replace(true, disturbance=replace(true.disturbance, yaw_deg_s=0.0))
    rest = physics.Physics(robot, still)
    est, raws = gyro.GyroEst(), []
    for _ in range(rest_frames):
        est.step(raw_lsb(rest.step(straight, (0, 0), ~inverted).gyro_deg_s), 1)
    phys = physics.Physics(robot, true)
    assert est.ready
    c.control_run()
    ocr, counts, forward = straight, (0, 0), True
    poses, closed = [], []
    while c.mode == control.CONTROL_RUN:
        t = c.control_tick()
        frame_counts = (0, 0) if t.stopped else counts      # frame j: tick j-1's staging
        pose = phys.step(ocr, frame_counts, np.full(4, forward) != inverted)
        poses.append(pose)
        raws.append(raw_lsb(pose.gyro_deg_s))
        if len(raws) >= 3:                      # frame j's read is in the heading after tick j + 2
            est.step(raws[-3], 1)
        c.heading_after(est.heading, est.ready)
        closed.append(c.loop_closed)
        ocr, counts, forward = t.ocr, t.counts, t.forward
    return poses, closed


@pytest.fixture(scope="module")
def straight_10m():
    robot = robot_mod.load(DEFAULT_ROBOT)
    return robot, schedule_for(robot, paths.line(10_000.0), speed_mm_s=100.0)


def _yaw(rate_deg_s: float):
    return true_robot.parse(f"[yaw]\nrate_deg_s = {rate_deg_s!r}\n")


@pytest.mark.parametrize("rate_deg_s", [0.05, -0.05])
def test_a_straight_10_m_under_a_steady_yaw_stays_on_its_line(straight_10m, rate_deg_s):
    robot, sched = straight_10m
    closed, on = closed_loop(robot, sched.image, _yaw(rate_deg_s), heading=True)
    opened, _ = closed_loop(robot, sched.image, _yaw(rate_deg_s), heading=False)
    end_c, end_o = closed[-1], opened[-1]
    off_c, off_o = end_c.y_mm, end_o.y_mm
    worst_c = max(abs(p.y_mm) for p in closed)
    print(f"\n10 m straight at 100 mm/s, yaw {rate_deg_s:+} °/s: closed loop {off_c:+.1f} mm off its line "
          f"(worst {worst_c:.1f} mm), heading {math.degrees(end_c.theta_rad):+.3f}°, {end_c.x_mm:.0f} mm driven; "
          f"open loop {off_o:+.1f} mm, {math.degrees(end_o.theta_rad):+.2f}°")
    assert all(on[5:-1]) and not on[-1]                             # closed from the first ticks to the end
    assert end_c.x_mm == pytest.approx(10_000.0, abs=30)
    # the heading within the gyro's resolution: a true rate under half an LSB (0.0076 °/s) reads 0
    assert worst_c <= 30.0 and abs(math.degrees(end_c.theta_rad)) <= 0.5
    assert abs(off_o) >= 300.0 and np.sign(off_o) == np.sign(rate_deg_s)     # the drift it removes


def test_without_a_disturbance_the_closed_loop_changes_nothing_the_gyro_can_see(straight_10m):
    """On the planner's own model the straight is straight: the loop stays at zero correction,
    so the driven path is the open loop's."""
    robot, sched = straight_10m
    closed, _ = closed_loop(robot, sched.image, true_robot.IDEAL, heading=True)
    opened, _ = closed_loop(robot, sched.image, true_robot.IDEAL, heading=False)
    assert np.allclose([(p.x_mm, p.y_mm) for p in closed], [(p.x_mm, p.y_mm) for p in opened], atol=1e-6, rtol=0)
