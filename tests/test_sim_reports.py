"""`sim` reports what happened: a run an obstacle aborted is not completed, and its figures are
over the part it drove."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import DEFAULT_ROBOT, assert_one_error_line, run_omnigen


@pytest.mark.simavr
def test_an_aborted_run_is_not_completed(tmp_path):
    robot = tmp_path / "abort.toml"
    robot.write_text(DEFAULT_ROBOT.read_text().replace('on_clear = "resume"', 'on_clear = "abort"'))
    scenario = tmp_path / "s.txt"
    scenario.write_text("1.0 FL 0\n2.0 FL 1\n")          # an obstacle from 1 s, cleared at 2 s: the run ends
    rep = json.loads(run_omnigen("sim", "--robot", robot, "--line-mm", "500", "--scenario", scenario, "--json",
                                 check=True).stdout)
    assert (rep["completed"], rep["reason"]) == (False, "aborted")
    assert rep["driven_mm"] < 0.5 * rep["planned_mm"] and rep["planned_mm"] == pytest.approx(500, abs=1)
    text = run_omnigen("sim", "--robot", robot, "--line-mm", "500", "--scenario", scenario, check=True).stdout
    assert "NOT COMPLETED (aborted)" in text and "deviation from the planned path (driven part)" in text


def test_the_servo_deadband_holds_a_servo_until_a_command_leaves_it():
    from omnigen.model import drive_model as dm
    t = np.arange(0, 1.0, 0.02)
    cmd = np.tile(np.linspace(0.0, 1.0, len(t)), (4, 1))         # a slow ramp, 0.02° a frame
    model = dm.ServoModel(float("inf"), 0.0, deadband_deg=0.25)
    angle, _ = dm.servo_response(t, cmd, model, t)
    steps = np.unique(np.round(angle[0], 9))
    # it moves in jumps just over the band, and ends within the band of the last command
    assert len(steps) < len(t) / 5 and np.all(np.diff(steps) > 0.25)
    assert abs(angle[0, -1] - 1.0) <= 0.25
    free, _ = dm.servo_response(t, cmd, dm.ServoModel(float("inf"), 0.0), t)
    np.testing.assert_allclose(free, cmd)


def test_sim_reports_the_deadbands_open_loop_residual(tmp_path):
    robot = tmp_path / "db.toml"
    robot.write_text(DEFAULT_ROBOT.read_text().replace("dead_time_ms = 20.0", "dead_time_ms = 20.0\ndeadband_us = 2.0"))
    rep = json.loads(run_omnigen("sim", "--model", "--robot", robot, "--figure8-mm", "600", "--json",
                                 check=True).stdout)
    plain = json.loads(run_omnigen("sim", "--model", "--figure8-mm", "600", "--json", check=True).stdout)
    assert plain["deadband_residual_mm"] == 0.0 and rep["deadband_residual_mm"] > 1.0
    assert rep["max_deviation_mm"] > plain["max_deviation_mm"]


@pytest.mark.simavr
def test_the_pulse_comparison_uses_the_eeproms_trims(tmp_path):
    """A run with trims set in the EEPROM (as `omnigen config` leaves them): the pulses are
    compared with the trims in force, not the robot file's."""
    from omnigen import resources
    from omnigen.twin import settings, store
    from omnigen.model.robot import load
    robot = load(resources.default_robot())
    specs = settings.specs(robot)
    values = [sp.default for sp in specs]
    fl = next(i for i, sp in enumerate(specs) if sp.setting.key == "modules.FL.trim_us")
    values[fl] = specs[fl].setting.to_fw(10.0)                    # +10 µs: 20 ticks
    ee = bytearray(b"\xff" * store.EEPROM_BYTES)
    ee[:store.SETTINGS_BYTES] = settings.record(robot, values, 1)[:store.SETTINGS_BYTES]
    image = tmp_path / "ee.bin"
    image.write_bytes(bytes(ee))
    assert settings.robot_in_force(robot, bytes(ee)).modules["FL"].trim_us == pytest.approx(10.0)
    rep = json.loads(run_omnigen("sim", "--line-mm", "300", "--eeprom", image, "--json", check=True).stdout)
    assert rep["max_servo_error_ticks"] < 1.0       # the robot file's trims would leave 20 ticks
    # (no horn offset here takes the trim back: the modules fight, the run ends short, and says so)
    assert (rep["completed"], rep["reason"]) == (False, "stopped")


@pytest.mark.parametrize("name, content, fragment", [
    ("dir", None, "cannot read"),                      # was the harness's "omnigen-sim: error: ...", after planning
    ("short.bin", b"\0" * 4095, "not an EEPROM image"),
    ("version", b"Linux version 6\n", "not an EEPROM image"),    # /proc/version: loaded, then not saved
])
def test_a_pty_sessions_eeprom_that_is_not_an_image_is_refused_before_it_starts(tmp_path, name, content, fragment):
    path = tmp_path / name
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    proc = run_omnigen("sim", "--pty", "--line-mm", "150", "--eeprom", path, cwd=tmp_path)
    assert_one_error_line(proc, "--eeprom: ", fragment)
    assert proc.stdout == ""                            # no pty announced
