"""The physics between firmware commands and the driven path."""
from __future__ import annotations

import math

import numpy as np
import pytest

from omnigen.model import drive_model as dm
from omnigen.model import kinematics as k
from omnigen.model.robot import load

ROBOT = load("robots/zheng2013.toml")


def _commands(kappa, speed_mm_s, frames):
    st = k.inverse(ROBOT.geometry, [kappa])
    servo = np.repeat(st.servo_deg, frames, axis=1)
    wheel = np.repeat(speed_mm_s * st.speed_ratio, frames, axis=1)
    return np.arange(frames) * 0.02, servo, wheel


def test_circle_from_exact_commands_is_a_circle():
    # Commands of a 500 mm left circle at 100 mm/s for 10 s: the robot stays on the circle
    # of centre (0, 500) and has travelled 1000 mm of arc.
    t, servo, wheel = _commands(1 / 500, 100.0, 500)
    path = dm.drive(ROBOT, t, servo, wheel, dm.ServoModel.ideal())
    radius = np.hypot(path.x_mm, path.y_mm - 500)
    assert np.max(np.abs(radius - 500)) < 1e-6
    assert path.theta_rad[-1] == pytest.approx(1000 / 500, rel=1e-9)
    assert np.max(path.slip_mm_s) < 1e-9


def test_straight_line():
    t, servo, wheel = _commands(0.0, 120.0, 100)
    path = dm.drive(ROBOT, t, servo, wheel, dm.ServoModel.ideal())
    assert path.x_mm[-1] == pytest.approx(120.0 * 2.0, rel=1e-12)
    assert np.max(np.abs(path.y_mm)) < 1e-9


def test_slew_model_lags_and_slips():
    # From straight, step to a 400 mm turn: a 300°/s servo needs time; meanwhile the wheels scrub.
    t, servo, wheel = _commands(1 / 400, 100.0, 50)
    servo[:, :5] = k.inverse(ROBOT.geometry, [0.0]).servo_deg
    model = dm.ServoModel(300.0, 0.02)
    ts = np.linspace(0, 0.99, 991)
    angle, rate = dm.servo_response(t, servo, model, ts)
    assert np.max(np.abs(rate)) <= 300.0 + 1e-6
    # command changes at 0.1 s, seen at 0.12 s (dead time), then moves
    assert angle[0, ts.searchsorted(0.119)] == pytest.approx(12.0)
    assert angle[0, ts.searchsorted(0.125)] > 12.0
    assert angle[0, -1] == pytest.approx(servo[0, -1])
    path = dm.drive(ROBOT, t, servo, wheel, model)
    assert np.max(path.slip_mm_s) > 1.0


def test_integrate_pose_exact_arc():
    # A constant twist integrated in one step or in many gives the same pose.
    t1 = np.array([0.0, 2.0])
    one = dm.integrate_pose(t1, [100.0], [5.0], [0.3])
    many_t = np.linspace(0, 2.0, 2001)
    n = len(many_t)
    many = dm.integrate_pose(many_t, np.full(n, 100.0), np.full(n, 5.0), np.full(n, 0.3))
    for a, b in zip(one, many):
        assert a[-1] == pytest.approx(b[-1], abs=1e-9)
    assert one[2][-1] == pytest.approx(0.6)
    assert math.isfinite(one[0][-1])
