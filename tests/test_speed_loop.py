"""The wheel-speed loop (firmware/core/speedloop.h, run by firmware/speed.c with OMNIGEN_ENCODERS):
bit-exact with its twin omnigen/twin/speed.py on the host under hypothesis, its law closed on a
motor gain (the trim settles at 1 / gain, within ±10 %, and leaves a stalled wheel alone), and in
the compiled firmware co-simulated (omnigen.run.cosim): a 2 m straight on motors 1 % slow ends
where the plan does, the version line's trims at 1 / 0.99."""

from __future__ import annotations

import re

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import ctest
from conftest import REPO

from omnigen.model import drive_model, true_robot
from omnigen.model import robot as robot_mod
from omnigen.plan import paths
from omnigen.plan.schedule import schedule_for
from omnigen.run import cosim, sim
from omnigen.twin import odom, speed

SENSORS_ROBOT = REPO / "robots" / "zheng2013_sensors.toml"
SENSORS = robot_mod.load(SENSORS_ROBOT)
MM_Q24 = odom.mm_q24_per_count(SENSORS.geometry.wheel_radius_mm, SENSORS.encoders.counts_per_rev)
P = speed.params(MM_Q24)
STEP_100 = round(100 * 65536 / 50)      # 100 mm/s at the 50 Hz tick, mm/tick·2^16
ONE = 1 << 14


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    return ctest.build_host("speedloop_driver", tmp_path_factory.mktemp("speed"), sanitize=True)


def _c(driver, p: speed.Params, ops):
    lines = [f"{p.mm_q24_per_count} {p.min_want_q16}"] + [" ".join(map(str, op)) for op in ops]
    return [tuple(map(int, line.split())) for line in ctest.run(driver, commands=lines)]


def _row(changed, trim, s: speed.Speed):
    return (changed, *trim, *s.want_q16, *s.got, s.step_q16, s.steady, s.n)


def _twin(p: speed.Params, ops):
    s, trim, rows = speed.Speed(), [ONE, ONE], []
    for op in ops:
        changed = 0
        if op[0] == "R":
            trim[op[1]] = ONE                   # motor.c on a side's new gain
        elif op[0] == "X":
            s.restart()
        else:
            _, driving, step, rl, rr, dl, dr = op
            changed = s.step(p, trim, bool(driving), step, (rl, rr), dl, dr)
        rows.append(_row(changed, trim, s))
    return rows


U16 = st.integers(0, 0xFFFF)
I32 = st.integers(-(1 << 31), (1 << 31) - 1)


@st.composite
def drive(draw):
    """A stretch of one step with counts near what it asks (a gain within ±15 %, the count's
    rounding carried), so windows close and the trims move; or anything at all."""
    step = draw(st.one_of(st.integers(-(1 << 21), 1 << 21), st.just(STEP_100), I32))
    ratio = (draw(st.one_of(st.integers(8000, 26000), U16)), draw(st.one_of(st.integers(8000, 26000), U16)))
    mm_q24 = draw(st.integers(1 << 20, 1 << 24))
    gains = (draw(st.floats(0.85, 1.15)), draw(st.floats(0.85, 1.15)))
    ticks = draw(st.integers(1, 70))
    driving = draw(st.sampled_from((1, 1, 1, 0)))
    ops, carry = [], [0.0, 0.0]
    for _ in range(ticks):
        d = []
        for side in (0, 1):
            carry[side] += abs(min(abs(step), 1 << 20) * ratio[side] / 2**14) * 256 / mm_q24 * gains[side]
            n = int(carry[side])
            carry[side] -= n
            d.append(-n if step < 0 else n)
        ops.append(("S", driving, step, *ratio, *d))
    return ops


anything = st.tuples(st.just("S"), st.sampled_from((0, 1)), I32, U16, U16, I32, I32)
ops_strategy = st.lists(st.one_of(drive(), st.lists(st.one_of(anything, st.tuples(st.just("X")),
                                                               st.tuples(st.just("R"), st.sampled_from((0, 1)))),
                                                     max_size=5)),
                        max_size=8).map(lambda chunks: [op for chunk in chunks for op in chunk])
params_strategy = st.one_of(st.just(P), st.builds(lambda m, w: speed.Params(m, w), st.integers(1, (1 << 32) - 1),
                                                  st.integers(0, (1 << 32) - 1)))


def S(step, dl, dr, rl=ONE, rr=ONE, driving=1):
    return ("S", driving, step, rl, rr, dl, dr)


# a window 1 % short on both sides at 100 mm/s straight: the trims move up by a quarter of it
ONE_PCT_SLOW = [S(STEP_100, 15, 15)] * 40


@settings(max_examples=60, deadline=None)
@given(p=params_strategy, ops=ops_strategy)
@example(p=P, ops=ONE_PCT_SLOW)
@example(p=P, ops=[S(-STEP_100, -15, -15)] * 40)                  # reverse counts back
@example(p=P, ops=[S(STEP_100, 0, 15)] * 40)                      # a stalled left wheel
@example(p=speed.Params((1 << 32) - 1, 0), ops=[S(1 << 20, 1023, 1023, 0xFFFF, 0xFFFF)] * 30)
@example(p=P, ops=[S(-(1 << 31), -(1 << 31), (1 << 31) - 1, 0xFFFF, 0xFFFF)] * 30)
def test_the_c_loop_is_its_twin(driver, p, ops):
    assert _c(driver, p, ops) == _twin(p, ops)


def _closed(gains, ticks=1500, stall=(False, False)):
    """The twin's law closed on wheels `gains` times the duty's speed (the duty scaled by the
    trim), straight at 100 mm/s: the counts of each frame two ticks late, as pose_update has them."""
    s, trim, carry, staged, trims = speed.Speed(), [ONE, ONE], [0.0, 0.0], [], []
    for _ in range(ticks):
        staged.append(list(trim))
        counts = []
        for side in (0, 1):
            if len(staged) <= speed.LAG_TICKS or stall[side]:
                counts.append(0)
                continue
            duty_trim = staged[-1 - speed.LAG_TICKS][side] / ONE
            carry[side] += STEP_100 / 65536 * duty_trim * gains[side] * 2**24 / MM_Q24
            n = int(carry[side])
            carry[side] -= n
            counts.append(n)
        s.step(P, trim, True, STEP_100, (ONE, ONE), *counts)
        trims.append(tuple(trim))
    return trims


def test_the_trim_settles_at_one_over_the_gain_slowly_and_within_its_bound():
    for gains in ((0.99, 0.99), (0.99, 1.0), (1.01, 1.01), (0.95, 1.05)):
        trims = _closed(gains)
        for side in (0, 1):
            want = ONE / gains[side]
            assert abs(trims[-1][side] - want) < 0.002 * ONE, (gains, trims[-1])
            # slow: after 1 s (50 ticks) less than half of the way, within 1/8 after 6 s
            early = trims[49][side] - ONE
            assert abs(early) <= 0.5 * abs(want - ONE) + 2
            assert abs(trims[299][side] - want) <= abs(want - ONE) / 8 + 0.001 * ONE
    # beyond the ±10 %: the bound holds it
    assert _closed((0.9, 1.12))[-1] == (speed.TRIM_MAX_Q14, speed.TRIM_MIN_Q14)


def test_a_stalled_wheel_or_a_missing_encoder_leaves_the_trim_alone():
    trims = _closed((1.0, 0.99), stall=(True, False))
    assert trims[-1][0] == ONE
    assert abs(trims[-1][1] - ONE / 0.99) < 0.002 * ONE


def test_the_window_closes_untaken_on_anything_but_a_steady_drive():
    s, trim = speed.Speed(), [ONE, ONE]
    for _ in range(24):                                 # within settle + window: no trim yet
        s.step(P, trim, True, STEP_100, (ONE, ONE), 15, 15)
    s.step(P, trim, True, STEP_100 + 1, (ONE, ONE), 15, 15)    # a new speed: starts again
    assert s.n == 0 and s.steady == 0 and trim == [ONE, ONE]
    # (the tick of the new step counts as its first: SETTLE_TICKS - 1 more before the window)
    for _ in range(speed.SETTLE_TICKS - 1 + speed.WINDOW_TICKS + speed.LAG_TICKS - 1):
        assert s.step(P, trim, True, STEP_100 + 1, (ONE, ONE), 14, 14) == 0
    # 14 counts a tick where 2 mm are 14.96: 6.4 % slow, the trims up by a quarter of it
    assert s.step(P, trim, True, STEP_100 + 1, (ONE, ONE), 14, 14) == 0b11
    slow = 1 - 25 * 14 * (MM_Q24 / 2**24) / (25 * (STEP_100 + 1) / 65536)
    assert trim[0] == trim[1] and abs(trim[0] - ONE * (1 + slow / 4)) <= 2
    s.step(P, trim, False, STEP_100 + 1, (ONE, ONE), 15, 15)   # a stop: the trims stay
    assert trim[0] > ONE and s.n == 0


VERSION_TRIM = re.compile(r" trim=(-?\d+),(-?\d+)")


@pytest.mark.parametrize("gain", [0.99])
def test_the_firmware_takes_out_a_motor_gain_on_a_straight(gain):
    """2 m at 100 mm/s on motors `gain` slow on both sides, the firmware co-simulated: the trims
    the version line reports (off 1, in 0.01 %) settle at 1 / gain and the run ends within 5 mm of
    the plan's end (with the loop off, 1 % slow ends 21 mm short: docs/control.md)."""
    sched = schedule_for(SENSORS, paths.line(2000.0), speed_mm_s=100.0)
    model = drive_model.ServoModel.from_robot(SENSORS)
    elf = sim.firmware_for(SENSORS, sched, SENSORS_ROBOT.name)
    run_at = cosim.run_at_s(SENSORS)
    asks = [run_at + t for t in (3.0, 8.0, 14.0, 19.0)]
    true = true_robot.parse(f"[motor_gain]\nleft = {gain}\nright = {gain}\n", "gain.toml")
    res = cosim.run_firmware(SENSORS, sched, elf, model, true=true, uart_extra=[(t, b"version\n") for t in asks])
    trims = [tuple(map(int, m.groups())) for line in res.trace.lines() if (m := VERSION_TRIM.search(line))]
    end_mm = float(res.path.x_mm[-1])
    want_bp = (1 / gain - 1) * 10000
    print(f"\n2 m at 100 mm/s, motors {gain} slow: trims {trims} (0.01 % off 1; 1/gain: {want_bp:+.0f}), "
          f"ends at x = {end_mm:.2f} mm")
    assert len(trims) == len(asks)
    assert trims[0][0] > 0 and trims[0][1] > 0                         # moving after 3 s
    for left, right in trims[2:]:                                      # settled from 14 s on, within 0.3 %
        assert abs(left - want_bp) < 30 and abs(right - want_bp) < 30
    assert end_mm == pytest.approx(2000.0, abs=5.0)


def test_a_robot_file_with_the_loop_off_builds_a_firmware_that_never_trims():
    """`[encoders] speed_loop = false`: the same 2 m on motors 1 % slow, the trims stay at 1 and
    the run ends short by the gain (about 20 mm), as an open speed loop does."""
    text = SENSORS_ROBOT.read_text(encoding="utf-8").replace("[encoders]\n", "[encoders]\nspeed_loop = false\n", 1)
    robot = robot_mod.parse(text, "off.toml")
    assert robot.encoders.speed_loop is False
    sched = schedule_for(robot, paths.line(2000.0), speed_mm_s=100.0)
    elf = sim.firmware_for(robot, sched, SENSORS_ROBOT.name)
    run_at = cosim.run_at_s(robot)
    asks = [run_at + t for t in (8.0, 19.0)]
    true = true_robot.parse("[motor_gain]\nleft = 0.99\nright = 0.99\n", "gain.toml")
    res = cosim.run_firmware(robot, sched, elf, drive_model.ServoModel.from_robot(robot), true=true,
                             uart_extra=[(t, b"version\n") for t in asks])
    trims = [tuple(map(int, m.groups())) for line in res.trace.lines() if (m := VERSION_TRIM.search(line))]
    assert trims == [(0, 0)] * len(asks)
    assert 2000.0 - float(res.path.x_mm[-1]) > 10.0
