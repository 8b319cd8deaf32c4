"""The cross-track estimate (firmware/core/track.h, used by firmware/control.c with OMNIGEN_IMU and
OMNIGEN_ENCODERS): bit-exact with its twin omnigen/twin/track.py on the host, its constants as the
generator computes them, the law it closes with the heading hold (docs/control.md#cross-track),
and closed through the disturbed forward model (omnigen.run.twin_loop): a straight under a steady
yaw ends nearer its line than with the heading hold alone."""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import ctest
from conftest import REPO

from omnigen.model import robot as robot_mod
from omnigen.model import true_robot
from omnigen.plan import paths
from omnigen.plan.compiled import compiled
from omnigen.plan.schedule import schedule_for
from omnigen.run import twin_loop
from omnigen.twin import control, heading, track

SENSORS_ROBOT = REPO / "robots" / "zheng2013_sensors.toml"


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    return ctest.build_host("track_driver", tmp_path_factory.mktemp("track"), sanitize=True)


@pytest.fixture(scope="module")
def sensors():
    return compiled(robot_mod.load(SENSORS_ROBOT))


def _c(driver, p: track.Params, ops):
    lines = [f"{p.track_mul} {p.e_max} {p.approach_mul} {p.y_max_q16}"] + [" ".join(map(str, op)) for op in ops]
    return [tuple(map(int, line.split())) for line in ctest.run(driver, commands=lines)]


def _twin(p: track.Params, ops):
    t, rows = track.Track(), []
    for op in ops:
        if op[0] == "R":
            t.reset()
        else:
            _, crab, e, ds = op
            t.step(p, crab, e, ds)
        rows.append((t.y_q16, t.approach(p)))
    return rows


SENSORS = compiled(robot_mod.load(SENSORS_ROBOT)).config.track
I32 = st.integers(-(1 << 31), (1 << 31) - 1)
POS32 = st.integers(0, (1 << 31) - 1)


@st.composite
def params(draw):
    """Any constants within the header's contract: ((e_max + 255) >> 8)·track_mul < 2^31,
    ((y_max + 255) >> 8)·approach_mul < 2^31 (control.c asserts config.h's): the shift floors, so
    a negative error's product is one step larger than e_max >> 8's."""
    track_mul = draw(st.integers(0, (1 << 31) - 1))
    e_max = draw(st.integers(0, min((1 << 31) - 1, ((track.PRODUCT_LIMIT - 1) // max(1, track_mul)) << 8)))
    approach_mul = draw(st.integers(0, (1 << 31) - 1))
    y_max = draw(st.integers(0, min((1 << 31) - 1, ((track.PRODUCT_LIMIT - 1) // max(1, approach_mul)) << 8)))
    return track.Params(track_mul, e_max, approach_mul, y_max)


step_op = st.tuples(st.just("S"), st.sampled_from((0, 1)),
                    st.one_of(I32, st.integers(-(1 << 25), 1 << 25), st.just(0)),
                    st.one_of(I32, st.integers(-(1 << 18), 1 << 18), st.just(0)))
ops = st.lists(st.one_of(step_op, st.tuples(st.just("R"))), max_size=120)


def S(e, ds, crab=0):
    return ("S", crab, e, ds)


@settings(max_examples=80, deadline=None)
@given(p=params(), ops=ops)
@example(p=SENSORS, ops=[S(2**31 - 1, 2**31 - 1)] * 3 + [S(-(2**31), -(2**31))] * 3)    # both clamps
@example(p=track.Params(1 << 14, (1 << 25) - 1, 1 << 7, (1 << 31) - 1),
         ops=[S(2**31 - 1, 2**31 - 1)] * 4200)                                   # the offset saturates
@example(p=SENSORS, ops=[S(-1, 1)] * 5 + [S(1, -1)] * 5)                          # rounding, both signs
# the contract's edge, negative: -e_max >> 8 floors one step past e_max >> 8 (found: e_max 257
# with this track_mul overflowed int32 before the contract counted it)
@example(p=track.Params(1_073_741_825, 256, 1_073_741_825, 256), ops=[S(-256, 0), S(-256, -(1 << 20))] * 2)
@example(p=SENSORS, ops=[S(10**6, 131072)] * 4 + [S(10**6, 131072, crab=1), S(0, 0), ("R",)])
def test_the_c_and_its_twin_agree_bit_for_bit(driver, p, ops):
    assert _c(driver, p, ops) == _twin(p, ops)


def test_the_constants_are_the_gyro_units_and_the_approach_distance(sensors):
    """track_mul: a heading error of 1 gyro unit is 2^40 / units-per-radian rad·2^40; an offset of
    1 mm asks an approach of 1 / D rad, D = 4 L = 200 mm, bounded where the arc bound is reached
    at the hold's gain (L / 2000 mm); small angles up to 0.2 rad."""
    cfg = sensors.config
    p = cfg.track
    u = heading.units_per_rad(cfg.heading_lsb_per_deg_s, cfg.tick_hz)
    assert cfg.heading_lsb_per_deg_s == 131.0                     # the sensors robot: ±250 °/s
    assert p.track_mul / 2**40 == pytest.approx(1 / u, rel=1e-4)
    assert cfg.track_approach_mm == 4 * cfg.heading_hold_mm == 200.0
    assert p.approach_mul == round(u / 200.0)
    assert p.y_max_q16 == 5 << 16                                  # 5 mm: 5 / 200 rad = L / 2000 mm
    assert p.e_max / u == pytest.approx(0.2, rel=1e-6)
    # the approach's bound at the hold's gain is the arc's bound: it never asks more than that alone
    t = track.Track(y_q16=1 << 30)
    dk = (t.approach(p) * cfg.heading.gain_mul) >> heading.GAIN_SHIFT
    assert dk == pytest.approx(cfg.heading.dkappa_max_q32, rel=1e-3)
    assert track.shifted_max(p.e_max) * p.track_mul < track.PRODUCT_LIMIT
    assert track.shifted_max(p.y_max_q16) * p.approach_mul < track.PRODUCT_LIMIT


def test_config_h_states_the_constants_only_with_encoders(sensors, tmp_path):
    from omnigen.gen import generate
    robot = sensors.robot
    files = generate.generated_files(robot, SENSORS_ROBOT.name, None)
    text = files["config.h"]
    p = sensors.config.track
    for name, value in (("TRACK_MUL", p.track_mul), ("TRACK_E_MAX", p.e_max),
                        ("TRACK_APPROACH_MUL", p.approach_mul), ("TRACK_Y_MAX_Q16", p.y_max_q16)):
        assert f"#define {name} {value}" in text
    from conftest import DEFAULT_ROBOT
    plain = robot_mod.load(DEFAULT_ROBOT)
    assert compiled(plain).config.track is None
    assert "TRACK_" not in generate.generated_files(plain, DEFAULT_ROBOT.name, None)["config.h"]


@given(e_deg=st.floats(-11.4, 11.4), mm=st.integers(1, 400))
@example(e_deg=0.07, mm=98)     # the error's low E_SHIFT bits, dropped before the product, counted
@settings(max_examples=60, deadline=None)
def test_a_held_heading_error_moves_the_offset_by_the_distance_times_its_sine(e_deg, mm):
    """1 mm a tick for mm ticks at a heading error e: the offset is mm · sin e (the small angle
    within 0.7 % up to 0.2 rad, and a floor of under one LSB a step), of the error the step
    multiplies: its low E_SHIFT bits are dropped first (0.8 % of a 0.07° error)."""
    p = SENSORS
    u = p.track_mul and 2**40 / p.track_mul
    e = round(math.radians(e_deg) * u)
    t = track.Track()
    ticks = mm
    for _ in range(ticks):
        t.step(p, 0, e, 131072 // 2)                   # 1 mm a tick
    want = mm * math.sin(((e >> track.E_SHIFT) << track.E_SHIFT) / u)
    assert t.y_q16 / 65536 == pytest.approx(want, rel=0.007, abs=ticks / 65536 + 1e-4)    # floored a step


def test_the_approach_follows_the_offset_and_a_crab_or_a_reset_starts_it_again():
    p = SENSORS
    u = 2**40 / p.track_mul
    t = track.Track()
    t.y_q16 = 5 << 16                                  # 5 mm left of the plan
    assert t.approach(p) == pytest.approx(5 / 200 * u, rel=1e-4)    # 1/40 rad
    assert t.approach(p) > 0
    t.y_q16 = -(5 << 16)
    assert t.approach(p) == -((5 << 8) * p.approach_mul >> 8)         # (exact: a whole number of 1/256 mm)
    t.y_q16 = 1000 << 16                               # far off: bounded
    assert t.approach(p) == ((p.y_max_q16 >> 8) * p.approach_mul) >> 8
    t.step(p, 1, 12345, 131072)                        # a crab: from 0 again
    assert t.y_q16 == 0
    t.y_q16 = 7
    t.reset()
    assert t.y_q16 == 0


@pytest.mark.parametrize("speed_q16", [131072, -131072])
def test_the_arc_law_turns_back_towards_the_plan_forward_and_in_reverse(sensors, speed_q16):
    """An offset to the left (y > 0), no heading error: the travel must turn right. Forward the
    chassis turns clockwise (d_kappa < 0, yaw = kappa · signed step < 0). In reverse it travels
    along -heading, which a counter-clockwise turn of the heading swings clockwise: yaw > 0 from
    d_kappa < 0 times the negative step. So d_kappa < 0 both ways (d_kappa = -sign(v) e / L - y / (L D))."""
    cfg = sensors.config
    h = heading.Heading()
    h.reset(0)
    approach = track.Track(3 << 16).approach(cfg.track)                         # 3 mm left
    h.step(cfg.heading, 0, heading.ARC, 0, speed_q16, 0, 0, approach)
    assert h.dkappa_q32 < 0
    yaw = heading.yaw(cfg.heading, h.dkappa_q32, speed_q16)
    assert (yaw < 0) if speed_q16 > 0 else (yaw > 0)
    # the same offset with a heading error of the opposite sense cancels it (the approach angle)
    h.reset(0)
    h.step(cfg.heading, -approach, heading.ARC, 0, speed_q16, 0, 0, approach if speed_q16 > 0 else -approach)
    assert h.dkappa_q32 == 0 or speed_q16 < 0


def test_the_law_is_critically_damped_over_the_distance_two_l(sensors):
    """The linear loop in distance (no delay): e' = d_kappa, y' = e, d_kappa = -(e + y / D) / L
    with D = 4 L has a double pole at -1 / (2 L): an offset closes without overshoot over ~2 L.
    Stepped with the twins' fixed point (1 mm a step, the heading integrated from the commanded
    curvature), a 5 mm offset follows y0 (1 + s / 2L) exp(-s / 2L) and never crosses the plan."""
    cfg = sensors.config
    hp, tp = cfg.heading, cfg.track
    u = heading.units_per_rad(cfg.heading_lsb_per_deg_s, cfg.tick_hz)
    h, t = heading.Heading(), track.Track()
    h.reset(0)
    hp = heading.Params(**{**hp.__dict__, "kappa_lag": 0})
    t.y_q16 = 5 << 16
    theta = 0                                                     # the true heading, gyro units
    ys = []
    ds_q16 = 1 << 16
    for _ in range(600):
        # the robot: the commanded correction turns it over the step, and moves it sideways
        h.step(hp, theta, heading.ARC, 0, ds_q16, 0, 0, t.approach(tp))
        t.step(tp, 0, heading._s32(theta - h.ref), ds_q16)
        theta += round(h.dkappa_q32 / 2**32 * u)                  # 1 mm at d_kappa
        ys.append(t.y_q16 / 65536)
    L = cfg.heading_hold_mm
    for s_mm in (50, 100, 200, 400, 600):
        want = 5.0 * (1 + s_mm / (2 * L)) * math.exp(-s_mm / (2 * L))     # the double pole's response
        assert ys[s_mm - 1] == pytest.approx(want, abs=0.1)
    assert min(ys) > -0.02 and max(ys) <= 5.0                             # no overshoot


def test_a_straight_under_a_steady_yaw_ends_nearer_its_line_with_the_cross_track_term(sensors):
    """The sensors robot's 10 m straight at 100 mm/s under 0.05 °/s of yaw, the twin loop with a
    noiseless gyro: the heading hold alone leaves the offset its past errors integrated; with the
    cross-track term it ends nearer the line (what remains is the yaw under the gyro's
    resolution, which no estimate from it sees)."""
    robot = sensors.robot
    sched = schedule_for(robot, paths.line(10_000.0), speed_mm_s=100.0)
    yaw = true_robot.parse("[yaw]\nrate_deg_s = 0.05\nat_rest = false\n")
    with_track = twin_loop.run(robot, sched.image, yaw).poses[-1]
    hold_only = twin_loop.run(robot, sched.image, yaw, track=False).poses[-1]
    print(f"\n10 m under 0.05 °/s: heading hold {hold_only.y_mm:+.2f} mm, with cross-track {with_track.y_mm:+.2f} mm")
    assert with_track.x_mm == pytest.approx(10_000.0, abs=30)
    assert abs(with_track.y_mm) < 0.7 * abs(hold_only.y_mm)
    assert abs(with_track.y_mm) <= 10.0


def test_the_control_twin_starts_the_offset_again_at_a_crab_and_when_the_loop_opens(sensors):
    """A lane change (straight, crab, straight) through the control twin with the gyro turning
    steadily and the encoders giving 2 mm a tick: the offset grows on the straights, is 0 on every
    crab tick and after a tick open loop (a gyro fault), and the arc correction stays in its bound."""
    from omnigen.plan import cover_schedule as CS
    legs = CS.crab_lane_change(sensors.robot, 60.0, 300.0)
    image = CS.legs_schedule_for(sensors.robot, legs, name="lane", plan_headings=True).image
    c = control.Control(sensors, image, heading=True)
    assert c.track_params == sensors.config.track
    c.mode = control.CONTROL_DONE
    c.heading_after(0)
    c.control_run()
    fault_at, ys, crab_ys, after_fault = 40, [], [], None
    for j in range(100000):
        t = c.control_tick()
        c.heading_after((j + 1) * 3000, gyro_ok=j != fault_at, ds_q16=131072 if t.counts != (0, 0) else 0)
        ys.append(c.track.y_q16)
        if t.steer == control.CONTROL_STEER_CRAB:
            crab_ys.append(c.track.y_q16)
        if j == fault_at:
            after_fault = c.track.y_q16
        assert abs(c.corr_arc) <= sensors.config.heading.dkappa_max_q32
        if c.mode != control.CONTROL_RUN:
            break
    assert crab_ys and all(y == 0 for y in crab_ys)
    assert after_fault == 0 and max(ys) > 0
