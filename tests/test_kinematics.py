"""Float kinematic model: hand-derived cases, symmetry, closed form vs general solver, limits,
forward model."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omnigen.model import kinematics as k
from omnigen.model.robot import load

ROBOT = load("robots/zheng2013.toml")
G = ROBOT.geometry


def test_straight_ahead_hand_derived():
    # Straight ahead the wheel plane is along x: the FL link CD points at polar angle
    # (90° - ∠BAC) + servo, and the wheel plane is the link turned back by ∠CDF, so
    # servo = ∠CDF - (90° - ∠BAC) = 53 - 41 = +12° for FL; mirrors give FR -12, RL -12, RR +12.
    st0 = k.inverse(G, [0.0])
    assert st0.servo_deg[:, 0] == pytest.approx([12, -12, -12, 12], abs=1e-12)
    assert st0.heading_deg[:, 0] == pytest.approx([0, 0, 0, 0], abs=1e-12)
    assert st0.speed_ratio[:, 0] == pytest.approx([1, 1, 1, 1], abs=1e-12)


def test_straight_limit_is_continuous():
    # A very large radius gives nearly the straight-ahead angles, from either side.
    for kappa in (1e-9, -1e-9):
        assert k.inverse(G, [kappa]).servo_deg[:, 0] == pytest.approx([12, -12, -12, 12], abs=1e-4)


def test_inner_wheel_hand_derived_at_500mm():
    # FL at R = 500 mm (inner wheel), by hand with the corrected triangles:
    # BC² = 92² + 500² - 2·92·500·cos49° -> BC = 445.092; ∠ABC = atan2(92 sin49°, 500 - 92 cos49°)
    # = 8.9747°; ∠BDC = 90° + 53° = 143°; BD = 75 cos143° + sqrt(BC² - 75² sin²143°) = 382.899;
    # ∠CBD = atan2(75 sin143°, BD - 75 cos143°) = 5.8203°; ∠BCD = 180 - 143 - 5.8203 = 31.1797°;
    # servo = ∠BAC + ∠ABC - ∠BCD = 26.7950°, BD/R = 0.76580.
    bc = math.sqrt(92**2 + 500**2 - 2 * 92 * 500 * math.cos(math.radians(49)))
    abc = math.degrees(math.atan2(92 * math.sin(math.radians(49)), 500 - 92 * math.cos(math.radians(49))))
    bdc = math.radians(143)
    bd = 75 * math.cos(bdc) + math.sqrt(bc**2 - (75 * math.sin(bdc)) ** 2)
    cbd = math.degrees(math.atan2(75 * math.sin(bdc), bd - 75 * math.cos(bdc)))
    servo = 49 + abc - (180 - 143 - cbd)
    st5 = k.inverse(G, [1 / 500])
    assert st5.servo_deg[0, 0] == pytest.approx(servo, abs=1e-9)
    assert st5.servo_deg[0, 0] == pytest.approx(26.79496, abs=1e-4)
    assert st5.speed_ratio[0, 0] == pytest.approx(bd / 500, abs=1e-12)


def test_mirror_symmetry():
    kappa = np.linspace(-1 / 330, 1 / 330, 101)
    a, b = k.inverse(G, kappa), k.inverse(G, -kappa)
    # R <-> -R swaps FL<->FR and RL<->RR with signs flipped
    np.testing.assert_allclose(a.servo_deg[0], -b.servo_deg[1], atol=1e-12)
    np.testing.assert_allclose(a.servo_deg[2], -b.servo_deg[3], atol=1e-12)
    np.testing.assert_allclose(a.speed_ratio[0], b.speed_ratio[1], atol=1e-12)
    np.testing.assert_allclose(a.heading_deg[0], -b.heading_deg[1], atol=1e-12)
    # front/rear: same magnitude, opposite sign
    np.testing.assert_allclose(a.servo_deg[0], -a.servo_deg[2], atol=1e-12)
    np.testing.assert_allclose(a.servo_deg[1], -a.servo_deg[3], atol=1e-12)
    np.testing.assert_allclose(a.speed_ratio[0], a.speed_ratio[2], atol=1e-12)


@st.composite
def geometries(draw):
    """Random valid geometries: straight ahead within ±max servo, wheels outside the pivots."""
    angle = draw(st.floats(20, 70))
    link_angle = draw(st.floats(max(5.0, 90 - angle - 25), min(85.0, 90 - angle + 25)))
    return replace(G, pivot_distance_mm=draw(st.floats(40, 300)), pivot_angle_deg=angle,
                   link_mm=draw(st.floats(20, 150)), link_wheel_angle_deg=link_angle)


@settings(max_examples=150, deadline=None)
@given(geometries(), st.floats(1.5, 50.0), st.sampled_from([1, -1]), st.sampled_from(k.MODULES))
def test_closed_form_equals_general_solver(geom, scale, sign, module):
    # Radii from 1.5x the chassis' outer reach (where the paper's construction holds) to far.
    reach = geom.pivot_distance_mm + geom.link_mm
    radius = sign * reach * scale
    closed = k.inverse(geom, [1 / radius]).servo_deg[k.MODULES.index(module), 0]
    general = k.solve_general(geom, module, radius)
    assert closed == pytest.approx(general, abs=1e-9)


def test_general_solver_on_paper_robot_many_radii():
    for radius in np.concatenate([np.geomspace(330, 1e6, 40), -np.geomspace(330, 1e6, 40)]):
        closed = k.inverse(G, [1 / radius]).servo_deg[:, 0]
        general = [k.solve_general(G, m, radius) for m in k.MODULES]
        np.testing.assert_allclose(closed, general, atol=1e-9)


def test_radius_min():
    rmin = k.radius_min_mm(ROBOT)
    assert 320 < rmin < 335            # docs/kinematics.md#radius_min: 327.28 mm
    at = k.inverse(G, [1 / rmin]).servo_deg[:, 0]
    assert np.max(np.abs(at)) == pytest.approx(ROBOT.servo.max_deg, abs=1e-9)   # one at the limit
    assert np.all(np.abs(at) <= ROBOT.servo.max_deg + 1e-9)                    # all within
    tighter = k.inverse(G, [1 / (rmin * 0.999)]).servo_deg[:, 0]
    assert np.max(np.abs(tighter)) > ROBOT.servo.max_deg
    # every radius above it is within the limits (both signs)
    kappa = np.linspace(-1 / rmin, 1 / rmin, 2001)
    assert np.max(np.abs(k.inverse(G, kappa).servo_deg)) <= ROBOT.servo.max_deg + 1e-9


def test_radius_straight_is_half_a_tick():
    rs = k.radius_straight_mm(ROBOT)
    dev = np.abs(k.inverse(G, [1 / rs]).servo_deg[:, 0] - [12, -12, -12, 12])
    assert np.max(dev) == pytest.approx(k.half_tick_deg(ROBOT), rel=1e-6)


def test_speed_ratios_inner_slower_and_desaturation():
    st5 = k.inverse(G, [1 / 400])
    assert st5.speed_ratio[0, 0] < 1 < st5.speed_ratio[1, 0]
    v = k.desaturate(500.0, st5.speed_ratio, ROBOT.motor.max_wheel_speed_mm_s)
    assert float(v[0]) * st5.speed_ratio[:, 0].max() == pytest.approx(ROBOT.motor.max_wheel_speed_mm_s)
    assert float(k.desaturate(50.0, st5.speed_ratio, ROBOT.motor.max_wheel_speed_mm_s)[0]) == 50.0


@pytest.mark.parametrize("radius", [400, -400, 1000, -3000, math.inf])
def test_inverse_then_forward_round_trip(radius):
    kappa = 0 if math.isinf(radius) else 1 / radius
    speed = 100.0
    st1 = k.inverse(G, [kappa])
    tw = k.forward(G, st1.servo_deg[:, 0], [0, 0, 0, 0], speed * st1.speed_ratio[:, 0])
    assert tw.vx_mm_s == pytest.approx(speed, abs=1e-9)
    assert tw.vy_mm_s == pytest.approx(0, abs=1e-9)
    assert tw.omega_rad_s == pytest.approx(speed * kappa, abs=1e-12)
    assert tw.slip_mm_s == pytest.approx(0, abs=1e-9)


def test_contact_velocity_matches_finite_difference():
    # The constraint rows against a finite difference of the contact point in the world frame,
    # with the chassis moving (vx, vy, ω) and the servos swinging: checks the θ̇·d and d·β̇
    # terms the paper's eq. 1-2 get wrong (erratum 10, docs/kinematics.md).
    rng = np.random.default_rng(7)
    for _ in range(20):
        servo = rng.uniform(-30, 30, 4)
        rate = rng.uniform(-60, 60, 4)
        twist = rng.uniform(-100, 100, 3) * [1, 1, 0.01]
        dt = 1e-7
        model = k.contact_velocity(G, servo, rate, twist)
        for i, m in enumerate(k.MODULES):
            def world(t):
                th = twist[2] * t
                px, py = k.contact_xy_mm(G, m, servo[i] + rate[i] * t)
                return np.array([twist[0] * t + math.cos(th) * px - math.sin(th) * py,
                                 twist[1] * t + math.sin(th) * px + math.cos(th) * py])
            vel = (world(dt) - world(-dt)) / (2 * dt)
            cx, cy = k.pivot_xy_mm(G, m)
            link = math.degrees(math.atan2(cy, cx)) + servo[i]
            psi = math.radians(float(k._wrap_heading(link - k.SIDE_X[m] * k.SIDE_Y[m] * G.link_wheel_angle_deg)))
            roll = vel @ [math.cos(psi), math.sin(psi)]
            slide = vel @ [-math.sin(psi), math.cos(psi)]
            assert model[i] == pytest.approx([roll, slide], abs=1e-5)


def test_slip_residual_for_inconsistent_wheels():
    st1 = k.inverse(G, [1 / 500])
    # all wheels at the same speed on a curve: they scrub
    tw = k.forward(G, st1.servo_deg[:, 0], [0] * 4, [100.0] * 4)
    assert tw.slip_mm_s > 1.0


def test_swing_offset_is_what_the_forward_model_integrates():
    # Steer from straight to a 400 mm left turn with the wheels not driven: integrating the
    # forward model over the servo motion slides the chassis sideways by swing_offset_mm, with
    # no forward motion and no rotation (mirror symmetry), whatever the steering rate.
    from omnigen.model import drive_model as dm
    kmax = 1 / k.radius_min_mm(ROBOT)
    for duration_s in (0.1, 1.0):
        t = np.linspace(0, duration_s, 2001)
        kappa = np.linspace(0, 1 / 400, len(t))
        servo = k.inverse(G, kappa).servo_deg
        rate = np.gradient(servo, t, axis=1)
        vx, vy, om, _ = k.forward_batch(G, servo, rate, np.zeros_like(servo))
        x, y, th = dm.integrate_pose(t, vx, vy, om)
        assert abs(x[-1]) < 1e-6 and abs(th[-1]) < 1e-9
        assert y[-1] == pytest.approx(float(k.swing_offset_mm(G, 1 / 400, kmax)), rel=1e-4)
    assert float(k.swing_offset_mm(G, 0.0, kmax)) == 0.0
    assert float(k.swing_offset_mm(G, 1 / 400, kmax)) < -5.0     # steering left slides it right
