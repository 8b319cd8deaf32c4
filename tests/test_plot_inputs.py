"""`schedule --plot` draws whatever schedules: an infeasible stretch that reaches the path's
end (a run's exclusive stop index is not a sample) included."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from omnigen.plan import paths, planner, schedule as S
from omnigen.gen import plotting
from omnigen import resources
from omnigen.model import robot as robot_mod

from conftest import run_omnigen

PATHS = Path(__file__).parent / "paths"
CASES = {
    "circle 200": ["--circle-mm", "200"],
    "polar rose": ["--r", "300*cos(3*theta)", "--theta-range", "0:pi"],
    "ellipse": ["--x", "600*cos(t)", "--y", "250*sin(t)", "--t-range", "0:2*pi"],
    "csv in metres": ["--csv", PATHS / "metres.csv"],
}


@pytest.mark.parametrize("name", CASES)
def test_plot_of_a_stretch_reaching_the_end(name, tmp_path):
    png = tmp_path / "x.png"
    proc = run_omnigen("schedule", *CASES[name], "--plot", png)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_circle_is_infeasible_to_its_end():
    """The case itself: the circle's last sample is over the curvature limit, so the run's stop
    is one past the last index."""
    robot = robot_mod.load(resources.default_robot())
    sch = S.schedule_for(robot, paths.circle(200.0))
    over_k, _, _ = planner.infeasible_masks(sch.path, sch.plan.limits)
    runs = planner._runs(over_k)
    assert runs[-1][1] == len(sch.path.s_mm)
    assert plotting.schedule_png(sch)[:4] == b"\x89PNG"
    assert np.all(over_k)
