"""Co-simulated physics (omnigen.run.cosim, docs/sim.md#co-simulation-the-sensors-in-the-loop) and the harness's `quad`
command that feeds the encoders (docs/harness.md#control-channel), in simavr.

The encoders' counts are read from the firmware's own version line (` enc=L,R`), the gyro's
heading from its ` imu=` field (docs/sensors.md), so what is checked is what the firmware saw.
"""
from __future__ import annotations

import json
import math
import re
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from conftest import REPO, run_omnigen

from omnigen.errors import UserError
from omnigen.model import drive_model, physics, true_robot
from omnigen.model import robot as robot_mod
from omnigen.run import cosim, harness, sim

pytestmark = pytest.mark.simavr

SENSORS_ROBOT = REPO / "robots" / "zheng2013_sensors.toml"
PAIRS = {"left": ("PE5", "PC4"), "right": ("PE6", "PC5")}      # (A, B) in SENSORS_ROBOT
VERSION_ENC = re.compile(r" enc=(-?\d+),(-?\d+)(?: |$)")
VERSION_IMU = re.compile(r" imu=([0-9A-Fa-f]+(?:,-?\d+|,[0-9A-Fa-f]+)*)")
FRAME_CYCLES = 320_000


@pytest.fixture(scope="module")
def sensors_robot():
    return robot_mod.load(SENSORS_ROBOT)


@pytest.fixture(scope="module")
def fw_sensors(sensors_robot):
    """The sensors robot's firmware without a path (its built-in schedule does not matter here)."""
    return sim.firmware_for(sensors_robot, None, SENSORS_ROBOT.name)


def enc_counts(c: harness.Control) -> tuple[int, int]:
    """The firmware's counts: `version`, then its line."""
    c.lines()
    c.uart(b"version\n")
    for _ in range(5):
        c.run_for(0.1, until=("tx",))
        for line in c.lines():
            if line.startswith("version "):
                m = VERSION_ENC.search(line)
                assert m, line
                return int(m[1]), int(m[2])
    raise AssertionError("no version line")


def test_quad_edges_are_counted_with_their_sign_on_both_sides(fw_sensors, sensors_robot):
    with harness.Control(fw_sensors, robot=sensors_robot, args=["--imu", "0x68"]) as c:
        c.run_for(0.3)
        assert c.command(f"quad {' '.join(PAIRS['left'])} 37 {FRAME_CYCLES}")["pending"] == 37
        assert c.command(f"quad {' '.join(PAIRS['right'])} -25 {FRAME_CYCLES}")["pending"] == -25
        c.run_for(0.03)                                   # all delivered (20 ms)
        assert enc_counts(c) == (37, -25)
        # the pins' state is kept between commands: a reversal counts from where it is
        c.command(f"quad {' '.join(PAIRS['left'])} -50 {FRAME_CYCLES}")
        c.command(f"quad {' '.join(PAIRS['right'])} 60 {FRAME_CYCLES // 4}")
        c.run_for(0.03)
        assert enc_counts(c) == (-13, 35)
        # a command that finds edges pending adds its own: +40 pending, -15 new, +25 delivered
        c.command(f"quad {' '.join(PAIRS['left'])} 40 {FRAME_CYCLES}")
        c.run_to(c.cycle + 10)
        r = c.command(f"quad {' '.join(PAIRS['left'])} -15 {FRAME_CYCLES}")
        assert r["pending"] == 40 - 15
        c.run_for(0.03)
        assert enc_counts(c) == (12, 35)
        events = [e for e in c.events() if e["ev"] == "quad"]
        assert [(e["a"], e["edges"]) for e in events][:2] == [("PE5", 37), ("PE6", -25)]


def test_quad_edges_survive_a_reset(fw_sensors, sensors_robot):
    """The edges still to come when the MCU resets arrive after it: the firmware counts from 0
    again, and those after its encoders_init are counted."""
    with harness.Control(fw_sensors, robot=sensors_robot, args=["--imu", "0x68"]) as c:
        c.run_for(0.3)
        c.command(f"quad {' '.join(PAIRS['left'])} 100 {2 * FRAME_CYCLES}")
        c.run_to(c.cycle + FRAME_CYCLES)                  # half of them
        c.reset()
        c.run_for(0.3)
        left, right = enc_counts(c)
        assert 0 < left <= 50 and right == 0              # the 50 left, less those before its init
        c.command(f"quad {' '.join(PAIRS['left'])} 8 {FRAME_CYCLES}")
        c.run_for(0.03)
        assert enc_counts(c) == (left + 8, 0)


def test_quad_gap_keeps_a_late_hosts_burst_countable(fw_sensors, sensors_robot):
    """A paced run's host, late, sends many frames' edges at one cycle: without GAP each side's
    sum comes within one frame, closer than the firmware's encoder interrupts can count both
    sides, and edges are lost; with the 4,000 cycles cosim.Paced sends, the span stretches and
    every edge counts."""
    burst = {"left": 60, "right": 100}                  # a frame's edges, 20 frames late

    def send(gap):
        for _ in range(20):
            for side, n in burst.items():
                c.command(f"quad {' '.join(PAIRS[side])} {n} {FRAME_CYCLES}{gap}")
    with harness.Control(fw_sensors, robot=sensors_robot, args=cosim.harness_args(sensors_robot)) as c:
        c.run_for(cosim.RUN_AT_IMU_S)
        c.uart(b"drive 500 100\n")                      # the tick and the gyro's reads busy too
        c.run_for(0.3)
        send("")
        c.run_for(0.05)
        lost = enc_counts(c)
        assert lost[0] < 1200 or lost[1] < 2000          # why GAP is there
        send(f" {cosim.MIN_EDGE_CYCLES}")
        last = [e for e in c.events() if e["ev"] == "quad"][-2:]
        assert [(e["pending"] + e["edges"], e["cycles"]) for e in last] == [
            (1200, 1200 * cosim.MIN_EDGE_CYCLES), (2000, 2000 * cosim.MIN_EDGE_CYCLES)]
        c.run_for(2000 * cosim.MIN_EDGE_CYCLES / 16e6 + 0.01)
        assert enc_counts(c) == (lost[0] + 1200, lost[1] + 2000)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@example(cmds=[("left", 80, 320_000, 0, None), ("left", -80, 320_000, 0, None), ("right", 1, 4000, 7, None)])
@example(cmds=[("right", 2, 4000, 0, None), ("right", 1, 4000, 0, 2001)])   # the last edge still due: GAP spans 2
@given(cmds=st.lists(st.tuples(st.sampled_from(["left", "right"]), st.integers(-80, 80),
                               st.integers(4000, 400_000), st.integers(0, 50_000),
                               st.one_of(st.none(), st.integers(0, 20_000))), min_size=1, max_size=8))
def test_quad_walks_are_counted_exactly(fw_sensors, sensors_robot, cmds):
    """Random `quad` commands, each at least 4,000 cycles an edge (what cosim sends at most), with
    or without a GAP (which stretches the span to GAP cycles an edge where that is longer), run
    to their end (plus a random wait) before the next: the firmware's counts are their sums."""
    with harness.Control(fw_sensors, robot=sensors_robot) as c:
        c.run_for(0.3)
        total = {"left": 0, "right": 0}
        for side, edges, cycles, wait, gap in cmds:
            cycles = max(cycles, 4000 * abs(edges))
            c.command(f"quad {' '.join(PAIRS[side])} {edges} {cycles}" + ("" if gap is None else f" {gap}"))
            ev = [e for e in c.events() if e["ev"] == "quad"][-1]     # an edge of the last may still be due
            span = cycles if gap is None else max(cycles, gap * abs(ev["pending"] + edges))
            assert ev["cycles"] == span
            total[side] += edges
            c.run_to(c.cycle + span + wait)
        assert enc_counts(c) == (total["left"], total["right"])


@pytest.mark.parametrize("line, fragment", [
    ("quad PE5 PC4 3", "expected 'quad PA PB EDGES CYCLES [GAP]'"),
    ("quad PE5 PC4 3 100 4000 1", "expected 'quad PA PB EDGES CYCLES [GAP]'"),
    ("quad PE5 PC4 1 100 -5", "GAP within 0..1000000"),
    ("quad PE5 PE5 3 100", "one pin"),
    ("quad PB5 PC4 3 100", "--servo pin"),
    ("quad PE5 PC4 100 150", "at least 200 cycles"),
    ("quad PE5 PC4 1 0", "CYCLES >= 1"),
    ("quad PZ5 PC4 1 100", "has no pin PZ5"),
    ("quad PE5 PC4 2000000 100000000", "EDGES within"),
])
def test_quad_refusals_name_the_problem(fw_sensors, sensors_robot, line, fragment):
    with harness.Control(fw_sensors, robot=sensors_robot) as c:
        c.run_to(1000)
        with pytest.raises(harness.ControlError, match=re.escape(fragment)):
            c.command(line)
        c.command("quad PE5 PC4 1 100")
        with pytest.raises(harness.ControlError, match="already belongs to the pair PE5 PC4"):
            c.command("quad PE5 PC5 1 100")


# ---- the co-simulation --------------------------------------------------------------------------

YAW_TRUE = """seed = 7
[yaw]
rate_deg_s = 0.05
[gyro]
bias_deg_s = 0.5
noise_deg_s = 0.05
"""
T_A, T_B = 11.5, 24.0          # version lines: at rest after the gyro's bias, at rest after the drives


def drives(t0: float, t1: float, line: str, every_s: float = 0.5):
    """A drive refreshed inside its deadman from t0 to t1 (it stops 1 s after the last)."""
    return [(t0 + k * every_s, line.encode() + b"\n") for k in range(int((t1 - t0) / every_s) + 1)]


def version_fields(line: str) -> dict:
    enc = VERSION_ENC.search(line)
    imu = re.search(r" imu=(\S+)", line)
    out = {}
    if enc:
        out["enc"] = (int(enc[1]), int(enc[2]))
    if imu:
        f = imu[1].split(",")
        out.update(gz=int(f[2]), ready=int(f[6]), bias_q8=int(f[7]), heading=int(f[8]))
    return out


@pytest.fixture(scope="module")
def turn_run(sensors_robot, fw_sensors):
    """At rest through the gyro's bias, a left arc (R 500 mm, 100 mm/s, ~8 s: ~90 degrees), a
    reverse arc the other way (~4 s), at rest again; the version line before and after."""
    true = true_robot.parse(YAW_TRUE, "yaw.toml")
    uart = ([(T_A, b"version\n")] + drives(12.0, 19.5, "drive 500 100") + drives(21.0, 22.0, "drive -800 -100")
            + [(T_B, b"version\n")])
    t = time.perf_counter()
    res = cosim.run(sensors_robot, fw_sensors, true, time_s=T_B + 0.3, uart=uart)
    return res, true, time.perf_counter() - t


def _versions(res):
    lines = [version_fields(line) for line in res.lines if line.startswith("version ")]
    assert len(lines) == 2, res.lines
    return lines


def _heading_deg(path, t_s: float) -> float:
    return math.degrees(float(np.interp(t_s, path.t_s, np.unwrap(path.theta_rad))))


# The firmware's heading against the true one, over a run that starts and ends at rest: at most
# this far apart (measured 0.013 degrees; the gyro's 1/131 deg/s LSB, its noise's share in the
# 512-read bias, the frames' rounding). The floor's yaw turns the robot at rest too, so the bias
# the firmware takes at boot holds it: what the firmware's heading sees is the true turn less
# yaw x time (docs/sim.md).
HEADING_BOUND_DEG = 0.1


def test_the_firmwares_heading_follows_the_true_one(turn_run, sensors_robot):
    res, true, _ = turn_run
    a, b = _versions(res)
    assert a["ready"] == b["ready"] == 1
    lsb = sensors_robot.imu.lsb_per_deg_s
    fw_deg = (b["heading"] - a["heading"]) / 256 / 50 / lsb
    path = res.path
    true_deg = _heading_deg(path, T_B) - _heading_deg(path, T_A)
    yaw = true.disturbance.yaw_deg_s
    assert true_deg > 45                                           # the test turned the robot
    assert abs(fw_deg - (true_deg - yaw * (T_B - T_A))) < HEADING_BOUND_DEG, (fw_deg, true_deg)
    # and the bias it holds is the gyro's bias plus the floor's yaw (at rest both read alike)
    bias_deg_s = a["bias_q8"] / 256 / lsb
    assert abs(bias_deg_s - (true.disturbance.gyro_bias_deg_s + yaw)) < 0.01


def test_a_floor_that_yaws_only_a_rolling_robot_leaves_the_heading_to_the_gyro(sensors_robot, fw_sensors):
    """[yaw] at_rest = false: no turn at rest, so the bias the firmware takes is the gyro's own and
    its heading is the true turn (no yaw x time term), within the same bound."""
    true = true_robot.parse(YAW_TRUE.replace("rate_deg_s = 0.05", "rate_deg_s = 0.05\nat_rest = false"), "y.toml")
    assert not true.disturbance.yaw_at_rest and "yaw +0.05°/s while driven" in true_robot.describe(true)
    uart = [(T_A, b"version\n")] + drives(12.0, 19.5, "drive 500 100") + [(T_B, b"version\n")]
    res = cosim.run(sensors_robot, fw_sensors, true, time_s=T_B + 0.3, uart=uart)
    a, b = _versions(res)
    lsb = sensors_robot.imu.lsb_per_deg_s
    path = res.path
    assert _heading_deg(path, T_A) == 0.0                          # the floor did not turn it at rest
    true_deg = _heading_deg(path, T_B) - _heading_deg(path, T_A)
    assert true_deg > 45
    assert abs((b["heading"] - a["heading"]) / 256 / 50 / lsb - true_deg) < HEADING_BOUND_DEG
    assert abs(a["bias_q8"] / 256 / lsb - true.disturbance.gyro_bias_deg_s) < 0.01


def test_yaw_at_rest_is_a_flag_and_off_without_a_yaw():
    with pytest.raises(UserError, match=r"t.toml: yaw.at_rest: wrong type \(got 'no'; expected true or false\)"):
        true_robot.parse('[yaw]\nat_rest = "no"\n', "t.toml")
    # without a yaw the flag moves nothing: the planner's robot, post hoc
    assert not true_robot.parse("[yaw]\nat_rest = false\n", "t.toml").disturbed


def test_the_firmwares_counts_are_the_physics_counts(turn_run):
    res, _, _ = turn_run
    a, b = _versions(res)
    last = res.poses[-1].encoder_counts
    assert b["enc"] == (last[0], last[1])                          # FL's and FR's: one encoder a side
    assert res.edges.sum(axis=0).tolist() == list(b["enc"])
    # both signs: forward on the arc, then back
    assert res.edges.min() < 0 < res.edges.max()
    assert a["enc"] == (0, 0)                                      # nothing before the drive


def test_the_lockstep_path_is_the_post_hoc_path_of_its_pins(turn_run, sensors_robot):
    """Physics stepped during the run gives what it gives stepping the run's trace afterwards."""
    res, true, _ = turn_run
    t0, cmds = sim.frames_from_trace(res.trace)
    ptrue = true_robot.parse(YAW_TRUE + "[encoders]\ncounts_per_rev = 1410\n", "yaw.toml")
    path, poses = physics.drive(sensors_robot, cmds.t_s, cmds.servo_ocr, cmds.counts, cmds.forward,
                                drive_model.ServoModel.from_robot(sensors_robot), ptrue)
    # to rounding: physics.drive's frame is the frames' median length (float seconds), cosim's 20 ms
    assert np.max(np.abs(path.x_mm - res.path.x_mm)) < 1e-6 and np.max(np.abs(path.y_mm - res.path.y_mm)) < 1e-6
    assert np.max(np.abs(path.theta_rad - res.path.theta_rad)) < 1e-9
    assert [p.encoder_counts for p in poses] == [p.encoder_counts for p in res.poses]
    assert np.allclose([p.gyro_deg_s for p in poses], [p.gyro_deg_s for p in res.poses], rtol=0, atol=1e-9)


def test_without_sensors_sim_true_robot_is_the_post_hoc_run(tmp_path):
    """A robot without [imu]/[encoders] is not co-simulated: the report is sim.run_firmware's."""
    (tmp_path / "yaw.toml").write_text(YAW_TRUE)
    out = json.loads(run_omnigen("sim", "--line-mm", "300", "--true-robot", tmp_path / "yaw.toml", "--json",
                                 check=True).stdout)
    assert "co_simulated" not in out
    robot = robot_mod.load(REPO / "robots" / "zheng2013.toml")
    from omnigen.plan import schedule
    sched = schedule.schedule_for(robot, _line(300), "track")
    elf = sim.firmware_for(robot, sched, "zheng2013.toml")
    rep = sim.run_firmware(robot, sched, elf, drive_model.ServoModel.from_robot(robot),
                           true=true_robot.load(tmp_path / "yaw.toml")).report()
    for key in ("driven_mm", "max_deviation_mm", "end_offset_mm", "end_heading_deg", "max_drift_mm"):
        assert out[key] == rep[key], key
    assert not cosim.sensed(robot)


def _line(length_mm):
    from omnigen.plan import paths
    return paths.line(length_mm)


def test_sim_on_a_sensor_robot_is_co_simulated(tmp_path):
    """With a true robot or without (the robot file's robot then moves the sensors)."""
    (tmp_path / "yaw.toml").write_text(YAW_TRUE)
    args = ("sim", "--robot", SENSORS_ROBOT, "--line-mm", "300")
    out = json.loads(run_omnigen(*args, "--true-robot", tmp_path / "yaw.toml", "--json", check=True).stdout)
    assert out["co_simulated"] is True and out["completed"] is True and out["true_robot"]
    text = run_omnigen(*args, "--true-robot", tmp_path / "yaw.toml", check=True).stdout
    assert "co-simulated: the firmware's gyro and wheel encoders read the simulated robot's motion" in text
    plain = json.loads(run_omnigen(*args, "--json", check=True).stdout)
    assert plain["co_simulated"] is True and plain["completed"] is True and "true_robot" not in plain
    assert plain["max_deviation_mm"] < out["max_deviation_mm"]        # no yawing floor


def test_an_encoder_too_fine_to_count_names_the_file_that_states_it(tmp_path):
    # "cosim: the left or right encoder can turn ... of the true-robot or robot file": which?
    robot = robot_mod.load(SENSORS_ROBOT)
    true = true_robot.parse("[encoders]\ncounts_per_rev = 20000\n", "fine.toml")
    with pytest.raises(UserError) as e:
        cosim.Lockstep(robot, true)
    assert str(e.value).startswith("fine.toml: encoders.counts_per_rev: the left or right encoder can turn 424 ")
    # the robot file's own counts, within what the firmware counts at its wheel limit (3,769), but
    # not at twice it: a true side gain of 2
    fine = tmp_path / "fine_robot.toml"
    fine.write_text(SENSORS_ROBOT.read_text().replace("counts_per_rev = 1410", "counts_per_rev = 3000"))
    robot = robot_mod.load(fine)
    with pytest.raises(UserError) as e:
        cosim.Lockstep(robot, true_robot.parse("[motor_gain]\nleft = 2.0\n", "fast.toml"))
    assert str(e.value).startswith(f"{fine}: encoders.counts_per_rev: "), str(e.value)


@st.composite
def disturbance_files(draw):
    """A true-robot file with a random choice of the floor's and the sensors' sections."""
    out = [f"seed = {draw(st.integers(0, 2**32 - 1))}"]
    if draw(st.booleans()):
        out += ["[contact]", f"rolling_weight = {draw(st.floats(0.2, 5.0))!r}",
                f"side_slip_weight = {draw(st.floats(1.0, 200.0))!r}"]
        if draw(st.booleans()):
            out += ['tyre = "dynamic"', f"stiffness_n = {draw(st.floats(2.0, 200.0))!r}"]
    if draw(st.booleans()):
        out += ["[wheel_slip]", f"fraction = {draw(st.floats(0.0, 0.1))!r}",
                f"correlation_s = {draw(st.floats(0.01, 1.0))!r}"]
    if draw(st.booleans()):
        out += ["[yaw]", f"rate_deg_s = {draw(st.floats(-2.0, 2.0))!r}"]
    if draw(st.booleans()):
        out += ["[gyro]", f"bias_deg_s = {draw(st.floats(-5.0, 5.0))!r}",
                f"noise_deg_s = {draw(st.floats(0.0, 1.0))!r}", f"scale_error = {draw(st.floats(-0.1, 0.1))!r}"]
    if draw(st.booleans()):
        out += ["[encoders]", f"counts_per_rev = {draw(st.integers(1, 20000))}"]
    if draw(st.booleans()):
        out += ["[motor_gain]", f"left = {draw(st.floats(0.8, 1.2))!r}"]
    return "\n".join(out) + "\n"


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@example(text="seed = 1\n[encoders]\ncounts_per_rev = 20000\n")        # too fine for the firmware: one error
@example(text="seed = 0\n[encoders]\ncounts_per_rev = 1\n")            # so coarse the inner wheel counts none
@example(text='seed = 2\n[contact]\ntyre = "dynamic"\n[wheel_slip]\nfraction = 0.1\n[yaw]\nrate_deg_s = -2.0\n')
@given(text=disturbance_files())
def test_random_disturbances_keep_the_counts_exact(fw_sensors, sensors_robot, text):
    true = true_robot.parse(text, "random.toml")
    uart = drives(0.5, 1.5, "drive 400 120") + [(3.2, b"version\n")]
    try:
        res = cosim.run(sensors_robot, fw_sensors, true, time_s=3.4, uart=uart)
    except UserError as e:                 # an encoder too fine for the firmware to count
        cpr = cosim.counts_per_rev(sensors_robot, true)
        assert f"got {cpr} counts/rev" in str(e) and "\n" not in str(e)
        # 80 counts a frame is 4000 a second: a wheel at no more than the robot's 200 mm/s (30 mm
        # radius) times the true side gain turns that many only with this many counts a turn
        gain = max(true_robot.motor_gain(sensors_robot, true, s) for s in ("left", "right"))
        assert cpr > 4000 * 2 * math.pi * 30 / (200 * gain)
        return
    (version,) = [version_fields(line) for line in res.lines if line.startswith("version ")]
    last = res.poses[-1].encoder_counts
    assert version["enc"] == (last[0], last[1])
    assert res.edges.sum(axis=0).tolist() == list(version["enc"])
    assert abs(res.poses[-1].wheel_turn_mm[0]) > 50                 # the drive turned the wheels


def test_a_co_simulated_room_run_and_its_wall_time(sensors_robot, capsys):
    """The 3 x 2 m room on the yawing floor, co-simulated and post hoc (the same firmware, `run` at
    0.5 s): the wall times printed (`pytest -s`; docs/sim.md has the figure)."""
    from omnigen.plan import room as room_mod
    from omnigen.plan.cover_schedule import cover_schedule_for
    sched = cover_schedule_for(sensors_robot, room_mod.rectangle(3000, 2000))
    elf = sim.firmware_for(sensors_robot, sched, SENSORS_ROBOT.name)
    true = true_robot.parse(YAW_TRUE, "yaw.toml")
    model = drive_model.ServoModel.from_robot(sensors_robot)
    t = time.perf_counter()
    plain = sim.run_firmware(sensors_robot, sched, elf, model, true=true)
    t_plain = time.perf_counter() - t
    t = time.perf_counter()
    co = cosim.run_firmware(sensors_robot, sched, elf, model, true=true)
    t_co = time.perf_counter() - t
    with capsys.disabled():
        print(f"\n3 x 2 m room, {co.duration_s:.0f} s: post hoc {t_plain:.2f} s wall, co-simulated {t_co:.2f} s "
              f"({t_co / t_plain:.2f}x; {cosim.RUN_AT_IMU_S - sim.RUN_AT_S:g} s more booting)")
    # the floor turned the robot at rest before `run` (about point A): the run starts that far off
    # the plan's heading, where the plan starts
    t_frames, cmds = sim.frames_from_trace(co.trace)
    first, start = t_frames[0] / 16e6, t_frames[sim._run_start(sensors_robot, cmds.counts)] / 16e6
    x0, y0, th0 = sched.path.pose0
    yaw = math.radians(true.disturbance.yaw_deg_s)
    assert co.path.t_s[0] == 0.0
    assert (co.path.x_mm[0], co.path.y_mm[0]) == pytest.approx((x0, y0), abs=1e-9)
    assert co.path.theta_rad[0] == pytest.approx(th0 + yaw * (start - first), abs=1e-9)
    rep, rep_plain = co.report(), plain.report()
    assert rep["completed"] and rep_plain["completed"]
    # open loop (this firmware steers by no sensor) both cover ~89-90 %; a firmware that holds its
    # heading with the gyro (fed only when co-simulated) may cover more, not less
    assert rep["coverage_pct"] > 85 and rep_plain["coverage_pct"] > 85


def test_a_paced_run_feeds_the_sensors_too(fw_sensors, sensors_robot):
    """`omnigen sim --pty --true-robot` on a sensor robot: cosim.Paced steps the physics from the
    events of a run paced to real time (here 4x) and feeds the sensors; once the robot has
    stopped, the firmware's counts are the physics' (best effort in time, exact in count)."""
    true = true_robot.parse("seed = 3\n[wheel_slip]\nfraction = 0.02\n[gyro]\nbias_deg_s = 0.5\n", "slip.toml")
    args = cosim.harness_args(sensors_robot) + ["--pace", "4"]
    with harness.Control(fw_sensors, robot=sensors_robot, pty=True, args=args) as c:
        paced = cosim.Paced(c, sensors_robot, true)

        def poll_for(seconds):
            end = c.seconds() + seconds
            while c.seconds() < end:
                paced.poll()
                time.sleep(0.002)
        poll_for(0.3)
        for _ in range(4):
            c.uart(b"drive 500 100\n")
            poll_for(0.4)
        poll_for(1.5)                       # the deadman stops it
        # stopped: the physics' counts stand still over 0.2 s (a loaded machine lags the pace, so
        # the stop is awaited, not assumed at a fixed time); then the last edges are out
        for _ in range(50):
            before = paced.lockstep.poses[-1].encoder_counts[:2]
            poll_for(0.2)
            if paced.lockstep.poses[-1].encoder_counts[:2] == before:
                break
        else:
            raise AssertionError("the physics never stopped after the deadman")
        # a late host's last edges may still be coming, stretched to 4,000 cycles an edge
        # (cosim.Paced): ask again, up to a simulated second, until the counts agree
        last = paced.lockstep.poses[-1]
        for _ in range(10):
            c.lines()
            c.uart(b"version\n")
            found = []
            for _ in range(100):
                poll_for(0.02)
                found += [version_fields(line) for line in c.lines() if line.startswith("version ")]
                if found:
                    break
            assert found, "no version line"
            if found[0]["enc"] == last.encoder_counts[:2]:
                break
            poll_for(0.1)
        assert paced.lockstep.poses[-1].encoder_counts[:2] == last.encoder_counts[:2]    # still stopped
        assert found[0]["enc"] == last.encoder_counts[:2] and last.encoder_counts[0] > 100
        # the gyro reads the physics: at rest, the bias (0.5 deg/s: 65.5 LSB at 131 a deg/s, rounded away)
        assert last.gyro_deg_s == pytest.approx(0.5) and found[0]["gz"] == 66


def test_sim_pty_true_robot_feeds_the_sensors(fw_sensors, tmp_path):
    """`omnigen sim --pty --true-robot` on a sensor robot: the pty's path alone, and the encoders
    turn with the physics while a client drives over the pty; SIGTERM ends it (status 0)."""
    import subprocess
    import sys
    import serial
    (tmp_path / "t.toml").write_text("seed = 1\n")
    proc = subprocess.Popen([sys.executable, "-m", "omnigen.cli", "sim", "--pty", "--firmware", str(fw_sensors),
                             "--robot", str(SENSORS_ROBOT), "--true-robot", str(tmp_path / "t.toml")],
                            stdout=subprocess.PIPE, text=True)
    try:
        port_name = proc.stdout.readline().strip()
        assert port_name.startswith("/dev/")
        with serial.Serial(port_name, 38400, timeout=3) as port:
            for _ in range(3):
                port.write(b"drive inf 100\n")
                time.sleep(0.3)
            time.sleep(1.5)                 # the deadman stops it, the last edges go out
            port.reset_input_buffer()
            port.write(b"version\n")
            lines = [port.readline().decode("latin-1") for _ in range(2)]
        (line,) = [s for s in lines if s.startswith("version ")]
        left, right = version_fields(line)["enc"]
        # about 1 s at 100 mm/s: 100 mm of a 188.5 mm wheel turn at 1410 counts
        assert 300 < left == right < 1400
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0


def test_a_reset_mid_run_ends_in_a_result_not_a_crash(fw_sensors, sensors_robot):
    """A reset (here the reset pin, from on_frame) cuts a frame short: the lockstep goes on from
    the firmware's next frame and the trace records the reset (sim.run_firmware then refuses the
    run in one line, as without co-simulation)."""
    seen = []

    def reset_once(c, pose):
        seen.append(pose.t_s)
        if len(seen) == 40:
            c.reset()
    res = cosim.run(sensors_robot, fw_sensors, true_robot.IDEAL, time_s=2.0,
                    uart=drives(0.3, 0.6, "drive inf 100"), on_frame=reset_once)
    assert [cause for _, cause in res.trace.resets] == ["control"]
    assert len(res.poses) > 60 and np.all(np.diff(res.frame_t_s) > 0)


def test_sim_pty_control_feeds_the_sensors_beside_its_commands(fw_sensors, tmp_path):
    """With --control the feeding thread and the command loop share the harness: `uart` drives,
    `pose` answers, `quit` ends it (status 0), and the encoders counted the drive."""
    import subprocess
    import sys
    (tmp_path / "t.toml").write_text("seed = 1\n")
    proc = subprocess.Popen([sys.executable, "-m", "omnigen.cli", "sim", "--pty", "--control", "--firmware",
                             str(fw_sensors), "--robot", str(SENSORS_ROBOT), "--true-robot", str(tmp_path / "t.toml")],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)

    def cmd(line):
        proc.stdin.write(line + "\n")
        proc.stdin.flush()
        return json.loads(proc.stdout.readline())
    try:
        assert proc.stdout.readline().startswith("/dev/")
        assert json.loads(proc.stdout.readline())["hello"] == "omnigen-sim control"
        for _ in range(3):
            assert cmd("uart " + b"drive inf 100\n".hex())["ok"]
            time.sleep(0.3)
        time.sleep(1.5)
        pose = cmd("pose")
        assert pose["ok"] and pose["x_mm"] > 30
        sent = cmd("tx")["total"]
        cmd("uart " + b"version\n".hex())
        time.sleep(0.3)
        out = bytes.fromhex(cmd(f"tx {sent}")["hex"]).decode("latin-1")
        (line,) = [s for s in out.splitlines() if s.startswith("version ")]
        left, right = version_fields(line)["enc"]
        # the counts the physics turned for the distance `pose` reports: 1410 a 188.5 mm turn
        assert left == right == pytest.approx(pose["x_mm"] * 1410 / (2 * math.pi * 30), abs=2)
        assert cmd("quit")["ok"]
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
