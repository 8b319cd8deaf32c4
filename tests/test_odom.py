"""The pose estimate's arithmetic (firmware/core/odom.h): bit-exact with its twin
omnigen/twin/odom.py on the host (the C under AddressSanitizer and UBSan), its sine table, its
accuracy against floating point, and the constants the robot file gives the firmware."""

from __future__ import annotations

import math
import re
import subprocess

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import ctest
from conftest import REPO

from omnigen.gen import board
from omnigen.link import protocol
from omnigen.model import kinematics
from omnigen.model import robot as robot_mod
from omnigen.twin import odom

SENSORS_ROBOT = REPO / "robots" / "zheng2013_sensors.toml"
u32 = st.integers(0, 2**32 - 1)
i32 = st.integers(-2**31, 2**31 - 1)


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    return ctest.build_host("odom_driver", tmp_path_factory.mktemp("odom"), sanitize=True)


def _c(driver, commands):
    return ctest.run(driver, commands=commands)


def test_the_c_sine_table_is_the_twins():
    text = (REPO / "firmware" / "core" / "odom.h").read_text()
    body = re.search(r"ODOM_SIN_Q15\[257\] CORE_CONST_DATA = \{(.*?)\};", text, re.S).group(1)
    assert [int(v) for v in body.replace("\n", " ").split(",") if v.strip()] == odom.sin_table()


@settings(max_examples=200, deadline=None)
@given(angles=st.lists(u32, min_size=1, max_size=50))
@example(angles=[0, 1, 2**30 - 1, 2**30, 2**30 + 1, 2**31 - 1, 2**31, 3 * 2**30, 2**32 - 1, 64, 63, 2**22, 2**22 - 1])
def test_sine_and_cosine_agree_bit_for_bit_and_stay_within_5e_5(driver, angles):
    out = _c(driver, [f"sin {a}" for a in angles])
    for a, line in zip(angles, out):
        s, c = map(int, line.split())
        assert (s, c) == (odom.sin_q15(a), odom.cos_q15(a))
        rad = 2 * math.pi * a / 2**32
        assert abs(s / 32768 - math.sin(rad)) < 5e-5 and abs(c / 32768 - math.cos(rad)) < 5e-5
        assert -32768 <= s <= 32768 and -32768 <= c <= 32768


@settings(max_examples=100, deadline=None)
@given(mm=u32, rl=st.integers(0, 65535), rr=st.integers(0, 65535), dh=i32, bam=u32, dl=i32, dr=i32,
       phi=st.integers(-9000, 9000))
@example(mm=2**32 - 1, rl=1, rr=0, dh=-2**31, bam=2**32 - 1, dl=-2**31, dr=2**31 - 1, phi=-9000)
@example(mm=0, rl=0, rr=0, dh=0, bam=0, dl=0, dr=0, phi=9000)
def test_the_conversions_agree_bit_for_bit(driver, mm, rl, rr, dh, bam, dl, dr, phi):
    out = _c(driver, [f"gain {mm} {rl} {rr}", f"gyro {dh} {bam}", f"enc {dl} {dr} {bam}", f"crab {phi}"])
    assert list(map(int, out)) == [odom.gain_q24(mm, rl, rr), odom.gyro_dth(dh, bam),
                                   odom.encoder_dth(dl, dr, bam), odom.crab_dir(phi)]


step = st.tuples(st.integers(-2000, 2000), st.integers(0, 2**24), i32, u32)


@settings(max_examples=60, deadline=None)
@given(steps=st.lists(step, max_size=120))
@example(steps=[(2000, 2**24, 2**31 - 1, 2**32 - 1)] * 120)       # the widest steps: x and y wrap
@example(steps=[(-2000, 2**24, -2**31, 2**31)] * 50)
@example(steps=[(-1, 1, -1, 0), (1, 1, 1, 0)])                    # floors of small negatives
def test_any_steps_agree_bit_for_bit(driver, steps):
    out = _c(driver, [f"step {d} {g} {t} {a}" for d, g, t, a in steps])
    pose = odom.Pose()
    for (d, g, t, a), line in zip(steps, out):
        pose.step(d, g, t, a)
        assert tuple(map(int, line.split())) == (pose.x_q16, pose.y_q16, pose.th, pose.x_mm, pose.y_mm,
                                                 pose.th_cdeg)


@settings(max_examples=60, deadline=None)
@given(radius_mm=st.floats(150, 5000), ds_counts=st.integers(2, 60), n=st.integers(10, 400),
       th0=st.floats(-math.pi, math.pi), left=st.booleans())
def test_an_arc_of_steps_lands_where_the_circle_does(radius_mm, ds_counts, n, th0, left):
    """Equal steps on a circle (the distance in counts, the turn from it): the chord rule puts
    the end on the circle within 0.02 mm a step plus the table's 5e-5 of the distance."""
    mm_q24 = odom.mm_q24_per_count(30.0, 1410)
    gain = odom.gain_q24(mm_q24, 1 << 14, 1 << 14)
    ds_mm = ds_counts * gain / 2**24
    dth_rad = (1 if left else -1) * ds_mm / radius_mm
    dth = round(dth_rad / (2 * math.pi) * 2**32)
    th0_bam = round(th0 / (2 * math.pi) * 2**32) % 2**32
    pose = odom.Pose(th=th0_bam)
    for _ in range(n):
        pose.step(ds_counts, gain, dth, 0)
    th_q = dth / 2**32 * 2 * math.pi                   # the turn as the steps hold it
    start = th0_bam / 2**32 * 2 * math.pi
    # n equal chords of a circle: the end is the chord of n θ, 2 r sin(n θ / 2), along start + n θ / 2
    r = ds_mm / (2 * math.sin(abs(th_q) / 2))
    chord = 2 * r * math.sin(n * abs(th_q) / 2)
    x, y = chord * math.cos(start + n * th_q / 2), chord * math.sin(start + n * th_q / 2)
    tol = 0.02 * n + 5e-5 * n * ds_mm + 1
    assert abs(odom.mm(pose.x_q16) - x) <= tol and abs(odom.mm(pose.y_q16) - y) <= tol
    assert pose.th == (th0_bam + n * dth) % 2**32


def test_mm_and_cdeg_round_and_cover_their_ranges():
    assert odom.mm(0x8000) == 1 and odom.mm(0x7FFF) == 0 and odom.mm(2**32 - 0x8000) == 0
    assert odom.mm(2**32 - 0x8001) == -1 and odom.mm(0x7FFFFFFF) == 32768 and odom.mm(0x80000000) == -32768
    assert odom.cdeg(0) == 0 and odom.cdeg(2**31) == -18000 and odom.cdeg(2**31 - 1) == 18000
    assert odom.cdeg(2**30) == 9000 and odom.cdeg(3 * 2**30) == -9000
    assert odom.crab_dir(2000) == 2000 * odom.CRAB_BAM_PER_CDEG


def test_the_generated_constants_are_the_robot_files():
    robot = robot_mod.load(SENSORS_ROBOT)
    cfg = board.render_board(robot, SENSORS_ROBOT.name)["config.h"]
    mm_q24 = int(re.search(r"#define ENC_MM_Q24_PER_COUNT (\d+)U", cfg).group(1))
    bam = int(re.search(r"#define ENC_BAM_PER_DCOUNT (\d+)U", cfg).group(1))
    r, cpr = robot.geometry.wheel_radius_mm, robot.encoders.counts_per_rev
    assert mm_q24 == round(2 * math.pi * r / cpr * 2**24) and abs(mm_q24 / 2**24 - 0.13369) < 1e-5
    track = 2 * kinematics.contact_xy_mm(robot.geometry, "FL", kinematics.straight_servo_deg(robot.geometry))[1]
    assert 200 < track < 300
    # a count of difference turns the heading by a count's mm over the track
    assert abs(bam / 2**32 * 2 * math.pi - (mm_q24 / 2**24) / track) < 1e-9
    plain = board.render_board(robot_mod.load(REPO / "robots" / "zheng2013.toml"), "zheng2013.toml")["config.h"]
    assert "ENC_MM_Q24" not in plain


@pytest.mark.parametrize("fs_sel, lsb", [(0, 131.0), (1, 65.5), (2, 32.8), (3, 16.4)])
def test_the_gyro_unit_is_a_turn_in_binary_angle(fs_sel, lsb):
    """A turn of gyro heading units (360 °/s for 1 s at 50 Hz: 360 · LSB · 256 · 50) is 2^32 within
    the Q16 constant's rounding."""
    k = odom.gyro_bam_q16(fs_sel, 50)
    units = 360 * lsb * 256 * 50
    assert abs(units * k / 2**16 - 2**32) <= units / 2**17 + 1


def test_too_few_counts_a_revolution_is_one_error_line(tmp_path):
    text = SENSORS_ROBOT.read_text().replace("counts_per_rev = 1410", "counts_per_rev = 2")
    text = text.replace("wheel_radius_mm = 30.0", "wheel_radius_mm = 90.0")      # 283 mm a count
    path = tmp_path / "r.toml"
    path.write_text(text)
    proc = subprocess.run([str(REPO / ".venv" / "bin" / "omnigen"), "generate", "--robot", str(path),
                           "--line-mm", "500", "--out", str(tmp_path / "gen")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "encoders.counts_per_rev: 2" in lines[0], lines
    assert "at least 3" in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "gen" / "config.h").exists()


# ---- the lines (omnigen.link.protocol) ---------------------------------------------------------------
POSE = "pose t=1234 x=-20 y=315 th=-17999 l=-2147483648 r=2147483647 hs=gyro"
VERSION = ("version fw=0.1.0 tables=2 sched=3 config=2 ee=2 set=1 robot=zheng2013_sensors "
           "sha=69ad670937c9e865 id=F0CC8DA3C6697DFE")


def test_a_pose_line_parses_to_its_fields():
    assert protocol.parse_pose(POSE) == {"t": 1234, "x": -20, "y": 315, "th": -17999, "l": -2**31, "r": 2**31 - 1,
                                         "hs": "gyro"}
    assert [n for n, _, _ in protocol.POSE_FIELDS] == ["t", "x", "y", "th", "l", "r", "hs"]


@pytest.mark.parametrize("line", [POSE.replace(" hs=gyro", ""), POSE.replace("hs=gyro", "hs=imu"),
                                  POSE + " z=1", POSE.replace("x=-20", "x=1.5"), POSE.replace("pose", "tlm", 1),
                                  POSE.replace(" y=315", " y=315 y=316")])
def test_anything_else_is_not_a_pose_line(line):
    with pytest.raises(ValueError):
        protocol.parse_pose(line)


def test_a_version_line_takes_the_sensor_fields_only_as_the_firmware_sends_them():
    plain = protocol.parse_fields(VERSION, "version")
    assert "enc" not in plain and "imu" not in plain
    both = protocol.parse_fields(VERSION + " enc=-5,12 imu=68,01,655,574,0,0,1,-33,8216320", "version")
    assert both["enc"] == (-5, 12) and both["imu"] == (0x68, 0x01, 655, 574, 0, 0, 1, -33, 8216320)
    for bad in (" enc=5", " enc=5,6,7", " imu=68,01,655", " imu=zz,01,1,1,1,1,1,1,1"):
        with pytest.raises(ValueError):
            protocol.parse_fields(VERSION + bad, "version")
    with pytest.raises(ValueError):
        protocol.parse_fields(VERSION.replace(" robot=zheng2013_sensors", ""), "version")


# ---- firmware/pose.c's twin ---------------------------------------------------------------------------
def _estimator(gyro=True):
    mm_q24 = odom.mm_q24_per_count(30.0, 1410)
    return odom.PoseEstimator(mm_q24, 379_800, lambda kappa: (1 << 14, 1 << 14), odom.gyro_bam_q16(0, 50) if gyro else None)


def test_the_estimator_takes_a_new_steering_two_steps_late():
    e = _estimator()
    e.update(odom.STEER_CRAB, 9000, 1, 0, 0, 0)          # staged now: drives the frame after next
    e.update(odom.STEER_CRAB, 9000, 1, 0, 100, 100)      # counts of the frame before: straight
    assert e.pose.y_q16 == 0 and e.pose.x_q16 > 0
    x = e.pose.x_q16
    e.update(odom.STEER_CRAB, 9000, 1, 0, 200, 200)      # the crab's frame: along +y
    assert abs(odom._i32(e.pose.x_q16 - x)) < 2**16 // 100           # across: x moves < 0.01 mm
    assert odom.mm(e.pose.y_q16) == round(200 * odom.mm_q24_per_count(30.0, 1410) / 2**25)


def test_the_estimator_turns_by_the_gyro_only_with_both_ends_good_and_restarts_at_a_run():
    e = _estimator()
    e.update(0, 0, 0, 0, 0, 0, gyro_heading=0, gyro_ok=False)
    e.update(0, 0, 0, 0, -50, 50, gyro_heading=1000, gyro_ok=True)   # first good: the encoders'
    assert e.source == "enc" and e.pose.th == odom.encoder_dth(-50, 50, 379_800) % 2**32
    th = e.pose.th
    e.update(0, 0, 0, 0, -50, 50, gyro_heading=1000 + 2**20, gyro_ok=True)
    assert e.source == "gyro" and e.pose.th == (th + odom.gyro_dth(2**20, odom.gyro_bam_q16(0, 50))) % 2**32
    e.update(0, 0, odom.MODE_RUN, 0, 0, 50, gyro_heading=1000 + 2**20, gyro_ok=True)
    assert (e.pose.x_q16, e.pose.y_q16, e.pose.th) == (0, 0, 0)
    e.update(0, 0, odom.MODE_PAUSE, 256, 100, 150, gyro_heading=1000 + 2**20, gyro_ok=True)
    e.update(0, 0, odom.MODE_RUN, 256, 200, 250, gyro_heading=1000 + 2**20, gyro_ok=True)   # resume: kept
    assert e.pose.x_q16 != 0
    e.update(0, 0, odom.MODE_RUN, 0, 200, 250, gyro_heading=1000 + 2**20, gyro_ok=True)     # `run` again
    assert (e.pose.x_q16, e.pose.y_q16, e.pose.th) == (0, 0, 0)
    plain = _estimator(gyro=False)
    plain.update(0, 0, 0, 0, -5, 5, gyro_heading=123, gyro_ok=True)
    assert plain.source == "enc"
