"""The gyro's bias at rest and the integrated heading (firmware/core/gyro.h, used by
firmware/imu.c): bit-exact with its twin omnigen/twin/gyro.py on the host, and in simavr against
the harness's MPU-6050 at a constant rate, then a changed one.

The version line's imu= field ends `,READY,BIAS_Q8,HEADING` (docs/sensors.md)."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import ctest
from conftest import REPO
from test_imu import fw_imu, raw_lsb  # noqa: F401 (fw_imu: the module's fixture)

from omnigen.gen import generate
from omnigen.model import robot as robot_mod
from omnigen.run import harness
from omnigen.run import toolchain as build
from omnigen.twin import gyro

TICK_HZ = 50
FS_SEL = robot_mod.load(REPO / "robots" / "zheng2013_sensors.toml").imu.fs_sel
ANY = 2**31 - 1                   # a rest band that takes every sample
LSB_PER_DPS = 65.5
VERSION_EST = re.compile(r" imu=[0-9A-F]{2},[0-9A-F]{2},-?\d+,(\d+),\d+,\d+,([01]),(-?\d+),(-?\d+)$")


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    return ctest.build_host("gyro_driver", tmp_path_factory.mktemp("gyro"))


def _c(driver, sign, samples, rest=()):
    """Each sample's row (n, bias, heading, frac); `rest`: the indices taken at a stop."""
    rest = set(rest)
    out = ctest.run(driver, commands=[str(sign), *(f"{s} r" if i in rest else str(s) for i, s in enumerate(samples))])
    return [tuple(map(int, line.split())) for line in out]


def _twin(sign, samples, rest=()):
    g, rows, rest = gyro.GyroEst(), [], set(rest)
    for i, raw in enumerate(samples):
        g.step(raw, sign)
        if i in rest:
            g.rest(raw, ANY)
        rows.append((g.n, g.bias_q8, g.heading, g.frac))
    return rows


int16 = st.integers(-32768, 32767)


@settings(max_examples=40, deadline=None)
@given(sign=st.sampled_from((1, -1)),
       rest=st.lists(int16, min_size=gyro.BIAS_SAMPLES, max_size=gyro.BIAS_SAMPLES),
       moving=st.lists(int16, max_size=400))
@example(sign=1, rest=[-1] * gyro.BIAS_SAMPLES, moving=[0, -1, 1])              # a negative sum's floor
@example(sign=-1, rest=[-32768] * gyro.BIAS_SAMPLES, moving=[32767] * 400)      # the largest step, wrapping
@example(sign=1, rest=[32767] * gyro.BIAS_SAMPLES, moving=[-32768] * 400)
def test_the_c_and_its_twin_agree_bit_for_bit(driver, sign, rest, moving):
    samples = rest + moving
    assert _c(driver, sign, samples) == _twin(sign, samples)


@settings(max_examples=40, deadline=None)
@given(sign=st.sampled_from((1, -1)), boot=int16,
       after=st.lists(st.tuples(int16, st.booleans()), max_size=400),
       early_rest=st.lists(st.integers(0, gyro.BIAS_SAMPLES - 1), max_size=20))
@example(sign=1, boot=-32768, after=[(32767, True)] * 400, early_rest=[])       # the widest swing of the mean
@example(sign=-1, boot=32767, after=[(-32768, True)] * 400, early_rest=[0, 511])
@example(sign=1, boot=-1, after=[(-1, True), (0, True), (-2, False), (1, True)], early_rest=[])
def test_at_stops_the_c_and_its_twin_agree_bit_for_bit(driver, sign, boot, after, early_rest):
    """Stop samples anywhere, even before the boot bias is known (they change nothing then)."""
    samples = [boot] * gyro.BIAS_SAMPLES + [raw for raw, _ in after]
    rest = set(early_rest) | {gyro.BIAS_SAMPLES + i for i, (_, r) in enumerate(after) if r}
    rows = _c(driver, sign, samples, rest)
    assert rows == _twin(sign, samples, rest)
    assert rows[gyro.BIAS_SAMPLES - 1][1] == boot * 256      # early stop samples did not touch the boot mean


# the rest samples that take the count from the boot's 512 to the weight's floor (8,192)
TO_FLOOR = gyro.REST_N_MAX - gyro.BIAS_SAMPLES


@settings(max_examples=30, deadline=None)
@given(boot=int16, stop=int16, noise=st.lists(st.integers(-3, 3), max_size=60))
@example(boot=-32768, stop=32767, noise=[])
@example(boot=32767, stop=-32768, noise=[])
@example(boot=0, stop=-1, noise=[])
def test_at_a_stop_the_bias_moves_to_the_stop_samples_monotonically_and_never_past_them(boot, stop, noise):
    """A constant rate at a stop, through every halving of the weight to its floor: the bias moves
    monotonically toward it, never past it, and the mean stays where a mean of all the samples
    would be to within the weights' schedule (between the boot's and the stop's, nearer the one
    with more samples); noisy samples keep it within their range."""
    g = gyro.GyroEst()
    for _ in range(gyro.BIAS_SAMPLES):
        g.step(boot, 1)
    bias, means = [g.bias_q8], [g.mean_q8]
    for _ in range(TO_FLOOR):
        g.step(stop, 1)
        g.rest(stop, ANY)
        bias.append(g.bias_q8)
        means.append(g.mean_q8)
    assert g.n == gyro.REST_N_MAX and gyro.rest_log2(g.n) == gyro.REST_LOG2_MAX
    steps = [b - a for a, b in zip(means, means[1:])]
    assert all(d >= 0 for d in steps) if stop >= boot else all(d <= 0 for d in steps)
    lo, hi = min(boot, stop) * 256, max(boot, stop) * 256
    assert all(lo <= b <= hi for b in bias) and all(lo <= m <= hi for m in means)
    # after 7,680 stop samples against the boot's 512: at least 85 % of the way to the stop
    # (a mean of all of them: 93.75 %)
    assert abs(means[-1] - stop * 256) <= 0.15 * abs(boot - stop) * 256 + 1
    for d in noise:
        raw = max(-32768, min(32767, stop + d))
        g.step(raw, 1)
        g.rest(raw, ANY)
        assert min(boot, stop - 3) * 256 <= g.bias_q8 <= max(boot, stop + 3) * 256


def test_at_a_stop_the_c_and_its_twin_end_exactly_on_a_constant_rate(driver):
    """At the floor the mean reaches a constant stop rate exactly (the fraction leaves no rounding
    offset behind), in the C as in its twin, row for row, and stays there."""
    boot, stop = -7, -5
    samples = [boot] * gyro.BIAS_SAMPLES + [stop] * (TO_FLOOR + 2 ** gyro.REST_LOG2_MAX * 16)
    rest = range(gyro.BIAS_SAMPLES, len(samples))
    rows = _c(driver, 1, samples, rest)
    assert rows == _twin(1, samples, rest)
    exact = [i for i, (_, bias, _, frac) in enumerate(rows) if (bias, frac) == (stop * 256, 0)]
    assert exact and exact == list(range(exact[0], len(rows)))            # reached, and kept
    assert rows[-1][0] == gyro.REST_N_MAX


def test_the_stop_weights_only_ever_improve_the_estimate():
    """Every stop sample lowers the bias's variance (the schedule's, for white noise of variance 1:
    the boot mean's 1/512 to start): never the step a fixed short mean makes, which replaces a
    good estimate by a worse one. Up to the floor it stays within 20 % of a mean of all the
    samples' 1/n, and beyond it approaches the floor's 2^-k/(2 − 2^-k)."""
    v, n = 1 / gyro.BIAS_SAMPLES, gyro.BIAS_SAMPLES
    for _ in range(TO_FLOOR + 4 * 2 ** gyro.REST_LOG2_MAX):
        w = 2.0 ** -gyro.rest_log2(n)
        after = (1 - w) ** 2 * v + w * w
        assert after < v
        v = after
        n = min(n + 1, gyro.REST_N_MAX)
        if n < gyro.REST_N_MAX:
            assert v <= 1.2 / n
    w = 2.0 ** -gyro.REST_LOG2_MAX
    assert w / (2 - w) < v < 1.01 * w / (2 - w)


@settings(max_examples=60, deadline=None)
@given(boot=st.integers(-300, 300), samples=st.lists(st.integers(-600, 600), min_size=1, max_size=80))
@example(boot=65, samples=[65 + 131, 65 + 132, 65 - 131, 65 - 132])        # the band's edges, both sides
def test_a_stop_takes_only_samples_within_the_band_and_the_c_agrees(driver, boot, samples):
    """At a stop only a sample within 1 °/s of the bias refines it: one turned by hand is a turn,
    not a bias (it goes into the heading). The C, given the band on its first line, agrees."""
    band = gyro.rest_band_q8(FS_SEL)
    seq = [boot] * gyro.BIAS_SAMPLES + samples
    rest = range(gyro.BIAS_SAMPLES, len(seq))
    out = ctest.run(driver, commands=[f"1 {band}", *(f"{s} r" if i in rest else str(s) for i, s in enumerate(seq))])
    g, rows = gyro.GyroEst(), []
    for i, raw in enumerate(seq):
        before = g.bias_q8
        g.step(raw, 1)
        if i in rest:
            g.rest(raw, band)
            if abs(raw * 256 - before) > band:
                assert g.bias_q8 == before
        rows.append((g.n, g.bias_q8, g.heading, g.frac))
    assert [tuple(map(int, line.split())) for line in out] == rows


def test_the_bias_is_the_floor_of_the_q8_mean_and_the_heading_starts_after_it():
    rows = _twin(1, [3] * 511 + [4] + [10] * 50)
    n, bias, heading, _ = rows[gyro.BIAS_SAMPLES - 1]
    assert (n, bias, heading) == (512, (3 * 511 + 4) * 256 // 512, 0)
    assert rows[-1][2] == 50 * (10 * 256 - bias)
    assert all(r[2] == 0 for r in rows[:gyro.BIAS_SAMPLES])


def _est(lines):
    return [tuple(map(int, VERSION_EST.search(l).groups())) for l in lines if l.startswith("version ")]


@pytest.mark.parametrize("rest_dps, turn_dps", [(0.5, 10.5), (-2.0, -32.0)])
def test_in_simavr_the_bias_at_rest_then_the_heading_of_a_turn(fw_imu, rest_dps, turn_dps):  # noqa: F811
    """A constant rate at boot: after 512 good reads the bias is that rate's register value exactly
    (the mean of equal samples, no rounding); then a turn at another rate, driving (not at a stop,
    where the bias would take it), integrates, a tick at a
    time, to (turn − rest)·256 per read: the heading is whole reads of it, as many as the reads
    taken at the turn's rate, within one tick of its 1 s."""
    rest, turn = raw_lsb(rest_dps), raw_lsb(turn_dps)
    with harness.Control(fw_imu, args=["--imu", "0x68", "--gyro-dps", repr(rest_dps)]) as c:
        c.run_for(10.0)
        c.uart(b"version\n")
        c.run_for(0.6)
        c.uart(b"version\n")
        c.run_for(0.05)
        c.uart(b"drive 500 100\n")   # moving: a rate change at a stop would go into the bias instead
        c.run_for(0.05)
        c.command(f"gyro {turn_dps!r}")
        c.run_for(1.0)
        c.uart(b"version\n")
        c.run_for(0.05)
        est = _est(c.lines())
    (ok0, ready0, _, heading0), (ok1, ready1, bias1, heading1), (ok2, ready2, bias2, heading2) = est
    assert (ready0, heading0) == (0, 0) and ok0 < gyro.BIAS_SAMPLES          # still estimating at 10 s
    assert (ready1, bias1, heading1) == (1, rest * 256, 0)                   # at rest: nothing integrates
    step = (turn - rest) * 256
    reads = heading2 // step
    assert ready2 == 1 and bias2 == rest * 256 and heading2 == reads * step
    assert abs(reads - TICK_HZ) <= 1 and reads <= ok2 - ok1
    deg = gyro.heading_deg(heading2, LSB_PER_DPS, TICK_HZ)
    assert abs(deg - (turn_dps - rest_dps)) <= abs(turn_dps - rest_dps) / TICK_HZ + 1 / LSB_PER_DPS


def test_a_robot_file_with_yaw_sign_minus_one_turns_the_heading_over(tmp_path):
    """[imu] yaw_sign = -1 (the board upside down): the generated IMU_YAW_SIGN negates the heading
    the same turn integrates; the robot file's full scale sets the LSB per °/s."""
    text = (REPO / "robots" / "zheng2013_sensors.toml").read_text()
    assert "yaw_sign = 1" in text
    path = tmp_path / "zheng2013_sensors.toml"
    path.write_text(text.replace("yaw_sign = 1", "yaw_sign = -1"))
    robot = robot_mod.load(path)
    assert robot.imu.yaw_sign == -1 and robot.imu.yaw_axis == "z"
    generate.write_generated(generate.generated_files(robot, path.name, None), tmp_path / "gen",
                             generate.inputs_record(robot, path.name))
    elf = build.compile_firmware(tmp_path / "gen", tmp_path)
    lsb = robot.imu.lsb_per_deg_s
    raw = int(math.floor(4.0 * lsb + 0.5))
    with harness.Control(elf, args=["--imu", f"0x{robot.imu.address:02x}", "--gyro-dps", "0"]) as c:
        c.run_for(10.5)
        c.uart(b"drive 500 100\n")   # moving (see above)
        c.run_for(0.05)
        c.command("gyro 0 0 4.0")
        c.run_for(0.5)
        c.uart(b"version\n")
        c.run_for(0.1)               # the whole line: ~170 characters at 38,400 baud with encoders
        (_, ready, bias, heading), = _est(c.lines())
    reads = -heading // (raw * 256)
    assert (ready, bias) == (1, 0) and heading == -reads * raw * 256 and abs(reads - TICK_HZ // 2) <= 1


def test_in_simavr_the_bias_follows_the_rate_at_a_stop_but_not_while_moving_or_swinging(fw_imu):  # noqa: F811
    """The harness's rate is changed (and put back) while `drive inf 100` moves the robot and
    while a `crab` switch swings the servos (the motors off meanwhile): the bias stays exactly the
    boot rate's. Changed at a stop, the bias follows it as the twin's mean does, one refinement
    per read, its weight set by the count of reads already in the bias."""
    rest_dps, other_dps = 0.5, 1.2               # a drift within the 1 °/s band a stop takes
    rest, other = raw_lsb(rest_dps), raw_lsb(other_dps)
    config = (fw_imu.parent / "gen" / "config.h").read_text()
    swing_ticks = int(re.search(r"#define CONFIG_SETTLE_TICKS (\d+)U", config).group(1))
    assert swing_ticks - gyro.REST_SETTLE_TICKS >= 3      # the window the crab below uses
    with harness.Control(fw_imu, args=["--imu", "0x68", "--gyro-dps", repr(rest_dps)]) as c:
        c.run_for(10.6)
        c.uart(b"version\n")
        c.run_for(0.05)
        c.uart(b"drive inf 100\n")                # moving: the motors on
        c.run_for(0.3)
        c.command(f"gyro {other_dps!r}")
        c.run_for(0.5)
        c.command(f"gyro {rest_dps!r}")
        c.run_for(0.05)
        c.uart(b"stop\n")
        c.run_for(0.5)
        c.uart(b"version\n")
        c.run_for(0.05)
        # arc to crab: the servos swing the whole range, 13 ticks, longer than the settle after a
        # new servo target (10): the rate changes in the swing's last ticks, when only the swing
        # keeps the samples out
        c.uart(b"crab 2000 0\n")
        c.run_for(0.25)
        c.command(f"gyro {other_dps!r}")
        c.run_for(0.15)
        c.command(f"gyro {rest_dps!r}")
        c.run_for(1.0)
        c.uart(b"version\n")
        c.run_for(0.05)
        c.command(f"gyro {other_dps!r}")          # at a stop, still for long
        c.run_for(3.0)
        c.uart(b"version\n")
        c.run_for(0.05)
        est = _est(c.lines())
    (_, ready0, bias0, _), (_, _, bias1, _), (_, _, bias2, _), (ok3, ready3, bias3, _) = est
    assert (ready0, bias0) == (1, rest * 256)
    assert bias1 == bias0                         # nothing taken while driving
    assert bias2 == bias0                         # nothing taken while the servos swung
    # at the stop: the twin's mean after m reads at the other rate, m = the reads of those 3 s,
    # from the boot bias with the count n0 the stops before took it to (their reads were the
    # boot rate's: the bias and its fraction stayed, the count grew)
    band = gyro.rest_band_q8(FS_SEL)
    found = []
    for n0 in range(gyro.BIAS_SAMPLES, gyro.BIAS_SAMPLES + 4 * TICK_HZ):
        g = gyro.GyroEst(n=n0, bias_q8=bias0, frac=0)
        for m in range(1, 3 * TICK_HZ + 5):
            g.rest(other, band)
            if g.bias_q8 == bias3 and abs(m - 3 * TICK_HZ) <= 2:
                found.append((n0, m))
    assert ready3 == 1 and found, bias3
    # a mean of all the reads in it: about 150 of n0 + 150 of the way, not the old 1/64 mean's 90 %
    assert bias0 < bias3 < bias0 + (other * 256 - bias0) * 0.3
