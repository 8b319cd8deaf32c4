"""The schedule matrix: five robots x the path kinds (tools/schedule_matrix.py, the table of
docs/schedule.md). Per case: the replay within --tolerance-mm, the segments within 1.5 x
n_min, `sim --model` within 2 mm of the plan; per robot: a figure eight within 2 x its circle
+ 20 segments. A sample runs through the firmware in simavr."""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from conftest import REPO, load_tool

from omnigen.model import drive_model
from omnigen.run import sim
from omnigen.model.robot import load

M = load_tool("schedule_matrix")

# The figure eights drive two 3.1 m loops at one curvature each: the servo pulses' 0.5 us
# resolution (the tables' rounding, up to half a tick per servo) leaves the driven curvature
# up to 3.4e-6 /mm off the command (schedule.md, "What the servos make of it"), which over a loop
# is a heading error of several milliradians. A path beyond the robot is the same: its plan holds
# 1/radius_min for metres. There sim --model is bounded by this, and with the servos at the float
# model's exact angles (the plan itself) by SIM_MAX_MM.
PWM_LIMITED = {"figure-8"}
PWM_LIMITED_MAX_MM = 6.0


@pytest.fixture(scope="module")
def csvs(tmp_path_factory):
    return M.write_csvs(tmp_path_factory.mktemp("matrix"))


@lru_cache(maxsize=None)
def _case(robot_name: str, kind: str, csv_dir: str):
    return M.measure(robot_name, kind, {"two": f"{csv_dir}/two.csv", "many": f"{csv_dir}/many.csv"})


def case(robot_name, kind, csvs):
    from pathlib import Path
    return _case(robot_name, kind, str(Path(csvs["two"]).parent))


CASES = [(r, k) for r in M.ROBOTS for k in M.PATHS]


@pytest.mark.matrix
@pytest.mark.parametrize("robot_name, kind", CASES, ids=[f"{r}-{k}" for r, k in CASES])
def test_matrix_case(robot_name, kind, csvs):
    row, sch = case(robot_name, kind, csvs)
    print(row)
    assert row.max_deviation_mm <= row.tolerance_mm                   # replay within the tolerance
    assert row.segments <= M.N_MIN_RATIO * row.n_min                   # near the fewest possible
    assert row.n_min <= row.segments
    lengths = np.diff(sch.segment_s_mm)
    # no cloud of millimetre segments: never more than three under 2 mm in a row
    short = np.convolve((lengths < 2.0).astype(int), np.ones(4, dtype=int), mode="valid")
    assert short.size == 0 or short.max() < 4
    assert row.sim_exact_mm <= M.SIM_MAX_MM                            # the plan is one the servos follow
    one_curvature_for_metres = kind in PWM_LIMITED or row.departure_mm > 1.0
    assert row.sim_mm <= (PWM_LIMITED_MAX_MM if one_curvature_for_metres else M.SIM_MAX_MM)
    # with the servo deadband (reported, not bounded: open loop cannot remove it): the banded run
    # is within its residual of the run without it, and a path that never steers has none
    assert 0.0 <= row.deadband_residual_mm and row.sim_deadband_mm <= row.sim_mm + row.deadband_residual_mm + 1e-6
    if kind == "CSV, 2 waypoints":
        assert row.deadband_residual_mm == 0.0


@pytest.mark.matrix
@pytest.mark.parametrize("robot_name", list(M.ROBOTS))
def test_matrix_figure8_within_twice_its_circle(robot_name, csvs):
    eight, _ = case(robot_name, "figure-8", csvs)
    circle, _ = case(robot_name, "circle", csvs)
    factor, extra = M.FIGURE8_VS_CIRCLE
    assert eight.segments <= factor * circle.segments + extra


@pytest.mark.matrix
def test_figure8_600_within_twice_the_circle_600():
    from omnigen.plan import paths, schedule
    robot = load(REPO / "robots" / "zheng2013.toml")
    eight = schedule.schedule_for(robot, paths.figure8(600))
    circle = schedule.schedule_for(robot, paths.circle(600))
    assert len(eight.segments) <= 2 * len(circle.segments) + 20
    assert eight.report()["max_deviation_mm"] <= eight.tolerance_mm


# ---- a sample through the firmware in simavr ------------------------------------------------------
@pytest.mark.simavr
@pytest.mark.parametrize("robot_name, kind", [("tight-pulses", "circle"), ("reversed-trims", "lane change")])
def test_matrix_sample_in_simavr(robot_name, kind, csvs):
    row, sch = case(robot_name, kind, csvs)
    robot = load(REPO / M.ROBOTS[robot_name])
    elf = sim.firmware_for(robot, sch, M.ROBOTS[robot_name])
    servo = drive_model.ServoModel.from_robot(robot)
    fw = sim.run_firmware(robot, sch, elf, servo)
    mo = sim.run_model(robot, sch, servo)
    np.testing.assert_array_equal(fw.commands.servo_ocr, mo.commands.servo_ocr)
    np.testing.assert_array_equal(fw.commands.counts, mo.commands.counts)
    rep = fw.report()
    assert rep["finished"] and rep["max_deviation_mm"] <= M.SIM_MAX_MM
