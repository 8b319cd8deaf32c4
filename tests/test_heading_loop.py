"""The heading hold closed through the disturbed forward model, in Python (omnigen.run.twin_loop):
the bit-exact twin of the control tick with its heading hold steps omnigen.model.physics one
frame at a time, the physics' gyro reading feeding the twin of the firmware's gyro estimate with
the firmware's timing (docs/control.md). A 10 m straight at 100 mm/s (what `drive inf 100` commands, as a schedule) under
a steady 0.05 °/s yaw ends within 30 mm of its line closed loop; open loop it drifts ~0.4 m."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import DEFAULT_ROBOT

from omnigen.model import robot as robot_mod
from omnigen.model import true_robot
from omnigen.plan import paths
from omnigen.plan.schedule import schedule_for
from omnigen.run import sim, twin_loop

@pytest.fixture(scope="module", autouse=True)
def loops_once():
    """twin_loop.run memoised for this module: it is deterministic, so a run asked for again (the
    closed-loop table's cell below is the +0.05 °/s closed loop of the straight above) is the
    one already made."""
    from omnigen.model import drive_model as dm
    run, made = twin_loop.run, []

    def once(robot, image, true=true_robot.IDEAL, servo_model=None, heading=True, tail_frames=0, track=True):
        key = (robot, image, true, servo_model or dm.ServoModel.from_robot(robot), heading, tail_frames, track)
        for k, loop in made:
            if k == key:
                return loop
        loop = run(robot, image, true, servo_model, heading, tail_frames, track)
        made.append((key, loop))
        return loop
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(twin_loop, "run", once)
        yield


@pytest.fixture(scope="module")
def straight_10m():
    robot = robot_mod.load(DEFAULT_ROBOT)
    return robot, schedule_for(robot, paths.line(10_000.0), speed_mm_s=100.0)


def _yaw(rate_deg_s: float):
    return true_robot.parse(f"[yaw]\nrate_deg_s = {rate_deg_s!r}\n")


@pytest.mark.parametrize("rate_deg_s", [0.05, -0.05])
def test_a_straight_10_m_under_a_steady_yaw_stays_on_its_line(straight_10m, rate_deg_s):
    robot, sched = straight_10m
    run_c = twin_loop.run(robot, sched.image, _yaw(rate_deg_s), heading=True)
    closed, on = run_c.poses, run_c.closed
    opened = twin_loop.run(robot, sched.image, _yaw(rate_deg_s), heading=False).poses
    end_c, end_o = closed[-1], opened[-1]
    off_c, off_o = end_c.y_mm, end_o.y_mm
    worst_c = max(abs(p.y_mm) for p in closed)
    print(f"\n10 m straight at 100 mm/s, yaw {rate_deg_s:+} °/s: closed loop {off_c:+.1f} mm off its line "
          f"(worst {worst_c:.1f} mm), heading {math.degrees(end_c.theta_rad):+.3f}°, {end_c.x_mm:.0f} mm driven; "
          f"open loop {off_o:+.1f} mm, {math.degrees(end_o.theta_rad):+.2f}°")
    ticks = np.flatnonzero(on)
    assert ticks[0] <= 1 and np.all(on[ticks[0]:ticks[-1] + 1]) and not on[-1]    # closed from start to end
    assert end_c.x_mm == pytest.approx(10_000.0, abs=30)
    # the heading within the gyro's resolution: a true rate under half an LSB (0.0076 °/s) reads 0
    assert worst_c <= 30.0 and abs(math.degrees(end_c.theta_rad)) <= 0.5
    assert abs(off_o) >= 300.0 and np.sign(off_o) == np.sign(rate_deg_s)     # the drift it removes


def test_without_a_disturbance_the_closed_loop_changes_nothing_the_gyro_can_see(straight_10m):
    """On the planner's own model the straight is straight: the loop stays at zero correction,
    so the driven path is the open loop's."""
    robot, sched = straight_10m
    closed = twin_loop.run(robot, sched.image, true_robot.IDEAL, heading=True).poses
    opened = twin_loop.run(robot, sched.image, true_robot.IDEAL, heading=False).poses
    assert np.allclose([(p.x_mm, p.y_mm) for p in closed], [(p.x_mm, p.y_mm) for p in opened], atol=1e-6, rtol=0)


def test_open_loop_the_frames_are_the_twins_as_the_simulator_takes_them(straight_10m):
    """heading=False: the frames are sim.model_commands' (the twin's run, the pins it drives),
    the tail included: the lockstep's frame convention is the simulator's."""
    robot, sched = straight_10m
    loop = twin_loop.run(robot, sched.image, heading=False, tail_frames=5)
    cmds, kappa = sim.model_commands(robot, sched, tail_frames=5)
    assert np.array_equal(loop.servo_ocr, cmds.servo_ocr) and np.array_equal(loop.counts, cmds.counts)
    driven = loop.counts.sum(axis=0) > 0
    assert np.array_equal(loop.forward[:, driven], cmds.forward[:, driven])
    assert np.array_equal(loop.kappa_q32[:len(kappa)], kappa)


def _closed_loop_figures():
    from conftest import load_tool
    return load_tool("closed_loop_figures")


def test_the_closed_loop_table_measures_the_straight_as_the_open_loop_one_and_writes_between_its_markers(
        straight_10m, tmp_path):
    """tools/closed_loop_figures.py's straight cell is the twin loop's path off its line at 10 m
    (worst of the seeds); the markers it fills are in docs/control.md, and a page without them is
    refused in one line, nothing written."""
    from conftest import REPO
    from omnigen.model import drive_model as dm
    clf = _closed_loop_figures()
    robot, sched = straight_10m
    servo = dm.ServoModel.from_robot(robot)
    cell, = clf._drive_cells(robot, servo, sched, [_yaw(0.05)])
    assert cell == "+10.5 mm / +0.11°"
    text = (REPO / "docs" / "control.md").read_text(encoding="utf-8")
    assert text.count(clf.BEGIN) == 1 and text.count(clf.END) == 1
    page = tmp_path / "page.md"
    page.write_text("no markers\n")
    from omnigen.errors import UserError
    with pytest.raises(UserError, match="markers"):
        clf._write(str(page), ["| a | table |"])
    assert page.read_text() == "no markers\n"
    page.write_text(f"before\n{clf.BEGIN}\nold\n{clf.END}\nafter\n")
    clf._write(str(page), ["| a | table |"])
    assert page.read_text() == f"before\n{clf.BEGIN}\n| a | table |\n{clf.END}\nafter\n"
