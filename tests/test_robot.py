"""Robot description: the default file loads; every kind of bad input is one clear line."""
from __future__ import annotations

import json

import pytest
from conftest import assert_one_error_line, run_omnigen

from omnigen.errors import UserError
from omnigen.robot import load, parse


def test_default_robot_loads():
    r = load("robots/zheng2013.toml")
    assert r.name == "zheng2013"
    assert r.geometry.pivot_distance_mm == 92 and r.servo.max_deg == 36
    assert r.pins.servo["FL"].name == "PB5" and r.pins.ir["RR"].name == "PA3"
    assert len(r.sha256) == 64


def _mutate(text, old, new):
    assert old in text, old
    return text.replace(old, new, 1)


BAD = [
    # (replace this, with this, fragments the error line must contain)
    ("link_mm = 75.0", "link_mm = 75.0\nlink_cm = 7.5", ["geometry.link_cm", "unknown key"]),
    ("link_mm = 75.0", "", ["geometry.link_mm", "missing key"]),
    ("link_mm = 75.0", 'link_mm = "75"', ["geometry.link_mm", "wrong type", "got '75'"]),
    ("link_mm = 75.0", "link_mm = -75.0", ["geometry.link_mm", "out of range", "got -75.0"]),
    ("max_deg = 36.0", "max_deg = 360.0", ["servo.max_deg", "out of range"]),
    ('on_clear = "resume"', 'on_clear = "maybe"', ["ir.on_clear", "resume, abort"]),
    ('servo_FL = "PB5"', 'servo_FL = "PC4"', ["pins.servo_FL", "16-bit timer output"]),
    ('dir_FL = "PC0"', 'dir_FL = "PC1"', ["pins.dir_FR", "already used"]),
    ('ir_FL = "PA0"', 'ir_FL = "PE0"', ["pins.ir_FL", "USART0"]),
    ('ir_FL = "PA0"', 'ir_FL = "PG7"', ["pins.ir_FL", "not an ATmega128 pin"]),
    ("f_cpu_hz = 16000000", "f_cpu_hz = 8000000", ["mcu.f_cpu_hz"]),
    ("pulse_min_us = 1000.0", "pulse_min_us = 2500.0", ["servo.pulse_max_us", "not above"]),
    # straight ahead at servo 53 - (90 - 49) = 12°, so a 10° limit has no straight-ahead solution:
    # the limit is what is wrong (12° is a plausible straight-ahead angle)
    ("max_deg = 36.0", "max_deg = 10.0", ["servo.max_deg", "no straight-ahead solution", "12.00°",
                                          "expected servo.max_deg > 12.00°"]),
    ("max_deg = 36.0", "max_deg = 0.7", ["servo.max_deg", "got servo.max_deg = 0.7°"]),
    # straight ahead at 89.5 - 41 = 48.5° of servo zero: the geometry is what is implausible
    ("link_wheel_angle_deg = 53.0", "link_wheel_angle_deg = 89.5",
     ["geometry.link_wheel_angle_deg", "±48.50°", "servo.max_deg = 36°"]),
    # straight ahead FL is 1500 + 12 × 11.11 = 1633.3 µs: with no trim the pulse limit is wrong
    ("pulse_max_us = 2000.0", "pulse_max_us = 1600.0",
     ["servo.pulse_max_us", "straight ahead FL needs 1633.3 µs", "expected pulse_max_us >= 1633.3 µs"]),
    ("pulse_min_us = 1000.0", "pulse_min_us = 1400.0",
     ["servo.pulse_min_us", "straight ahead FR needs 1366.7 µs", "expected pulse_min_us <= 1366.7 µs"]),
    # ... and with a trim that pushes it out, the trim is
    ("[modules.FR]\ntrim_us = 0.0", "[modules.FR]\ntrim_us = -40.0",
     ["modules.FR.trim_us", "1326.7 µs", "trim_us >= -26.7 µs"], ("pulse_min_us = 1000.0", "pulse_min_us = 1340.0")),
    # a trim beyond the range the firmware accepts
    ("[modules.FR]\ntrim_us = 0.0", "[modules.FR]\ntrim_us = -55.0",
     ["modules.FR.trim_us", "beyond servo.trim_range_us", "within ±50 µs"]),
    # a trim range the pulse limits cannot give straight ahead
    ("pulse_min_us = 1000.0", "pulse_min_us = 1340.0", ["servo.trim_range_us", "FR", "trim_range_us < 26.7 µs"]),
    # a wheel limit full duty cannot reach
    ("max_wheel_speed_mm_s = 200.0", "max_wheel_speed_mm_s = 600.0",
     ["motor.max_wheel_speed_mm_s", "above motor.full_duty_speed_mm_s", "got 600", "<= 540 mm/s"]),
    ('name = "zheng2013"', "name = 'x y'", ["name", "plain name"]),
    ("[geometry]", "[geometry\n", ["not valid TOML"]),
]


@pytest.mark.parametrize("old,new,fragments,also", [b if len(b) == 4 else (*b, None) for b in BAD])
def test_bad_robot_file_is_one_line_exit_2(tmp_path, paper_robot_text, old, new, fragments, also):
    path = tmp_path / "bad.toml"
    text = _mutate(paper_robot_text, old, new)
    path.write_text(_mutate(text, *also) if also else text)
    with pytest.raises(UserError) as e:
        load(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg
    assert "(got " in msg and "expected " in msg
    for f in fragments:
        assert f in msg, (f, msg)


def test_cli_reports_bad_robot_with_exit_2(tmp_path, paper_robot_text):
    path = tmp_path / "bad.toml"
    path.write_text(_mutate(paper_robot_text, "link_mm = 75.0", "link_mm = true"))
    proc = run_omnigen("angles", "--robot", path, "--radius", "500")
    assert_one_error_line(proc, f"{path}: geometry.link_mm: wrong type (got True; expected a number)")
    assert proc.stdout == ""


def test_missing_robot_file():
    assert_one_error_line(run_omnigen("angles", "--robot", "nope.toml", "--radius", "500"),
                          "nope.toml", "not found")


def test_defaults_fill_optional_sections(paper_robot_text):
    # A file with only the required keys is complete: the rest comes from the defaults.
    minimal = """name = "mini"
[geometry]
pivot_distance_mm = 92.0
pivot_angle_deg = 49.0
link_mm = 75.0
link_wheel_angle_deg = 53.0
wheel_radius_mm = 30.0
[servo]
max_deg = 36.0
"""
    r = parse(minimal, "mini.toml")
    full = parse(paper_robot_text, "zheng2013.toml")
    assert r.pins == full.pins and r.motor == full.motor and r.drive == full.drive


def test_angles_json_contract():
    proc = run_omnigen("angles", "--radius", "500", "--radius", "-800", "--radius", "inf", "--json", check=True)
    out = json.loads(proc.stdout)
    assert set(out) == {"robot", "radius_min_mm", "radius_straight_mm", "crab_range_deg", "results", "crab"}
    assert out["crab"] == []
    assert out["robot"] == "zheng2013"
    assert [r["radius_mm"] for r in out["results"]] == [500.0, -800.0, None]
    for res in out["results"]:
        assert list(res["modules"]) == ["FL", "FR", "RL", "RR"]
        for m, v in res["modules"].items():
            assert set(v) == {"servo_deg", "heading_deg", "speed_ratio", "pulse_us"}
            assert v["pulse_us"] == pytest.approx(1500 + v["servo_deg"] * 2000 / 180, abs=1e-9)
    straight = out["results"][2]["modules"]
    assert [straight[m]["servo_deg"] for m in ("FL", "FR", "RL", "RR")] == [12.0, -12.0, -12.0, 12.0]
    assert "Infinity" not in proc.stdout and "NaN" not in proc.stdout


def test_angles_negative_radius_spellings():
    a = run_omnigen("angles", "--radius", "-800", "--json", check=True).stdout
    b = run_omnigen("angles", "--radius=-800", "--json", check=True).stdout
    assert a == b


def test_angles_refuses_tight_radius():
    proc = run_omnigen("angles", "--radius", "300")
    assert_one_error_line(proc, "FL", "radius_min_mm = 327.3")
    assert proc.stdout == ""


def test_angles_human_table():
    out = run_omnigen("angles", "--radius", "500", check=True).stdout
    assert "radius_min_mm 327.28" in out
    assert "FL" in out and "+26.795" in out
