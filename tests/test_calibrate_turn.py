"""`omnigen calibrate gyro --turn` (omnigen/commands/calibrate.py, its maths omnigen/model/gyro_turn.py):
the gyro's scale from a left and a right commanded circle, measured by the wheel encoders.

The maths on the host over its whole input (the chassis' turn from the side distances and the
steering, the sides' disagreement, the scale from two circles), the refusals in one line, and
the command over a pty against `omnigen sim --pty` with a true robot whose gyro reads 2 % high
(co-simulation: the gyro and the encoders read the physics' motion): the scale set is the true
one within the accuracy the command states."""
from __future__ import annotations

import math
import os
import re
import subprocess
import sys

import pytest
from conftest import REPO, assert_one_error_line, run_omnigen
from hypothesis import example, given, settings
from hypothesis import strategies as st

from omnigen.commands.calibrate import curved_radius_max_mm, check_circle
from omnigen.errors import UserError
from omnigen.link import session as link
from omnigen.model import gyro_turn as GT
from omnigen.model import kinematics
from omnigen.model import robot as robot_mod
from omnigen.plan import paths, schedule
from omnigen.plan.compiled import compiled
from omnigen.twin import settings as fw_settings

ROBOT_FILE = REPO / "robots" / "zheng2013_sensors.toml"
ROBOT = robot_mod.load(ROBOT_FILE)
RADIUS_MIN = compiled(ROBOT).table.radius_min_mm
COUNT_MM = GT.mm_per_count(ROBOT)
SPECS = {sp.setting.key: sp for sp in fw_settings.specs(ROBOT)}
EXAMPLES = int(os.environ.get("GYRO_TURN_EXAMPLES", "60"))      # make explore-gyro-turn for more


def rigid(radius_mm: float, turn_deg: float) -> tuple[float, float, object]:
    """The side distances of a turn by `turn_deg` on a circle of `radius_mm` (+ left) with the
    float model's steering: each wheel rolls its speed ratio times the centre's arc."""
    k = 1 / radius_mm
    s = kinematics.inverse(ROBOT.geometry, k)
    arc = math.radians(abs(turn_deg)) * abs(radius_mm)
    ratio = s.speed_ratio[:, 0]
    return float(ratio[0] * arc), float(ratio[1] * arc), s.servo_deg[:, 0]


radius = st.one_of(st.floats(RADIUS_MIN, 1e5), st.floats(-1e5, -RADIUS_MIN))


@example(radius_mm=RADIUS_MIN, turn_deg=360.0, off=0.0)
@example(radius_mm=-1e5, turn_deg=90.0, off=-0.3)
@settings(max_examples=EXAMPLES, deadline=None)
@given(radius_mm=radius, turn_deg=st.floats(GT.TURN_MIN_DEG, GT.TURN_MAX_DEG), off=st.floats(-0.3, 0.3))
def test_the_turn_from_the_side_distances_is_the_steerings(radius_mm, turn_deg, off):
    """Sides that roll as the steering turns give its angle back and agree (0); a side rolling a
    fraction more is that disagreement; one count a side moves the angle by its per_count."""
    left, right, deg = rigid(radius_mm, turn_deg)
    a = GT.turn_angle(ROBOT.geometry, deg, left, right, COUNT_MM)
    sign = 1 if radius_mm > 0 else -1
    assert a.turn_deg == pytest.approx(sign * turn_deg, rel=1e-9)
    assert abs(a.sides_off) < 1e-9
    b = GT.turn_angle(ROBOT.geometry, deg, left * (1 + off), right, COUNT_MM)
    assert b.sides_off == pytest.approx(off, abs=1e-9)
    c = GT.turn_angle(ROBOT.geometry, deg, left + COUNT_MM, right - COUNT_MM, COUNT_MM)
    assert c.turn_deg - a.turn_deg == pytest.approx(a.per_count_deg[0] - a.per_count_deg[1], abs=1e-9)
    assert a.resolution_deg == pytest.approx(abs(a.per_count_deg[0]) + abs(a.per_count_deg[1]))


def circle(name, turn_deg, gyro_deg, counts=None, sides_off=0.0, per_count=(0.0065, 0.0139)):
    want = (1000.0, 2000.0) if name == "left" else (2000.0, 1000.0)
    counts = counts or tuple(round(w / COUNT_MM) for w in want)
    return GT.Circle(name, counts, gyro_deg, want, GT.TurnAngle(turn_deg, sides_off, per_count))


@example(left_deg=360.0, right_deg=360.0, gain=1.03, common_deg=0.0, ppm_now=0)
@example(left_deg=90.0, right_deg=1080.0, gain=0.97, common_deg=-5.0, ppm_now=-30000)
@settings(max_examples=EXAMPLES, deadline=None)
@given(left_deg=st.floats(GT.TURN_MIN_DEG, GT.TURN_MAX_DEG), right_deg=st.floats(GT.TURN_MIN_DEG, GT.TURN_MAX_DEG),
       gain=st.floats(0.97, 1.03), common_deg=st.floats(-5.0, 5.0), ppm_now=st.integers(-30000, 30000))
def test_the_scale_of_two_circles_takes_out_what_both_read_alike(left_deg, right_deg, gain, common_deg, ppm_now):
    """A gyro reading `gain` x the turn, plus an angle both circles read alike (a floor's yaw, a
    bias error over equal durations), read through `ppm_now`: the scale found reads it as the
    encoders' turn, and its accuracy is the circles' resolution over the whole angle."""
    f = 1 + ppm_now / 1e6
    c = (circle("left", left_deg, (gain * left_deg + common_deg) * f),
         circle("right", -right_deg, (-gain * right_deg + common_deg) * f))
    s = GT.scale_of(c, ppm_now)
    assert gain * (1 + s.ppm / 1e6) == pytest.approx(1.0, rel=1e-12)
    assert s.ratio == pytest.approx(gain * f, rel=1e-12)
    assert s.accuracy_ppm == pytest.approx((1 + s.ppm / 1e6) * 2 * 0.0204 / (left_deg + right_deg) * 1e6 + 1.0)


@pytest.mark.parametrize("c, fragments", [
    (circle("left", 180.0, 183.0, counts=(-7000, 14000)), ("the left encoder counted backwards in the left circle",
                                                           "encoders.left_reversed", "omnigen check")),
    (circle("right", -180.0, -183.0, counts=(14000, 12)), ("the right encoder counted only 12",
                                                           "encoders.right_a = 'PE6'")),
    (circle("left", 180.0, 183.0, sides_off=0.06), ("the left side rolled +6.0 % off a turn of the steering",
                                                    "a wheel slipped", "calibrate motors first")),
    (circle("left", 180.0, -183.0), ("the other way", "imu.yaw_sign")),
    (circle("right", -180.0, -12.0), ("read only -12.0°", "imu.yaw_axis")),
])
def test_a_circle_the_encoders_or_the_gyro_did_not_measure_is_refused(c, fragments):
    with pytest.raises(UserError) as e:
        check_circle(c, ROBOT)
    text = str(e.value)
    assert "\n" not in text and "nothing set" in text
    for f in fragments:
        assert f in text, (f, text)
    check_circle(circle(c.name, c.angle.turn_deg, 1.02 * c.angle.turn_deg), ROBOT)    # a good one passes


def test_options_checked_before_the_port_opens(tmp_path):
    base = ("calibrate", "gyro", "--port", "/nonexistent", "--robot", ROBOT_FILE)
    no_enc = tmp_path / "no_encoders.toml"
    text = ROBOT_FILE.read_text()
    no_enc.write_text(text[:text.index("[encoders]")])
    for args, what in (((), "--free-mm: required with --turn"), (("--free-mm", "0"), "--free-mm: not positive"),
                       (("--free-mm", "900", "--turn-deg", "45"), "--turn-deg: out of range (got 45; expected 90..1080"),
                       (("--free-mm", "900", "--angle-deg", "360"), "--angle-deg: not with"),
                       (("--free-mm", "900", "--speed-mm-s", "5"), "--speed-mm-s: too slow"),
                       (("--free-mm", "900", "--bias-only"), "--bias-only: sets nothing (got --turn"),
                       # the robot file's limits too: a radius below radius_min (0.4 rounds to 0 mm: a
                       # ZeroDivisionError once), one whose circle cannot fit (kilometres: planned for as long)
                       (("--free-mm", "900", "--radius-mm", "0.4"),
                        "--radius-mm: below the robot's radius_min (got 0.4;"),
                       (("--free-mm", "900", "--radius-mm", "100"), "expected at least 328 mm"),
                       (("--free-mm", "900", "--radius-mm", "800000"), "--radius-mm: a 360° circle of 800000 mm"),
                       (("--free-mm", "900", "--radius-mm", "5000"), "beyond --free-mm 900")):
        assert_one_error_line(run_omnigen(*base, "--turn", *args), what)
    # calibrate motors' circles the same way, before its port opens
    motors = ("calibrate", "motors", "--port", "/nonexistent", "--robot", ROBOT_FILE, "--free-mm", "900")
    for radius in ("0.4", "-100"):
        assert_one_error_line(run_omnigen(*motors, "--radius-mm", radius),
                              f"--radius-mm: below the robot's radius_min (got {radius};")
    assert_one_error_line(run_omnigen(*motors, "--radius-mm", "800000"),
                          "--radius-mm: a 360° circle of 800000 mm takes the robot 1600000 mm sideways, "
                          "beyond --free-mm 900")
    assert_one_error_line(run_omnigen(*motors, "--radius-mm", "50000", "--turn-deg", "20"),
                          "a 20° circle of 50000 mm takes the robot 3015 mm sideways")
    # a circle that may fit gets as far as the port
    assert_one_error_line(run_omnigen(*motors, "--radius-mm", "2000", "--turn-deg", "20"), "--port /nonexistent")
    # a radius beyond the one the servos resolve drives straight, with room or without; a run of
    # more than a day is a typo: both refused before the port opens (were planned tick by tick)
    curved_max = curved_radius_max_mm(compiled(ROBOT).table)
    measured = ("calibrate", "motors", "--port", "/nonexistent", "--robot", ROBOT_FILE, "--measured-mm", "1000,5,5")
    huge_room = (*motors[:-1], "1e15")
    for args in ((*measured, "--radius-mm", "1e12"), (*measured, "--radius-mm", str(curved_max + 1)),
                 (*huge_room, "--radius-mm", "1e12"), (*huge_room, "--radius-mm", "-3e9"),
                 (*base, "--turn", "--free-mm", "1e15", "--radius-mm", "1e12")):
        assert_one_error_line(run_omnigen(*args), "--radius-mm: a circle the robot cannot steer",
                              f"expected at most {curved_max} mm")
    assert_one_error_line(run_omnigen(*measured, "--radius-mm", str(curved_max)), "--port /nonexistent")
    assert_one_error_line(run_omnigen(*huge_room, "--distance-mm", "1e12"),
                          "--distance-mm: the straight run of 1e+12 mm at 100 mm/s would last", "more than a day")
    assert_one_error_line(run_omnigen(*huge_room, "--radius-mm", "800000", "--speed-mm-s", "50"),
                          "--radius-mm: the left run", "more than a day")
    assert_one_error_line(run_omnigen(*base, "--turn", "--free-mm", "1e15", "--radius-mm", "800000",
                                      "--speed-mm-s", "10"), "--radius-mm: the left run", "more than a day")
    assert_one_error_line(run_omnigen(*base, "--free-mm", "900"), "--free-mm: only with --turn")
    assert_one_error_line(run_omnigen(*base[:-1], no_enc, "--turn", "--free-mm", "900"),
                          "--turn:", "no [encoders] table", "without --turn")


# ---- over a pty, against the co-simulated robot ----------------------------------------------------------
GYRO_SCALE_ERROR = 0.02         # the true gyro reads 2 % high
# The floor's yaw acts only while driving, so the bias at rest does not take it in: each circle's
# gyro reads it and the encoders do not; the two circles' difference takes it out.
TRUE_ROBOT = f"""# a gyro reading 2 % high with a bias, a left motor 1 % fast, a floor adding a yaw while driving
[gyro]
scale_error = {GYRO_SCALE_ERROR!r}
bias_deg_s = 0.3
[motor_gain]
left = 1.01
[yaw]
rate_deg_s = 0.05
at_rest = false
"""
SET = re.compile(r"imu\.gyro_scale_ppm ([+-]\d+) ± (\d+) ppm \(the encoders' 1410 counts a wheel turn")


@pytest.fixture(scope="module")
def elf():
    from omnigen.run import sim
    return sim.firmware_for(ROBOT, schedule.schedule_for(ROBOT, paths.line(150.0)), str(ROBOT_FILE))


@pytest.mark.simavr
def test_the_circles_set_the_true_scale_within_the_stated_accuracy(elf, tmp_path):
    """Two 180° circles at 120 mm/s on the co-simulated robot (real time: the bias at boot, then
    ~20 s of driving): the ppm set makes the true gyro read the true turn, within the accuracy
    printed; the heading hold is back on afterwards."""
    true = tmp_path / "true.toml"
    true.write_text(TRUE_ROBOT)
    proc = subprocess.Popen([sys.executable, "-m", "omnigen.cli", "sim", "--pty", "--firmware", str(elf),
                             "--robot", str(ROBOT_FILE), "--true-robot", str(true)], stdout=subprocess.PIPE, text=True)
    try:
        pty = proc.stdout.readline().strip()
        assert pty.startswith("/dev/")
        r = run_omnigen("calibrate", "gyro", "--port", pty, "--robot", ROBOT_FILE, "--turn", "--free-mm", "1000",
                        "--turn-deg", "180", "--speed-mm-s", "120", "--still-s", "0.5", "--yes")
        assert r.returncode == 0, r.stderr
        print("\n" + "\n".join(line for line in r.stdout.splitlines() if "circle:" in line or "x the turn" in line))
        ppm, accuracy = map(int, SET.search(r.stdout).groups())
        true_ppm = (1 / (1 + GYRO_SCALE_ERROR) - 1) * 1e6                  # -19,608
        assert abs(ppm - true_ppm) <= accuracy, (ppm, true_ppm, accuracy, r.stdout)
        assert accuracy < 200
        assert f"imu.gyro_scale_ppm  0 -> {ppm} ppm" in r.stdout and "stored in the robot's EEPROM" in r.stdout
        # the slow left motor shows as the sides' disagreement, well within what is accepted
        offs = [float(x) for x in re.findall(r"the sides agree with the steering to ([+-][\d.]+) %", r.stdout)]
        assert len(offs) == 2 and all(0.5 < abs(o) < 1.5 for o in offs), offs
        with link.Link(pty, ROBOT.mcu.baud) as ln:
            assert ln.get_setting(SPECS["imu.gyro_scale_ppm"]) == ppm
            assert ln.get_setting(SPECS["imu.closed_loop"]) == 1
        # asked before driving: q quits, nothing moved; too little room: refused before it moves
        base = ("calibrate", "gyro", "--port", pty, "--robot", ROBOT_FILE, "--turn", "--still-s", "0.5")
        q = subprocess.run([sys.executable, "-m", "omnigen.cli", *map(str, base), "--free-mm", "1000"], input="q\n",
                           capture_output=True, text=True, timeout=60, cwd=REPO)
        assert q.returncode == 0 and "Enter: drive, q: quit" in q.stdout and "quit: nothing changed" in q.stdout, q
        assert "circle:" not in q.stdout
        assert_one_error_line(run_omnigen(*base, "--free-mm", "300", "--yes"),
                              "--free-mm: the left circle needs 661 mm", "got 300", "nothing moved")
        with link.Link(pty, ROBOT.mcu.baud) as ln:
            assert ln.get_setting(SPECS["imu.gyro_scale_ppm"]) == ppm
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0


@settings(max_examples=60, deadline=None)
@given(radius=st.one_of(st.integers(300, 3 * 10**6), st.floats(300, 1e13)))
@example(radius=871632)
@example(radius=871633)
def test_a_circle_radius_is_taken_exactly_when_the_firmware_steers_it(radius):
    """steerable_radius_mm takes a radius iff `drive R V`'s κ moves some servo off straight ahead
    in the firmware's lookup (the twin) and is within radius_min."""
    import numpy as np
    from omnigen.commands.calibrate import steerable_radius_mm
    from omnigen.model import calibration
    from omnigen.twin import kin
    table = compiled(ROBOT).table
    r = int(round(radius))
    try:
        steerable_radius_mm(table, radius)
        taken = True
    except UserError as e:
        assert "\n" not in str(e) and str(e).startswith("--radius-mm: ")
        taken = False
    if r > 2**31 - 1:
        assert not taken
        return
    k = calibration.kappa_q32(r)
    ocr = kin.kin_lookup(table, np.array([0, k, -k], dtype=np.int64))[0]
    curved = bool(np.any(ocr[:, 1:] != ocr[:, :1]))
    assert taken == (curved and k <= table.kappa_max_q32), (radius, k)
