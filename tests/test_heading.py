"""The heading hold (firmware/core/heading.h, used by firmware/control.c with OMNIGEN_IMU):
bit-exact with its twin omnigen/twin/heading.py on the host, its constants as the generator
computes them, and in simavr against the harness's MPU-6050: a constant measured yaw rate (the
robot at rest, so the correction never shows in the gyro) is a yaw the firmware counters, its
commanded curvature or crab angle going the other way, bounded; open loop without the gyro."""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import ctest
from conftest import DEFAULT_ROBOT

from omnigen.link import protocol
from omnigen.model import robot as robot_mod
from omnigen.plan.compiled import compiled
from omnigen.twin import heading

U32 = st.integers(0, 2**32 - 1)


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    return ctest.build_host("heading_driver", tmp_path_factory.mktemp("heading"), sanitize=True)


def _c(driver, p: heading.Params, m0: int, ops):
    head = (f"{p.yaw_mul} {p.gain_mul} {p.dkappa_max_q32} {p.phi_mul} {p.dphi_max_cdeg} {p.dphi_step_cdeg} "
            f"{p.kappa_lag} {m0} {p.cdeg_mul}")
    lines = [head] + [" ".join(map(str, op)) for op in ops]
    return [tuple(map(int, line.split())) for line in ctest.run(driver, commands=lines)]


def _twin(p: heading.Params, m0: int, ops):
    h, rows = heading.Heading(), []
    h.reset(m0)
    for op in ops:
        if op[0] == "R":
            h.reset(op[1])
        elif op[0] == "U":
            h.anchored = 0
        else:
            _, m, steer, value, speed, has_plan, plan, approach = op
            h.step(p, m, steer, value, speed, has_plan, plan, approach)
        rows.append((h.ref, h.crab_ref, h.crab_phi, h.crab_moved, h.dkappa_q32, h.dphi_cdeg, h.start, h.anchored))
    return rows


DEFAULT = compiled(robot_mod.load(DEFAULT_ROBOT)).config.heading
KAPPA_MAX = 13123279      # the default tables' KIN_KAPPA_MAX_Q32: |planned kappa| within it
params = st.builds(heading.Params, yaw_mul=st.integers(1, (1 << 24) - 1), gain_mul=st.integers(0, (1 << 24) - 1),
                   dkappa_max_q32=st.integers(0, KAPPA_MAX), phi_mul=st.integers(0, (1 << 24) - 1),
                   dphi_max_cdeg=st.integers(0, 2400), dphi_step_cdeg=st.integers(0, 0xFFFF),
                   kappa_lag=st.integers(0, heading.KAPPA_LAG_MAX), cdeg_mul=st.integers(0, (1 << 24) - 1))
I32 = st.integers(-(1 << 31), (1 << 31) - 1)
step_op = st.tuples(st.just("S"), U32, st.sampled_from((0, 1)),
                    st.one_of(st.integers(-KAPPA_MAX, KAPPA_MAX), st.integers(-2400, 2400), st.just(0)),
                    st.one_of(st.integers(-(1 << 20), 1 << 20), st.just(0)),
                    st.sampled_from((0, 1)), st.one_of(I32, st.integers(-36000, 36000), st.just(0)),
                    st.one_of(st.integers(-(1 << 31) + 1, (1 << 31) - 1), st.integers(-(1 << 22), 1 << 22), st.just(0)))
ops = st.lists(st.one_of(step_op, st.tuples(st.just("R"), U32), st.tuples(st.just("U"))), max_size=120)


def S(m, steer, value, speed, has_plan=0, plan=0, approach=0):
    return ("S", m, steer, value, speed, has_plan, plan, approach)


@settings(max_examples=60, deadline=None)
@given(p=params, m0=U32, ops=ops)
@example(p=DEFAULT, m0=0, ops=[S(2**32 - 1, 0, KAPPA_MAX, 1 << 20)] * 5)     # the largest planned yaw
@example(p=DEFAULT, m0=2**31, ops=[S(0, 0, 0, 131072)] * 4)                  # an error of -2^31: clamped
@example(p=DEFAULT, m0=0, ops=[S(0, 1, 1000, 0)] + [S(0, 1, 1000, 5)] * 4
         + [S(2**31, 1, 1000, 5)] * 2)                                            # a crab turned half the range
@example(p=DEFAULT, m0=0, ops=[S(5, 0, -KAPPA_MAX, -(1 << 20)), S(7, 0, 3, -1), S(9, 0, 3, -1)])
# the plan's heading: the largest planned heading, a crab 1.24 deg off its plan, and the start unknown
@example(p=DEFAULT, m0=7, ops=[S(0, 1, 800, 5, 1, -(1 << 31))] * 6 + [S(0, 1, 800, 5, 1, (1 << 31) - 1)] * 2)
@example(p=DEFAULT, m0=0, ops=[S(-911 * 8384, 1, 800, 5, 1, -911)] * 4 + [S(-1035 * 8384, 1, 800, 5, 1, -911)] * 40)
@example(p=DEFAULT, m0=0, ops=[("U",)] + [S(-1035 * 8384, 1, 800, 5, 1, -911)] * 8)
# a cross-track approach at both ends of int32 against the largest error, forward and reverse
@example(p=DEFAULT, m0=2**31, ops=[S(0, 0, 0, 131072, 0, 0, (1 << 31) - 1), S(0, 0, 0, -131072, 0, 0, -(1 << 31) + 1),
                                   S(0, 0, 0, -131072, 0, 0, (1 << 31) - 1), S(2**31 - 1, 0, 0, 5, 0, 0, -(1 << 31) + 1)])
def test_the_c_and_its_twin_agree_bit_for_bit(driver, p, m0, ops):
    assert _c(driver, p, m0, ops) == _twin(p, m0, ops)


def test_the_constants_are_the_gyro_units_and_the_gain_is_one_error_over_the_hold_distance():
    """yaw_mul: a full circle of planned curvature at any speed integrates to 360° of the gyro's
    units; gain: an error of 1° asks for 1°/hold_mm of curvature; phi_mul: 1° of turn is 100 cdeg."""
    cfg = compiled(robot_mod.load(DEFAULT_ROBOT)).config
    p = cfg.heading
    u = heading.units_per_rad(cfg.heading_lsb_per_deg_s, cfg.tick_hz)
    assert u / math.degrees(1) == 256 * 50 * 65.5                 # the gyro's LSB·tick/256 per degree
    radius_mm, speed_q16 = 500, 131072                             # 2 mm a tick
    kappa_q32 = round(2**32 / radius_mm)
    ticks = round(2 * math.pi * radius_mm / 2)
    total = ticks * heading.yaw(p, kappa_q32, speed_q16)
    assert total / u == pytest.approx(2 * math.pi, rel=2e-4)
    one_deg = u / math.degrees(1)
    dk = (round(one_deg) * p.gain_mul) >> heading.GAIN_SHIFT
    assert dk / 2**32 == pytest.approx(math.radians(1) / cfg.heading_hold_mm, rel=1e-4)
    assert -((round(one_deg) * p.phi_mul) >> 32) in (-99, -100)       # floored
    assert p.dkappa_max_q32 == round(2**32 / 2000) and p.dphi_max_cdeg == 500
    assert p.dphi_step_cdeg == cfg.swing_free_cdeg


def test_the_status_line_parses_with_and_without_the_loop_field():
    base = ("status t=1 mode=drive s=0.0 k=-5 phi=0 v=100 ir=0000 obst=0 bad=0 ref=0 ovr=0 late=0 rst=none "
            "src=builtin sst=ok scrc=ABCD ee=ok up=idle upn=0 stg=def bat=0")
    assert "cl" not in protocol.parse_status(base)
    assert protocol.parse_status(base + " cl=1")["cl"] == 1
    with pytest.raises(ValueError):
        protocol.parse_status(base + " cl=1 cl=0")


def test_a_crab_with_the_plans_heading_travels_in_the_plans_direction():
    """The swing into a crab yawed 10.35 deg where the plan says 9.11 deg: with the plan's heading
    the crab's angle turns by the difference (+1.24 deg, one rate-limited step a tick), without it
    the crab keeps the heading it settled in (no correction); a loop restarted mid-run (start
    unknown) falls back to the latter. The plan's heading in gyro units is cdeg · units per cdeg."""
    p = DEFAULT
    assert p.cdeg_mul == 8384 << heading.CDEG_SHIFT == 2146304    # 256·50·65.5 units per degree
    measured = -1035 * 8384
    for has_plan, anchored, want in ((1, 1, 124), (0, 1, 0), (1, 0, 0)):
        h = heading.Heading()
        h.reset(0)
        h.anchored = anchored
        for _ in range(40):
            h.step(p, measured, heading.CRAB, 800, 5 << 12, has_plan, -911)
        assert h.dphi_cdeg == want
    h = heading.Heading()
    h.reset(0)
    steps = []
    for _ in range(heading.SETTLE_TICKS + 3):
        h.step(p, measured, heading.CRAB, 800, 5 << 12, 1, -911)
        steps.append(h.dphi_cdeg)
    assert steps[:heading.SETTLE_TICKS] == [0] * heading.SETTLE_TICKS    # the swing's yaw first
    assert steps[heading.SETTLE_TICKS:] == [min(124, p.dphi_step_cdeg * k) for k in (1, 2, 3)]
