"""`sim` reports what happened: a run an obstacle aborted is not completed, and its figures are
over the part it drove."""
from __future__ import annotations

import json

import pytest

from conftest import DEFAULT_ROBOT, run_omnigen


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
