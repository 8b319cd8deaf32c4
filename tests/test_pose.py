"""The dead-reckoned pose (omnigen/link/pose.py) from status samples: exact on arcs at a steady
speed, whatever the sampling; crabs translate without turning; a firmware reset keeps it."""
from __future__ import annotations

import math

import pytest
from hypothesis import example, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from omnigen.link.pose import DeadReckoning, Pose


def _status(t, v, radius_mm=math.inf, phi_cdeg=0):
    k = 0 if math.isinf(radius_mm) else round(2**32 / radius_mm)
    return {"t": t, "v": v, "k": k, "phi": phi_cdeg}


@example(radius_mm=500.0, v=100, period=5)
@example(radius_mm=-327.0, v=-120, period=1)
@given(radius_mm=st.one_of(st.floats(300, 1e6), st.floats(-1e6, -300), st.just(math.inf)),
       v=st.integers(-120, 120).filter(lambda v: v != 0), period=st.integers(1, 50))
@hsettings(max_examples=150, deadline=None)
def test_a_steady_arc_ends_where_the_arc_does(radius_mm, v, period):
    dr = DeadReckoning()
    ticks = 20 * 50
    for t in range(0, ticks + 1, period):
        dr.update(_status(t, v, radius_mm))
    t_end = (ticks // period) * period
    s = v * t_end / 50
    k = 0 if math.isinf(radius_mm) else round(2**32 / radius_mm) / 2**32
    if k == 0:
        want = (s, 0.0, 0.0)
    else:
        want = (math.sin(k * s) / k, (1 - math.cos(k * s)) / k, k * s)
    p = dr.pose
    assert (p.x_mm, p.y_mm, p.heading_rad) == pytest.approx(want, abs=1e-6)


def test_a_full_circle_comes_back_and_a_crab_does_not_turn():
    dr = DeadReckoning()
    radius = 500.0
    k = round(2**32 / radius) / 2**32
    ticks = round(2 * math.pi / k / 100 * 50)
    for t in range(ticks + 1):
        dr.update(_status(t, 100, radius))
    assert math.hypot(dr.pose.x_mm, dr.pose.y_mm) < 100 / 50 * 1.01       # within one tick's travel
    dr = DeadReckoning()
    for t in range(0, 501, 10):
        dr.update(_status(t, 50, phi_cdeg=1000))
    p = dr.pose
    assert p.heading_rad == 0 and math.degrees(math.atan2(p.y_mm, p.x_mm)) == pytest.approx(10.0)
    assert math.hypot(p.x_mm, p.y_mm) == pytest.approx(500.0)


def test_a_reset_keeps_the_pose_and_a_pose_prints():
    dr = DeadReckoning()
    dr.update(_status(100, 100))
    dr.update(_status(150, 100))
    assert dr.pose.x_mm == pytest.approx(100.0)
    dr.update(_status(3, 100))               # the firmware reset: its tick counter went back
    assert dr.pose.x_mm == pytest.approx(100.0)
    dr.update(_status(53, 100))
    assert dr.pose.x_mm == pytest.approx(200.0)
    assert Pose(1.0, -2.0, math.radians(270)).text() == "x     +1.0 mm  y     -2.0 mm  heading  -90.0°"
