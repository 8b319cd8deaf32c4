"""The disturbance description of the true-robot file and the disturbed forward model
(omnigen/model/physics.py): the file's whole space checked in one line, the ideal description
driving today's path bit for bit, each disturbance moving the path the way it must, and the
model stepping one frame at a time as a co-simulation will."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import tomlkit
from conftest import assert_one_error_line, run_omnigen
from hypothesis import HealthCheck, example, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from omnigen.errors import UserError
from omnigen.model import drive_model, physics, true_robot
from omnigen.model.robot import load
from omnigen.plan import cover_schedule as CS
from omnigen.run import sim

ROBOT = load("robots/zheng2013.toml")
SLEW = drive_model.ServoModel.from_robot(ROBOT)
# every disturbance key at its default: the ideal robot, stated in full
IDEAL_STATED = """\
seed = 7
[contact]
rolling_weight = 1.0
side_slip_weight = 100.0
tyre = "kinematic"
[wheel_slip]
fraction = 0.0
correlation_s = 0.1
[yaw]
rate_deg_s = 0.0
[gyro]
bias_deg_s = 0.5
noise_deg_s = 0.05
scale_error = 0.01
[encoders]
counts_per_rev = 360
"""


def _parse(text: str) -> true_robot.TrueRobot:
    return true_robot.parse(text, "true.toml")


@pytest.fixture(scope="module")
def lane_change():
    """The twin's frames of a crab lane change (straight, crab 300 mm left over 1.3 m, straight)."""
    sched = CS.legs_schedule_for(ROBOT, CS.crab_lane_change(ROBOT, 300, 1300))
    cmds, _ = sim.model_commands(ROBOT, sched, tail_frames=sched.tail_frames)
    return cmds


@pytest.fixture(scope="module")
def straight():
    """The twin's frames of a 1 m straight line."""
    from omnigen.plan import schedule
    from omnigen.plan.paths import line
    sched = schedule.schedule_for(ROBOT, line(1000.0), "track")
    cmds, _ = sim.model_commands(ROBOT, sched)
    return cmds


def _drive(cmds, text: str):
    return sim.drive_commands(ROBOT, cmds, SLEW, (0.0, 0.0, 0.0), _parse(text))


# ---- the file: every input one line or a description -------------------------------------------
_KEYS = {s: tuple(k) for s, k in true_robot._DISTURBANCE_KEYS.items()}
_values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**7, 10**7), st.booleans(),
                    st.text(max_size=12), st.sampled_from(["kinematic", "dynamic"]),
                    st.lists(st.integers(0, 3), max_size=2))
_section = st.sampled_from([*_KEYS, "floor", "Yaw"]).flatmap(
    lambda s: st.tuples(st.just(s), st.dictionaries(st.sampled_from([*_KEYS.get(s, ()), "rate", "x"]),
                                                    _values, max_size=4)))


@given(sections=st.lists(_section, max_size=4), seed=st.one_of(st.none(), _values))
@example(sections=[("contact", {"tyre": "dynamic", "stiffness_n": 0.0})], seed=None)
@example(sections=[("encoders", {"counts_per_rev": True})], seed=1.5)
@example(sections=[("yaw", {"rate_deg_s": float("nan")})], seed=None)
@example(sections=[("wheel_slip", {"fraction": 0.5, "correlation_s": 1e-3})], seed=2**32 - 1)
@hsettings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_any_disturbance_file_is_a_description_or_one_line(sections, seed):
    sections = dict(sections)                        # a section stated twice: the last one
    doc = tomlkit.document()
    if seed is not None:
        doc["seed"] = seed
    for name, table in sections.items():
        doc[name] = table
    text = tomlkit.dumps(doc)
    try:
        true = _parse(text)
    except UserError as e:
        msg = str(e)
        assert "\n" not in msg and msg.startswith("true.toml: ")
        assert "(got " in msg and "expected " in msg
        return
    d = true.disturbance
    assert d.rolling_weight > 0 and d.side_slip_weight > 0 and 0 <= d.slip_fraction <= 0.5
    assert d.tyre in true_robot.TYRES and 0 <= d.seed < 2**32
    assert math.isfinite(d.yaw_deg_s) and abs(d.yaw_deg_s) <= 90
    for name, table in sections.items():             # what the file states is what it means
        for key, value in table.items():
            fld = true_robot._DISTURBANCE_KEYS[name][key][0]
            assert getattr(d, fld) == value


@pytest.mark.parametrize("text, fragments", [
    ("[yaw]\nrate_deg_s = 100\n", ("yaw.rate_deg_s: out of range", "<= 90")),
    ("[contact]\nside_slip_weight = 0\n", ("contact.side_slip_weight: out of range", ">= 0.0001")),
    ('[contact]\ntyre = "brush"\n', ("contact.tyre: unknown tyre model", '"dynamic"')),
    ("[wheel_slip]\nfraction = -0.1\n", ("wheel_slip.fraction: out of range", ">= 0")),
    ("[gyro]\nbias = 0.5\n", ("gyro.bias: unknown key", "bias_deg_s")),
    ("[encoders]\ncounts_per_rev = 0\n", ("encoders.counts_per_rev: out of range", ">= 1")),
    ("seed = -3\n", ("seed: out of range", ">= 0")),
    ("[floor]\n", ("floor: unknown section", "[yaw]")),
])
def test_a_bad_disturbance_names_its_key_and_the_fix(text, fragments):
    with pytest.raises(UserError) as e:
        _parse(text)
    assert str(e.value).startswith("true.toml: ") and "\n" not in str(e.value)
    for f in fragments:
        assert f in str(e.value)


def test_a_bad_disturbance_is_one_error_line_exit_2(tmp_path):
    (tmp_path / "bad.toml").write_text("[yaw]\nrate_deg_s = 100\n")
    proc = run_omnigen("sim", "--model", "--line-mm", "300", "--true-robot", tmp_path / "bad.toml")
    assert_one_error_line(proc, str(tmp_path / "bad.toml"), "yaw.rate_deg_s: out of range", "<= 90")


# a weight whose square underflowed was a singular least squares (a LinAlgError traceback), an
# inertia of 1e-300 a non-finite twist (a ValueError traceback; in simavr a garbled gyro command)
_CONTACT_KEYS = ("rolling_weight", "side_slip_weight", "mass_kg", "inertia_kg_m2")
_CONTACT_RANGES = dict(zip(_CONTACT_KEYS, (true_robot.WEIGHT_RANGE, true_robot.WEIGHT_RANGE,
                                           true_robot.MASS_RANGE_KG, true_robot.INERTIA_RANGE_KG_M2)))


@pytest.mark.parametrize("text, key", [
    ("[contact]\nrolling_weight = 1e-300\nside_slip_weight = 1e-300\n", "contact.rolling_weight"),
    ("[contact]\nrolling_weight = 1e-200\n", "contact.rolling_weight"),
    ('[contact]\ntyre = "dynamic"\ninertia_kg_m2 = 1e-300\n', "contact.inertia_kg_m2"),
    ('[contact]\ntyre = "dynamic"\nmass_kg = 1e-300\n', "contact.mass_kg"),
])
def test_a_contact_beyond_the_proven_range_is_one_error_line(tmp_path, text, key):
    (tmp_path / "t.toml").write_text(text)
    proc = run_omnigen("sim", "--model", "--line-mm", "300", "--true-robot", tmp_path / "t.toml")
    assert_one_error_line(proc, str(tmp_path / "t.toml"), f"{key}: out of range", ">= 0.00")


@given(key=st.sampled_from(_CONTACT_KEYS), value=st.floats(min_value=0, exclude_min=True, allow_infinity=False))
@example(key="rolling_weight", value=1e-300)
@example(key="inertia_kg_m2", value=1e-300)
@example(key="side_slip_weight", value=1e-4)
@hsettings(max_examples=200, deadline=None)
def test_a_contact_value_is_refused_or_within_the_range_the_model_is_proven_over(key, value):
    """Any positive value: one line naming the key, or a value test_any_valid_disturbance_drives_a_
    finite_path's range holds (the forward model is finite there)."""
    lo, hi = _CONTACT_RANGES[key]
    try:
        d = _parse(f'[contact]\ntyre = "dynamic"\n{key} = {value!r}\n').disturbance
    except UserError as e:
        assert str(e).startswith(f"true.toml: contact.{key}: out of range") and not lo <= value <= hi
        return
    assert lo <= getattr(d, key) <= hi


# ---- the ideal robot ----------------------------------------------------------------------------
def test_the_ideal_description_drives_todays_path_bit_for_bit(lane_change):
    stated = _parse(IDEAL_STATED)
    assert not stated.disturbed               # the sensors' errors do not move the robot
    today = sim.drive_commands(ROBOT, lane_change, SLEW, (0.0, 0.0, 0.0))
    again = sim.drive_commands(ROBOT, lane_change, SLEW, (0.0, 0.0, 0.0), stated)
    for name in ("t_s", "x_mm", "y_mm", "theta_rad", "servo_deg", "wheel_speed_mm_s", "slip_mm_s"):
        assert np.array_equal(getattr(today, name), getattr(again, name)), name


def test_the_stepped_model_undisturbed_is_the_planners_path(lane_change):
    """The disturbed model with no disturbance is a second, causal implementation of the drive
    model (servo rates per step instead of central differences): it agrees within 1 µm, and
    in heading within 0.15° during a swing (the causal rate turns the chassis half a step
    earlier) and 1e-8 rad after it."""
    today = sim.drive_commands(ROBOT, lane_change, SLEW, (0.0, 0.0, 0.0))
    stepped, poses = physics.drive(ROBOT, lane_change.t_s, lane_change.servo_ocr, lane_change.counts,
                                   lane_change.forward, SLEW)
    assert len(stepped.t_s) == len(today.t_s) and len(poses) == len(lane_change.t_s)
    assert np.max(np.hypot(stepped.x_mm - today.x_mm, stepped.y_mm - today.y_mm)) < 1e-3
    assert np.max(np.abs(stepped.theta_rad - today.theta_rad)) < math.radians(0.15)
    assert abs(stepped.theta_rad[-1] - today.theta_rad[-1]) < 1e-8


def test_one_frame_at_a_time_is_the_whole_run(lane_change):
    """The co-simulation's API: step(frame) -> Pose, frame by frame, gives the batch's path."""
    true = _parse("seed = 3\n[wheel_slip]\nfraction = 0.02\n[yaw]\nrate_deg_s = 0.5\n[encoders]\ncounts_per_rev = 720\n")
    batch, poses = physics.drive(ROBOT, lane_change.t_s, lane_change.servo_ocr, lane_change.counts,
                                 lane_change.forward, SLEW, true)
    phys = physics.Physics(ROBOT, true, SLEW, frame_s=float(np.median(np.diff(lane_change.t_s))))
    for j in range(len(lane_change.t_s)):
        pose = phys.step(lane_change.servo_ocr[:, j], lane_change.counts[:, j], lane_change.forward[:, j],
                         lane_change.t_s[j])
        assert pose == poses[j]
    assert np.array_equal(phys.path().x_mm, batch.x_mm)


# ---- each disturbance moves the path the way it must ---------------------------------------------
@pytest.mark.parametrize("rate_deg_s", [0.05, -0.5, 2.0])
def test_a_yaw_disturbance_turns_a_straight_drive_by_rate_times_time(straight, rate_deg_s):
    path = _drive(straight, f"[yaw]\nrate_deg_s = {rate_deg_s}\n")
    elapsed = path.t_s[-1] - path.t_s[0]
    assert math.degrees(path.theta_rad[-1]) == pytest.approx(rate_deg_s * elapsed, abs=1e-9)
    assert np.sign(path.y_mm[-1]) == np.sign(rate_deg_s)      # counter-clockwise > 0 bends left


def test_isotropic_contact_yaws_the_crab_switch_more(lane_change):
    """The swing into a crab yaws the chassis; with the side-slip weight 1 (not 100) the wheels
    slide across as easily as along, and the yaw grows (-8.47° to -9.62° on this lane change),
    so the crab ends short of its lane."""
    planned = _drive(lane_change, "")
    iso = _drive(lane_change, "[contact]\nside_slip_weight = 1.0\n")
    assert np.degrees(iso.theta_rad.min()) < np.degrees(planned.theta_rad.min()) - 1.0
    assert iso.y_mm[-1] < planned.y_mm[-1] - 10


def test_a_stiff_dynamic_tyre_is_the_isotropic_contact(lane_change):
    """Equal stiffness along and across: at a stiffness far above the chassis' inertia the tyre
    settles within a step, to the least squares with equal weights."""
    iso = _drive(lane_change, "[contact]\nside_slip_weight = 1.0\n")
    stiff = _drive(lane_change, '[contact]\ntyre = "dynamic"\nstiffness_n = 1e5\n')
    soft = _drive(lane_change, '[contact]\ntyre = "dynamic"\nstiffness_n = 0.5\n')
    assert np.max(np.hypot(stiff.x_mm - iso.x_mm, stiff.y_mm - iso.y_mm)) < 0.05
    assert np.max(np.hypot(soft.x_mm - iso.x_mm, soft.y_mm - iso.y_mm)) > 1.0   # a soft tyre lags


def test_wheel_slip_is_seeded_and_of_its_size(straight):
    a = _drive(straight, "seed = 1\n[wheel_slip]\nfraction = 0.02\n")
    again = _drive(straight, "seed = 1\n[wheel_slip]\nfraction = 0.02\n")
    other = _drive(straight, "seed = 2\n[wheel_slip]\nfraction = 0.02\n")
    planned = _drive(straight, "")
    assert np.array_equal(a.x_mm, again.x_mm) and not np.array_equal(a.x_mm, other.x_mm)
    off = abs(a.x_mm[-1] - planned.x_mm[-1])
    assert 0 < off < 0.02 * 1000 * 3           # within three rms of the run's length


def test_the_sensors_read_the_motion(straight):
    true = _parse("seed = 5\n[gyro]\nbias_deg_s = 0.5\nnoise_deg_s = 0.05\nscale_error = 0.1\n"
                  "[encoders]\ncounts_per_rev = 360\n[yaw]\nrate_deg_s = 1.0\n")
    _, poses = physics.drive(ROBOT, straight.t_s, straight.servo_ocr, straight.counts, straight.forward, SLEW, true)
    gyro = np.array([p.gyro_deg_s for p in poses[1:]])
    rate = np.array([p.yaw_rate_deg_s for p in poses[1:]])
    assert np.allclose(rate, 1.0, atol=1e-9)                   # the floor's yaw, nothing else
    resid = gyro - (1.1 * rate + 0.5)
    assert abs(resid.mean()) < 0.01 and resid.std() == pytest.approx(0.05, rel=0.15)
    end = poses[-1]
    per_mm = 360 / (2 * math.pi * ROBOT.geometry.wheel_radius_mm)
    assert end.encoder_counts == tuple(math.floor(t * per_mm) for t in end.wheel_turn_mm)
    assert all(t == pytest.approx(1000, abs=20) for t in end.wheel_turn_mm)


def test_sim_reports_a_disturbed_run(tmp_path):
    (tmp_path / "yaw.toml").write_text("[yaw]\nrate_deg_s = 0.5\n")
    rep = json.loads(run_omnigen("sim", "--model", "--line-mm", "1000", "--json", "--true-robot",
                                 tmp_path / "yaw.toml", check=True).stdout)
    assert rep["end_heading_deg"] == pytest.approx(0.5 * rep["duration_s"], abs=0.05)
    # 9 s at 0.5°/s: 4.5° by the end, the line's end ~ 1000 mm x sin(4.5°) / 2 to the left
    assert rep["end_offset_mm"] > 30 and rep["max_drift_mm"] > 30
    text = run_omnigen("sim", "--model", "--line-mm", "1000", "--true-robot", tmp_path / "yaw.toml",
                       check=True).stdout
    assert "(yaw +0.5°/s, seed 0)" in text and "from the plan's end" in text


# ---- the figures' disturbances -------------------------------------------------------------------
def _control_figures():
    from conftest import load_tool
    return load_tool("control_figures")


def test_the_figures_horn_residual_is_over_the_robot_files_trims():
    """The table's horn offsets are a calibration's residual: on a robot file with trims and
    reversed servos the true robot's servos point the residual away from where the firmware
    means them to."""
    from conftest import REPO
    cf = _control_figures()
    robot = load(REPO / "tests" / "robots" / "other.toml")
    assert any(robot.modules[m].trim_us for m in robot.modules) and any(robot.modules[m].reversed for m in robot.modules)
    texts = dict(cf.disturbances(robot))
    horns = [t for name, t in texts.items() if name.startswith("horn offsets")][0]
    pulses = np.array([[1400.0, 1500.0, 1620.0]] * 4)
    meant = drive_model.servo_physical_deg(robot, true_robot.IDEAL, pulses)
    true = drive_model.servo_physical_deg(robot, _parse(horns[0]), pulses)
    residual = np.array([cf.HORN_RESIDUAL_DEG[m] for m in ("FL", "FR", "RL", "RR")])[:, None]
    assert np.allclose(true - meant, residual, atol=1e-12)
    for files in texts.values():                          # every row is a valid true-robot file
        for text in files:
            _parse(text)


def test_a_disturbance_reaches_a_rooms_coverage_collision_and_end():
    """A room's run on a disturbed true robot is measured on its path: a steady yaw turns the
    rows off the floor, so less of it is covered, the sweep leaves it, the end is off."""
    from omnigen.plan import room as R
    cs = CS.cover_schedule_for(ROBOT, R.rectangle(1200, 800, name="1.2 x 0.8 m"), "best")
    planned = sim.run_model(ROBOT, cs, SLEW, _parse("")).report()
    yawed = sim.run_model(ROBOT, cs, SLEW, _parse("[yaw]\nrate_deg_s = 0.5\n")).report()
    assert yawed["coverage_pct"] < planned["coverage_pct"] - 3
    assert yawed["collision_mm2"] > planned["collision_mm2"] + 1000
    assert yawed["end_offset_mm"] > planned["end_offset_mm"] + 100
    # the robot turned counter-clockwise by about the yaw's rate times the run's time
    assert yawed["end_heading_deg"] == pytest.approx(planned["end_heading_deg"] + 0.5 * yawed["duration_s"], abs=2.0)


@pytest.mark.simavr
def test_a_sessions_pose_steps_only_its_new_frames():
    """`sim --pty --control`'s `pose` on a disturbed true robot: asked twice in a session (the
    trace grown in between) it answers what the whole record through the stepped model gives."""
    from omnigen.plan import paths, schedule
    from omnigen.run import harness
    sched = schedule.schedule_for(ROBOT, paths.line(400.0))
    elf = sim.firmware_for(ROBOT, sched, "robots/zheng2013.toml")
    true = _parse("[yaw]\nrate_deg_s = 2.0\n[wheel_slip]\nfraction = 0.02\n")
    early = harness.run(elf, 2.0, robot=ROBOT, uart=[(sim.RUN_AT_S, b"run\n")])
    late = harness.run(elf, 4.0, robot=ROBOT, uart=[(sim.RUN_AT_S, b"run\n")])
    tracker = sim.TruePose(ROBOT, true)
    first = tracker.pose(early)
    assert first == pytest.approx(sim.true_pose(ROBOT, early, true), abs=1e-6)
    second = tracker.pose(late)
    assert second == pytest.approx(sim.true_pose(ROBOT, late, true), abs=1e-6)
    assert second["x_mm"] > first["x_mm"] + 100 and second["heading_deg"] > first["heading_deg"] + 3


_finite = st.floats(allow_nan=False, allow_infinity=False)


@given(rolling=st.floats(*true_robot.WEIGHT_RANGE), side=st.floats(*true_robot.WEIGHT_RANGE),
       tyre=st.sampled_from(true_robot.TYRES), mass=st.floats(*true_robot.MASS_RANGE_KG),
       inertia=st.floats(*true_robot.INERTIA_RANGE_KG_M2), stiffness=st.floats(1e-3, 1e6),
       slip=st.floats(0, 0.5), corr=st.floats(1e-3, 1e3), yaw=st.floats(-90, 90), seed=st.integers(0, 2**32 - 1))
@example(rolling=1e-4, side=1e4, tyre="dynamic", mass=1e-3, inertia=1e-3, stiffness=1e6, slip=0.5, corr=1e-3,
         yaw=90.0, seed=0)
@example(rolling=1.0, side=100.0, tyre="dynamic", mass=1000.0, inertia=1000.0, stiffness=1e-3, slip=0.0, corr=0.1,
         yaw=0.0, seed=0)
@hsettings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_any_valid_disturbance_drives_a_finite_path(crab_switch, rolling, side, tyre, mass, inertia, stiffness,
                                                    slip, corr, yaw, seed):
    """Over the whole valid space, through a crab switch (servos swinging at rest, then
    driving): a finite path, and a gyro that reads the path's own turn."""
    true = _parse(f"seed = {seed}\n[contact]\nrolling_weight = {rolling!r}\nside_slip_weight = {side!r}\n"
                  f'tyre = "{tyre}"\nmass_kg = {mass!r}\ninertia_kg_m2 = {inertia!r}\nstiffness_n = {stiffness!r}\n'
                  f"[wheel_slip]\nfraction = {slip!r}\ncorrelation_s = {corr!r}\n[yaw]\nrate_deg_s = {yaw!r}\n")
    c = crab_switch
    path, poses = physics.drive(ROBOT, c.t_s, c.servo_ocr, c.counts, c.forward, SLEW, true)
    for a in (path.x_mm, path.y_mm, path.theta_rad, path.slip_mm_s):
        assert np.all(np.isfinite(a))
    turned = sum(p.yaw_rate_deg_s for p in poses) * float(np.median(np.diff(c.t_s)))
    assert turned == pytest.approx(math.degrees(path.theta_rad[-1] - path.theta_rad[0]), abs=1e-6)


@pytest.fixture(scope="module")
def crab_switch(lane_change):
    """80 frames of the lane change around its first swing into the crab."""
    c = lane_change
    j = int(np.flatnonzero(np.any(c.servo_ocr != c.servo_ocr[:, :1], axis=0))[0])
    sl = slice(max(j - 20, 0), j + 60)
    return sim.FrameCommands(c.t_s[sl] - c.t_s[sl][0], c.servo_ocr[:, sl], c.counts[:, sl], c.forward[:, sl])
