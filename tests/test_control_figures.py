"""tools/control_figures.py's closed-loop rows (a smoke test of the tool, not its whole table): the
live `drive inf 100`, re-sent every half deadman, co-simulated on the sensors robot drives the
whole 10 m (a drive not re-sent stops at its deadman, 0.1 m); every closed-loop row's true robot
has the gyro's noise floor unless it states its own gyro; the figure-8's servo has the deadband;
the markers are checked before any run."""
from __future__ import annotations

import pytest

from conftest import REPO

from omnigen.errors import UserError
from omnigen.model import true_robot
from omnigen.model.robot import load
from omnigen.plan import paths, schedule
from omnigen.run import sim

SENSORS = REPO / "robots" / "zheng2013_sensors.toml"


def _cf():
    from conftest import load_tool
    return load_tool("control_figures")


def test_every_closed_loop_row_reads_a_noisy_gyro_and_the_figure8_servo_has_its_deadband():
    cf = _cf()
    robot = load(SENSORS)
    rows = cf.disturbances(robot)
    for name, texts in rows:
        for text in texts:
            tr = true_robot.parse(cf.with_gyro_noise(text), name)
            assert tr.disturbance.gyro_noise_deg_s == pytest.approx(cf.GYRO_NOISE_DEG_S)
    yaw = [t for name, t in rows if name.startswith("steady yaw")][0][0]
    assert not true_robot.parse(yaw).disturbance.yaw_at_rest     # a floor turns a rolling robot only
    servo = cf.figure8_servo(robot)
    assert servo.deadband_deg * robot.servo.us_per_deg == pytest.approx(cf.DEADBAND_US)


def test_the_tool_refuses_a_page_without_its_markers_before_any_run(tmp_path):
    cf = _cf()
    page = tmp_path / "page.md"
    page.write_text("no markers\n")
    with pytest.raises(UserError, match="markers"):
        cf.main(str(REPO / "robots" / "zheng2013.toml"), str(SENSORS), str(page))
    assert page.read_text() == "no markers\n"


@pytest.mark.simavr
def test_the_live_drive_re_sent_within_its_deadman_drives_10_m_co_simulated():
    cf = _cf()
    robot = load(SENSORS)
    elf = str(sim.firmware_for(robot, schedule.schedule_for(robot, paths.line(500.0)), str(SENSORS)))
    _, _, _, (off_mm, heading_deg, driven_mm) = cf._closed_job(
        ("drive", 0, 0, str(SENSORS), elf, cf.with_gyro_noise("")))
    assert driven_mm == pytest.approx(cf.DRIVE_MM, abs=50.0)
    # undisturbed, only the gyro's noise (through the boot's bias estimate) moves it off its line
    assert abs(off_mm) < 100.0 and abs(heading_deg) < 1.0


def test_each_room_cell_is_the_worst_seed_of_its_own_column():
    """A row of several seeds shows, per column, that column's worst seed: the lowest coverage,
    the most area outside the floor (with its depth), the end farthest off, the end heading
    farthest off; a seed best in one column does not hide another's worst."""
    cf = _cf()
    a = dict(coverage_pct=99.1, collision_mm2=25_764.0, outside_depth_mm=13.3, end_offset_mm=5.0, end_heading_deg=-0.44)
    b = dict(coverage_pct=98.6, collision_mm2=37_455.0, outside_depth_mm=22.0, end_offset_mm=15.0, end_heading_deg=0.18)
    c = dict(coverage_pct=99.3, collision_mm2=0.0, outside_depth_mm=0.0, end_offset_mm=2.0, end_heading_deg=0.02)
    assert cf._worst_room([a, b, c]) == ("98.6 %", "37,455 mm², 22 mm deep", "15 mm / -0.44°")
    assert cf._worst_room([c]) == ("99.3 %", "0 mm²", "2 mm / +0.02°")
    f8 = [dict(max_deviation_mm=3.0, end_offset_mm=9.0, end_heading_deg=0.1),
          dict(max_deviation_mm=12.8, end_offset_mm=1.0, end_heading_deg=-0.3)]
    assert cf._worst_figure8(f8) == ("12.8 mm", "9.0 mm / -0.30°")
