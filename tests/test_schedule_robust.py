"""A user's own robot and paths one step off the tuned matrix: the replay stays within the
tolerance and ends on the plan's end (tests/robots/my300.toml, tests/paths/)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from omnigen.plan import paths, planner, schedule as S
from omnigen.model import robot as robot_mod
from omnigen.plan.fit import COARSE_DKAPPA_MAX, fit
from omnigen.plan.tables import tables_for

HERE = Path(__file__).parent
MY300 = HERE / "robots" / "my300.toml"
PATHS = HERE / "paths"


@pytest.fixture(scope="module")
def my300():
    return robot_mod.load(MY300)


def _holds(sch):
    """Within the tolerance everywhere, and ending on the plan's end."""
    assert float(np.max(sch.deviation_mm)) <= sch.tolerance_mm
    assert S.end_miss_mm(sch.replay, sch.plan) <= sch.tolerance_mm
    assert abs(sch.length_mm - sch.plan.length_mm) < 1.0


def test_the_robot_file_is_the_users(my300):
    g = my300.geometry
    assert g.link_mm == 40 and round(g.pivot_distance_mm) == 250           # 400 x 300 mm: 200, 150 either way
    assert (my300.servo.pulse_min_us, my300.servo.pulse_max_us, my300.servo.us_per_deg) == (900, 2100, 10)
    assert my300.mcu.baud == 76800 and my300.motor.max_wheel_speed_mm_s == 250


@pytest.mark.parametrize("speed", [150, 220, 250, 260])
def test_spiral_at_the_speeds_that_strayed(my300, speed):
    # 150 mm/s: the first fit ended 0.05 mm past the plan's end and each refit fed on that
    sch = S.schedule_for(my300, S.default_path(my300), speed_mm_s=speed)
    _holds(sch)


@pytest.mark.parametrize("name, speed", [("hairpin.csv", 250), ("hairpin-wide.csv", 150),
                                         ("hairpin-dense.csv", 200), ("hairpin-narrow.csv", 250)])
def test_hairpins(my300, name, speed):
    sch = S.schedule_for(my300, paths.waypoints(str(PATHS / name)), speed_mm_s=speed)
    _holds(sch)


def test_a_coarse_segment_changes_its_curvature_little(my300):
    """The staircase bias of a 1/16 mm unit stays below COARSE_BIAS_RAD on every coarse piece."""
    pl = S.make_plan(paths.waypoints(str(PATHS / "hairpin-wide.csv")), my300, "track", 150.0, unit_mm=S.GRID_MM)
    kt = np.array(pl.limits.kappa_tol_per_mm(pl.kappa_per_mm))
    table = tables_for(my300)
    pieces = fit(pl, 0.025, kt, [len(pl.s_mm) - 2], pl.jumps.tolist(), int(table.kappa_max_q32) / 2**32)
    coarse = [p for p in pieces if p.coarse]
    assert coarse and all(abs(p.kappa_end - p.kappa_start) <= COARSE_DKAPPA_MAX * (1 + 1e-6) for p in coarse)


def test_the_end_is_moved_onto_the_plans_end(my300, monkeypatch):
    """A fit that ends past the plan's end: the replay's overrun comes off the last segment."""
    real = S.fit

    def long_end(*args, **kwargs):
        pieces = real(*args, **kwargs)
        last = pieces[-1]
        return pieces[:-1] + [S.replace(last, length_u=last.length_u + 40)]       # 0.16 mm (1/256 units) on
    monkeypatch.setattr(S, "fit", long_end)
    sch = S.schedule_for(my300, paths.line(600.0), speed_mm_s=200)
    assert abs(S.end_overrun_mm(sch.replay, sch.plan)) <= 2.0 ** -8
    _holds(sch)


def test_a_profile_of_many_knots_is_kept_as_it_is_not_simplified_for_minutes(monkeypatch):
    """A drawn robot whose follower's profile on a 900 mm circle has 471 knots: its linear
    programmes took 9-144 s each, five minutes in all; beyond SIMPLIFY_MAX_KNOTS the profile is
    fit as it is, within the tolerance."""
    real = planner._minimax_knots
    sizes = []

    def counted(g, *args):
        sizes.append(g.shape[1])
        return real(g, *args)
    monkeypatch.setattr(planner, "_minimax_knots", counted)
    robot = robot_mod.load(HERE / "robots" / "many_knots.toml")
    sch = S.schedule_for(robot, paths.circle(-900.0))
    assert all(n <= planner.SIMPLIFY_MAX_KNOTS for n in sizes), sizes
    _holds(sch)
