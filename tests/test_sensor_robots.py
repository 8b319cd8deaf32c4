"""Robot files with `[imu]` and `[encoders]` anywhere in the schema's ranges (any geometry, servo,
speeds; every gyro setting; encoder pins on every any-edge interrupt or not, B anywhere, counts
a revolution at either end): `omnigen generate` (load, plan, tables, config headers) exits 0 with
the sensors' defines in config.h, or 2 with one `error:` line naming the robot file and a key,
nothing written. Found failures stay below as @examples."""
from __future__ import annotations

import contextlib
import io
import os
import re
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from omnigen import cli
from omnigen.model.robot import IMU_ADDRESSES, SCHEMA
from strategies import number, robot_tables, robot_text

REPO = Path(__file__).resolve().parents[1]
SENSORS = (REPO / "robots" / "zheng2013_sensors.toml").read_text(encoding="utf-8")

# The ATmega128's any-edge interrupts and pins the reference wiring leaves free (PE4 is servo
# RR's, PD0/PD1 the gyro's bus); the drawn pins also reach taken, one-edge and serial pins.
ANY_EDGE = ["PE5", "PE6", "PE7"]
FREE = ["PC4", "PC5", "PC6", "PC7", "PD2", "PD3", "PD4", "PD5", "PD6", "PF1", "PF7", "PG0", "PG4", "PA7"]
OTHERS = ["PE4", "PD0", "PD1", "PE0", "PE1", "PB5", "PA0", "PC0", "PD7", "PG5", "PH0", "D2", "pe5", ""]


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


def _rarely(draw, n: int) -> bool:
    """True about once in n draws (sampled, so that shrinking goes to False, the usual case)."""
    return draw(st.sampled_from([False] * (n - 1) + [True]))


def _mostly(draw, good, bad):
    """One of `good` (a value within the key's range, often an end) 29 times in 30, else one of `bad`."""
    return draw(bad) if _rarely(draw, 30) else draw(st.sampled_from(good))


@st.composite
def imu_tables(draw) -> dict:
    out = {}
    for key, k in SCHEMA["imu"].items():
        if draw(st.booleans()):
            continue                        # the default
        if key == "address":
            out[key] = _mostly(draw, list(IMU_ADDRESSES), st.integers(-1, 300) | st.just("0x68"))
        elif k.choices is not None:
            out[key] = _mostly(draw, list(k.choices), st.sampled_from([0, 3, 2001, "Z", 1.0, True]))
        elif k.type is bool:
            out[key] = draw(st.booleans())
        else:
            out[key] = _mostly(draw, [int(k.lo), int(k.hi), 0, 1234], st.integers(-40000, 40000))
    return out


@st.composite
def encoder_tables(draw) -> dict:
    a = draw(st.permutations(ANY_EDGE))
    b = draw(st.permutations(FREE))
    out = {"left_a": a[0], "left_b": b[0], "right_a": a[1], "right_b": b[1]}
    for key in list(out):
        if _rarely(draw, 40):
            out[key] = draw(st.sampled_from(OTHERS + ANY_EDGE + FREE))
    cpr = SCHEMA["encoders"]["counts_per_rev"]
    out["counts_per_rev"] = draw(number(cpr)) if draw(st.booleans()) else \
        _mostly(draw, [2, 3, 7, 100, 1410, 65535], st.integers(-3, 70000) | st.just(2.5))
    for key in ("left_reversed", "right_reversed", "speed_loop"):
        if draw(st.booleans()):
            out[key] = draw(st.booleans()) if not _rarely(draw, 40) else draw(st.sampled_from([1, "true", 0.5]))
    if _rarely(draw, 60):
        del out[draw(st.sampled_from(sorted(out)))]             # a required key left out
    return out


@st.composite
def sensor_robots(draw) -> str:
    tables = draw(robot_tables(plausible=draw(st.integers(0, 3)) > 0))
    imu = draw(st.none() | imu_tables())
    enc = draw(encoder_tables()) if imu is None else draw(st.none() | encoder_tables())
    text = robot_text(tables)
    for name, t in (("imu", imu), ("encoders", enc)):
        if t is not None:
            text += f"[{name}]\n" + "".join(f"{k} = {_toml(v)}\n" for k, v in t.items())
    return text


PATHS = (["--line-mm", "600"], ["--circle-mm", "-900"], ["--spiral", "--turns", "1"],
         ["--lane-change-mm", "200", "--length-mm", "1500"])


def omnigen(*argv) -> tuple[int, str]:
    """The CLI in this process: (status, stderr); an exception other than its UserError fails the test."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main([str(a) for a in argv])
    return status, err.getvalue()


def _track_robot(**geometry) -> str:
    """The reference robot with both sensors, its geometry and counts a revolution replaced."""
    text = SENSORS
    for key, value in geometry.items():
        section = "encoders" if key == "counts_per_rev" else "geometry"
        text, n = re.subn(rf"(?m)^{key} = .*$", f"{key} = {value!r}", text)
        if not n:
            text = text.replace(f"[{section}]\n", f"[{section}]\n{key} = {value!r}\n", 1)
    return text


# a millimetre robot whose pulse window sets radius_min 50.8 mm: no table within 0.6 ticks there
TINY_TABLE = ('name = "tiny"\n[geometry]\npivot_distance_mm = 1.0\npivot_angle_deg = 1.0\nlink_mm = 1.0\n'
              'link_wheel_angle_deg = 59.0\n[servo]\nmax_deg = 31.0\ncenter_pulse_us = 500.0\npulse_min_us = 160.125\n'
              'pulse_max_us = 840.0\ntrim_range_us = 0.0\n')

# `make explore-sensor-robots` runs more (SENSOR_ROBOT_EXAMPLES)
EXAMPLES = int(os.environ.get("SENSOR_ROBOT_EXAMPLES") or 12)


@settings(max_examples=EXAMPLES, deadline=None, database=None, suppress_health_check=list(HealthCheck))
@given(text=sensor_robots(), path=st.sampled_from(PATHS))
# a track a count's travel exceeds: ENC_BAM_PER_DCOUNT beyond uint32 (a CodegenError traceback)
@example(text=_track_robot(pivot_distance_mm=5.0, link_mm=5.0, counts_per_rev=2), path=PATHS[0])
@example(text=_track_robot(pivot_distance_mm=0.5, link_mm=5.0, counts_per_rev=2), path=PATHS[0])
# a count of 3.1 m: refused only after planning, after the path's warning
@example(text=_track_robot(link_mm=2000.0, wheel_radius_mm=1000.0, counts_per_rev=2), path=PATHS[0])
# the side wheels on the long axis (bench form, track 0): a division by zero
@example(text=SENSORS.replace("pivot_distance_mm = 92.0", "wheelbase_mm = 200.0")
         .replace("pivot_angle_deg = 49.0", "track_mm = 0").replace("link_mm = 75.0", "caster_mm = 75.0")
         .replace("link_wheel_angle_deg = 53.0", "caster_angle_deg = 0"), path=PATHS[0])
# a table that cannot meet the generator's bound: "max_error_ticks: 0.6 not reached", a library
# parameter nobody typed, instead of the robot file and what to change
@example(text=TINY_TABLE + "[imu]\naddress = 104\nclosed_loop = false\n", path=PATHS[0])
# an integer too large for a float (TOML's are unbounded): an OverflowError
@example(text=SENSORS.replace("max_deg = 36.0", "max_deg = 1" + "0" * 400), path=PATHS[0])
# a speed within the schema (> 0) that rounds to a standstill: the planner divided by it
@example(text=SENSORS.replace("max_speed_mm_s = 120.0", "max_speed_mm_s = 5e-324"), path=["--line-mm", "600"])
def test_generate_a_sensor_robot_or_one_error_line(text, path):
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        (work / "robot.toml").write_text(text, encoding="utf-8")
        status, err = omnigen("generate", "--robot", work / "robot.toml", *path, "--out", work / "gen")
        lines = [ln for ln in err.splitlines() if ln.strip()]
        if status != 0:
            assert status == 2, err
            errors = [ln for ln in lines if ln.startswith("error: ")]
            assert len(errors) == 1 and all(ln.startswith(("error: ", "warning: ")) for ln in lines), err
            assert re.match(rf"error: {re.escape(str(work / 'robot.toml'))}: [a-z_]+[\w.\[\]]*: ", errors[0]) \
                or errors[0].startswith("error: --"), errors[0]
            assert not (work / "gen").exists()
            event("error: " + errors[0].split(": ")[2].split(".")[0])
            return
        event("generated")
        config = (work / "gen" / "config.h").read_text()
        assert ("#define IMU_ADDR" in config) == ("\n[imu]\n" in text)
        assert ("#define ENC_BAM_PER_DCOUNT" in config) == ("\n[encoders]\n" in text)


def test_encoder_constants_beyond_uint32_are_refused_when_the_file_loads(tmp_path):
    """A count of difference turning the heading a whole turn (a 30 mm wheel's 2 counts a turn on
    a 14.5 mm track) had been a CodegenError traceback at rendering; every command refuses it now,
    before planning, with the least count that fits (which then generates)."""
    robot = tmp_path / "tiny.toml"
    robot.write_text(_track_robot(pivot_distance_mm=5.0, link_mm=5.0, counts_per_rev=2), encoding="utf-8")
    for cmd in (("generate", "--line-mm", "300", "--out", tmp_path / "gen"), ("schedule", "--line-mm", "300"),
                ("angles", "--radius-mm", "500")):
        status, err = omnigen(*cmd, "--robot", robot)
        assert status == 2 and err.count("\n") == 1, err
        assert err.startswith(f"error: {robot}: encoders.counts_per_rev: 2 counts a revolution of a 30 mm wheel"), err
        assert "a whole turn or more on the 14.5 mm track (a counts_per_rev of at least 3)" in err, err
    assert not (tmp_path / "gen").exists()
    robot.write_text(_track_robot(pivot_distance_mm=5.0, link_mm=5.0, counts_per_rev=3), encoding="utf-8")
    assert omnigen("generate", "--robot", robot, "--line-mm", "300", "--out", tmp_path / "gen")[0] == 0
    bam = int(re.search(r"#define ENC_BAM_PER_DCOUNT (\d+)U", (tmp_path / "gen" / "config.h").read_text()).group(1))
    assert 2**31 < bam < 2**32


def test_a_coarse_count_is_refused_before_the_path_is_planned(tmp_path):
    robot = tmp_path / "coarse.toml"
    robot.write_text(_track_robot(link_mm=2000.0, wheel_radius_mm=1000.0, counts_per_rev=2), encoding="utf-8")
    status, err = omnigen("generate", "--robot", robot, "--line-mm", "300", "--out", tmp_path / "gen")
    assert status == 2 and err.count("\n") == 1 and "warning" not in err, err       # no planning's warning first
    assert "encoders.counts_per_rev: 2 counts a revolution of a 1000 mm wheel are 3141.6 mm a count" in err
    assert "(a counts_per_rev of at least 25)" in err


def test_encoders_on_a_robot_without_a_track_name_the_table(tmp_path):
    robot = tmp_path / "inline.toml"
    robot.write_text(SENSORS.replace("pivot_distance_mm = 92.0", "wheelbase_mm = 200.0")
                     .replace("pivot_angle_deg = 49.0", "track_mm = 0").replace("link_mm = 75.0", "caster_mm = 75.0")
                     .replace("link_wheel_angle_deg = 53.0", "caster_angle_deg = 0"), encoding="utf-8")
    status, err = omnigen("generate", "--robot", robot, "--line-mm", "300", "--out", tmp_path / "gen")
    assert status == 2 and err.count("\n") == 1, err
    assert err.startswith(f"error: {robot}: encoders: the side wheels' contact points are 0 mm apart"), err
    assert "or no [encoders]" in err
    # the same robot without encoders still generates (nothing else needs a track)
    robot.write_text(robot.read_text().split("[encoders]")[0] + "[mcu]" + robot.read_text().split("[mcu]")[1])
    assert omnigen("generate", "--robot", robot, "--line-mm", "300", "--out", tmp_path / "gen")[0] == 0


def test_an_integer_beyond_a_float_in_a_robot_file_is_out_of_range(tmp_path):
    robot = tmp_path / "big.toml"
    robot.write_text(SENSORS.replace("max_deg = 36.0", "max_deg = -1" + "0" * 400), encoding="utf-8")
    status, err = omnigen("angles", "--robot", robot, "--radius-mm", "500")
    assert status == 2 and err == (f"error: {robot}: servo.max_deg: out of range (got -10000000000... (401 digits); "
                                   "expected > 0 and <= 90)\n"), err


def test_a_table_the_generator_cannot_meet_names_the_robot_file(tmp_path):
    robot = tmp_path / "tiny.toml"
    robot.write_text(TINY_TABLE, encoding="utf-8")
    status, err = omnigen("generate", "--robot", robot, "--line-mm", "600", "--out", tmp_path / "gen")
    assert status == 2 and err.count("\n") == 1, err
    assert err.startswith(f"error: {robot}: servo: no table of up to 256 nodes keeps within the generator's 0.6 "
                          "ticks of the float model down to radius_min 50.82 mm, which the pulse window"), err
    assert "got best 0.750 ticks with 2 nodes" in err and "omnigen tables --radius-min-mm R" in err
    # the option named only when it was typed
    status, err = omnigen("tables", "--robot", robot, "--max-error-ticks", "0.6")
    assert status == 2 and err.startswith("error: --max-error-ticks: 0.6 not reached"), err
