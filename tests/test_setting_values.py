"""A setting's value over `omnigen config` (and `check`, `calibrate`, a --load backup) follows the
robot file's rule for its key (omnigen.twin.settings.parse_value / parse_file_value): an integer
key takes no fraction, a flag true or false, an enum one of its choices, a number a finite number,
then the firmware's range. Anything else is one error line naming the key, before the port opens."""
from __future__ import annotations

import math

import pytest
from conftest import REPO, assert_one_error_line, run_omnigen
from hypothesis import example, given, settings as hsettings, strategies as st

from omnigen.errors import UserError
from omnigen.model import robot as robot_mod
from omnigen.twin import settings

ROBOT_FILE = REPO / "robots" / "zheng2013_sensors.toml"
ROBOT = robot_mod.load(ROBOT_FILE)
SPECS = [sp for sp in settings.specs(ROBOT) if sp.available]
BY_KEY = {sp.setting.key: sp for sp in SPECS}
NO_PORT = "/dev/omnigen-no-such-port"


def test_every_kind_of_robot_file_key_is_a_setting_here():
    kinds = {settings.file_type(sp.setting) for sp in SPECS}
    assert kinds == {int, float, bool, str}
    assert {k for k, sp in BY_KEY.items() if settings.file_type(sp.setting) is int} == {
        "drive.drive_timeout_ms", "ir.clear_ms", "imu.gyro_scale_ppm"}


@pytest.mark.parametrize("assignment,fragments", [
    ("imu.gyro_scale_ppm=1.5", ("imu.gyro_scale_ppm", "wrong type", "'1.5'", "an integer, -30000 .. 30000 ppm")),
    ("imu.gyro_scale_ppm=2.0", ("imu.gyro_scale_ppm", "wrong type", "an integer")),
    ("drive.drive_timeout_ms=1e3", ("drive.drive_timeout_ms", "wrong type", "an integer, 20 .. 30000 ms")),
    ("ir.clear_ms=100.5", ("ir.clear_ms", "wrong type", "an integer")),
    ("ir.clear_ms=\u0663", ("ir.clear_ms", "not a value of it", "an integer")),       # an Arabic-Indic 3
    ("ir.clear_ms=" + "9" * 5000, ("ir.clear_ms", "outside what the firmware accepts", "(5000 characters)")),
    ("modules.FL.trim_us=1e308", ("modules.FL.trim_us", "outside what the firmware accepts", "a number")),
    ("modules.FL.trim_us=infinity", ("modules.FL.trim_us", "not a value of it")),
    ("modules.FL.trim_us=1_0", ("modules.FL.trim_us", "not a value of it")),
    ("modules.FL.reversed=2", ("modules.FL.reversed", "true or false")),
    ("ir.on_clear=go", ("ir.on_clear", "not allowed", "resume or abort")),
])
def test_a_value_the_robot_file_would_refuse_is_refused_before_the_port_opens(assignment, fragments):
    proc = run_omnigen("config", "--port", NO_PORT, "--robot", ROBOT_FILE, assignment)
    assert_one_error_line(proc, *fragments)
    assert "no such port" not in proc.stderr


@pytest.mark.parametrize("line,fragments", [
    ('"imu.gyro_scale_ppm" = 1.5', ("imu.gyro_scale_ppm", "wrong type", "an integer")),
    ('"imu.gyro_scale_ppm" = 1.0', ("imu.gyro_scale_ppm", "wrong type", "an integer")),
    ('"imu.gyro_scale_ppm" = "5"', ("imu.gyro_scale_ppm", "wrong type")),
    ('"ir.on_clear" = "Resume"', ("ir.on_clear", "not allowed", "resume or abort")),
    ('"modules.FL.reversed" = 1', ("modules.FL.reversed", "wrong type", "true or false")),
    ('"modules.FL.trim_us" = inf', ("modules.FL.trim_us", "not a value of it")),
])
def test_a_backup_value_the_robot_file_would_refuse_is_refused(tmp_path, line, fragments):
    backup = tmp_path / "bad.toml"
    backup.write_text(f"[omnigen_settings]\nsettings_format = {settings.SETTINGS_FORMAT}\n"
                      f"robot = \"{ROBOT.name}\"\n[settings]\n{line}\n")
    proc = run_omnigen("config", "--port", NO_PORT, "--robot", ROBOT_FILE, "--load", backup)
    assert_one_error_line(proc, "--load", *fragments)
    assert "no such port" not in proc.stderr


def _robot_file_takes(spec, value):
    """The robot file's own check of the key (omnigen.model.robot), then the firmware's range:
    the firmware integer, or None when either refuses."""
    key = robot_mod.schema_key(spec.setting.key)
    try:
        checked = robot_mod._check_value("r.toml", spec.setting.key, key, value)
        fw = spec.setting.to_fw(checked)
    except (UserError, OverflowError):
        return None
    return fw if spec.lo <= fw <= spec.hi else None


TOML_VALUES = st.one_of(st.booleans(), st.integers(-10**6, 10**6), st.integers(), st.floats(),
                        st.floats(-1e5, 1e5), st.sampled_from(["resume", "abort", "Resume", "true", "5", ""]),
                        st.text(max_size=8))


@hsettings(max_examples=400, deadline=None)
@given(spec=st.sampled_from(SPECS), value=TOML_VALUES)
@example(spec=BY_KEY["imu.gyro_scale_ppm"], value=1.5)
@example(spec=BY_KEY["imu.gyro_scale_ppm"], value=1.0)
@example(spec=BY_KEY["ir.clear_ms"], value=10**5000)
@example(spec=BY_KEY["modules.FL.trim_us"], value=1e308)
@example(spec=BY_KEY["ir.on_clear"], value="Resume")
def test_a_backup_takes_exactly_what_the_robot_file_takes(spec, value):
    expected = _robot_file_takes(spec, value)
    try:
        got = settings.parse_file_value(spec, value)
    except UserError as e:
        message = str(e)
        assert expected is None, (value, message)
        assert message.startswith(spec.setting.key + ": ") and "\n" not in message
        assert "expected " in message
        return
    assert got == expected, (value, got, expected)


TYPED = st.one_of(st.integers(-10**6, 10**6).map(str), st.integers().map(str), st.floats().map(repr),
                  st.floats(-1e5, 1e5).map(repr), st.text(max_size=8),
                  st.sampled_from(["1.5", "2.0", "1e3", " 7 ", "+3", "-0", "yes", "off", "RESUME", "abort"]))


@hsettings(max_examples=400, deadline=None)
@given(spec=st.sampled_from(SPECS), text=TYPED)
@example(spec=BY_KEY["imu.gyro_scale_ppm"], text="1.5")
@example(spec=BY_KEY["drive.drive_timeout_ms"], text="1e3")
@example(spec=BY_KEY["modules.FL.trim_us"], text="1e308")
@example(spec=BY_KEY["ir.clear_ms"], text="\u0663")
def test_typed_values_follow_the_robot_files_types(spec, text):
    kind = settings.file_type(spec.setting)
    word = text.strip()
    try:
        got = settings.parse_value(spec, text)
    except UserError as e:
        message = str(e)
        assert message.startswith(spec.setting.key + ": ") and "\n" not in message and "expected " in message
        return
    assert spec.lo <= got <= spec.hi
    if kind is int:            # only an integer literal, and it is the value itself
        assert word.lstrip("+-").isascii() and word.lstrip("+-").isdigit()
        assert got == spec.setting.to_fw(int(word))
    elif kind is float:
        number = float(word)
        assert word.isascii() and math.isfinite(number) and got == spec.setting.to_fw(number)
    elif kind is str:
        assert word.lower() in robot_mod.schema_key(spec.setting.key).choices
    else:
        assert word.lower() in ("true", "false", "1", "0", "yes", "no", "on", "off")


def test_an_integer_of_more_digits_than_python_converts_is_one_error_line(tmp_path):
    huge = "9" * 5000               # tomllib raises a bare ValueError for it, not TOMLDecodeError
    robot = tmp_path / "r.toml"
    robot.write_text(ROBOT_FILE.read_text().replace("[ir]", f"[ir]\nclear_ms = {huge}", 1))
    assert_one_error_line(run_omnigen("tables", "--robot", robot), "r.toml", "more than 4300 digits")
    backup = tmp_path / "b.toml"
    backup.write_text(f"[omnigen_settings]\nsettings_format = {settings.SETTINGS_FORMAT}\nrobot = \"{ROBOT.name}\"\n"
                      f"[settings]\n\"ir.clear_ms\" = {huge}\n")
    proc = run_omnigen("config", "--port", NO_PORT, "--robot", ROBOT_FILE, "--load", backup)
    assert_one_error_line(proc, "--load", "b.toml", "more than 4300 digits")
    (tmp_path / "omnigen.toml").write_text(f"robot = {huge}\n")
    assert_one_error_line(run_omnigen("tables", cwd=tmp_path), "omnigen.toml", "more than 4300 digits")
    assert "bits" in robot_mod.got_text(int(huge[:4000]) ** 2)
