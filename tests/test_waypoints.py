"""Waypoints as a user means them: drawn and measured, any user path reversed, the plan
exported (CSV / GeoJSON in mm)."""
from __future__ import annotations

import csv
import math
import re
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from omnigen.plan import paths, schedule as S
from omnigen import resources
from omnigen.model import robot as robot_mod
from omnigen.errors import ParamError

from conftest import assert_one_error_line, run_omnigen

PATHS = Path(__file__).parent / "paths"


@pytest.fixture(scope="module")
def robot():
    return robot_mod.load(resources.default_robot())


def test_a_waypoint_off_the_plan_is_reported(robot):
    sch = S.schedule_for(robot, paths.waypoints(str(PATHS / "hairpin.csv")))
    r = sch.report()
    d = sch.waypoint_departures_mm()
    assert len(d) == 9 and r["waypoint_departure_mm"] == pytest.approx(float(d.max()), abs=1e-3)
    assert r["waypoints_off"] == [i + 1 for i in range(9) if d[i] > 1.0] and r["waypoints_off"]
    assert "waypoints more than 1 mm off the plan" in sch.waypoint_note()
    # a path without waypoints has no such keys
    assert "waypoints_off" not in S.schedule_for(robot, paths.line(500.0)).report()


def test_reverse_drives_the_curve_from_its_end(robot):
    fwd = paths.explicit("100*sin(x/200)", "0:1000")
    back = paths.reverse(fwd)
    assert back.pose0[:2] == pytest.approx((fwd.x_mm[-1], fwd.y_mm[-1]))
    assert np.allclose(back.kappa_per_mm, -fwd.kappa_per_mm[::-1])
    assert back.length_mm == pytest.approx(fwd.length_mm) and back.s_mm[0] == 0
    sch = S.schedule_for(robot, back)
    assert float(np.max(sch.deviation_mm)) <= sch.tolerance_mm
    assert np.hypot(sch.replay.x_mm[-1] - fwd.x_mm[0], sch.replay.y_mm[-1] - fwd.y_mm[0]) < 20.0


def test_reverse_does_not_apply_to_a_room():
    assert_one_error_line(run_omnigen("schedule", "--room-mm", "2000x1500", "--reverse"), "--reverse", "room")


def test_export_csv_and_geojson(tmp_path):
    c, g = tmp_path / "p.csv", tmp_path / "p.geojson"
    run_omnigen("schedule", "--lane-change-mm", "300", "--length-mm", "1500", "--export", c, check=True)
    run_omnigen("schedule", "--lane-change-mm", "300", "--length-mm", "1500", "--export", g, check=True)
    rows = list(csv.DictReader(c.open()))
    assert list(rows[0]) == list(S.EXPORT_COLUMNS)
    s = np.array([float(r["s_mm"]) for r in rows])
    assert np.allclose(np.diff(s)[:-1], 10.0) and s[-1] > 1500
    t = np.array([float(r["t_s"]) for r in rows])
    assert np.all(np.diff(t) > 0) and max(float(r["speed_mm_s"]) for r in rows) <= 120.0 + 1e-6
    doc = json.loads(g.read_text())
    line, *points = doc["features"]
    assert line["geometry"]["type"] == "LineString" and len(points) == len(rows)
    assert points[5]["properties"]["s_mm"] == pytest.approx(50.0)


def test_export_names_a_bad_file_and_writes_nothing(tmp_path):
    proc = run_omnigen("schedule", "--line-mm", "500", "--export", tmp_path / "p.txt", "--out", tmp_path / "o")
    assert_one_error_line(proc, "--export", "FILE.csv or FILE.geojson")
    assert not (tmp_path / "o").exists()


def test_fillets_keep_the_legs_straight_and_inside():
    f = str(PATHS / "rectangle.csv")
    fil = paths.fillet_waypoints(f, 400.0)
    spl = paths.waypoints(f)
    # the fillet path ends on the last waypoint, never leaves the polyline's box; the spline bulges
    assert np.hypot(fil.x_mm[-1] - 0.0, fil.y_mm[-1] - 200.0) < 0.01
    assert fil.x_mm.min() > -1e-3 and fil.x_mm.max() < 1500 + 1e-3 and fil.y_mm.max() < 1000 + 1e-3
    assert spl.x_mm.max() > 1500 + 20 or spl.y_mm.max() > 1000 + 20 or spl.x_mm.min() < -20
    # straight legs and arcs of exactly 1/R between them
    assert set(np.round(np.unique(np.abs(fil.kappa_per_mm)) * 400, 9)) == {0.0, 1.0}
    assert np.all(np.abs(np.diff(fil.heading_rad)) < 1.0 / 400 * fil.spacing_mm * (1 + 1e-9))


def test_corner_radius_checked_against_radius_min_and_the_legs(tmp_path):
    f = PATHS / "rectangle.csv"
    assert_one_error_line(run_omnigen("schedule", "--csv", f, "--corners", "fillet", "--corner-radius-mm", "100"),
                          "--corner-radius-mm", "radius_min 327.28")
    assert_one_error_line(run_omnigen("schedule", "--csv", f, "--corners", "fillet", "--corner-radius-mm", "700"),
                          "--corner-radius-mm", "leg 2")
    assert_one_error_line(run_omnigen("schedule", "--line-mm", "500", "--corners", "fillet"), "--corners", "--csv")
    proc = run_omnigen("schedule", "--csv", f, "--corners", "fillet", "--json", check=True)
    r = json.loads(proc.stdout)
    assert r["max_deviation_mm"] <= 0.05 and r["waypoints_off"]        # the corners are cut by the fillets


def _corner_checks(path, pts, radius_mm):
    """A rounded polyline: from the first waypoint to the last, curvature within 1/R, the legs
    straight (samples of zero curvature on the polyline)."""
    # a step across a corner's end is an arc of the step's mean curvature: up to about h^2 / 8R
    # off at each of the corner's ends (the heading stays exact)
    corners = max(len(pts) - 2, 0)
    tol = 1e-3 + 1e-7 * path.length_mm + corners * path.spacing_mm ** 2 / (2 * radius_mm)
    assert np.hypot(path.x_mm[0] - pts[0, 0], path.y_mm[0] - pts[0, 1]) <= tol
    assert np.hypot(path.x_mm[-1] - pts[-1, 0], path.y_mm[-1] - pts[-1, 1]) <= tol
    assert np.max(np.abs(path.kappa_per_mm)) <= (1 + 1e-9) / radius_mm
    straight = path.kappa_per_mm == 0
    if straight.any():
        # every leg, not distance_to_polyline's eight nearest vertices: those can all be short
        # legs' (eight 20 mm legs, then one of 385 mm) while the nearest leg is the long one
        qx, qy = path.x_mm[straight][:, None], path.y_mm[straight][:, None]
        dist = paths._segment_distance(qx, qy, pts[:-1, 0], pts[:-1, 1], pts[1:, 0], pts[1:, 1]).min(axis=1)
        assert dist.max() <= tol


def test_clothoid_corners_are_curvature_continuous():
    f = str(PATHS / "rectangle.csv")
    clo = paths.fillet_waypoints(f, 250.0, clothoid=True)
    fil = paths.fillet_waypoints(f, 250.0)
    pts = paths.read_waypoints(f)
    _corner_checks(clo, pts, 250.0)
    assert clo.x_mm.min() > -1e-3 and clo.x_mm.max() < 1500 + 1e-3 and clo.y_mm.max() < 1000 + 1e-3
    # the curvature ramps at 1/(R^2 |turn|) (90° corners) instead of stepping by 1/R as a fillet's does
    ramp = 1.0 / (250.0**2 * np.pi / 2)
    assert np.max(np.abs(np.diff(clo.kappa_per_mm))) <= ramp * clo.spacing_mm * (1 + 1e-6)
    assert np.max(np.abs(np.diff(fil.kappa_per_mm))) == pytest.approx(1 / 250)
    assert np.max(np.abs(clo.kappa_per_mm)) == pytest.approx(1 / 250, rel=1e-3)     # reached at each middle
    assert "clothoid corners of radius 250 mm" in clo.description


def test_clothoid_radius_checked_against_radius_min_and_the_legs(tmp_path):
    f = PATHS / "rectangle.csv"
    assert_one_error_line(run_omnigen("schedule", "--csv", f, "--corners", "clothoid", "--corner-radius-mm", "100"),
                          "--corner-radius-mm", "radius_min 327.28")
    # a clothoid corner takes more of its legs than the arc: 500 mm fits as a fillet, not as clothoids
    paths.fillet_waypoints(str(f), 500.0)
    assert_one_error_line(run_omnigen("schedule", "--csv", f, "--corners", "clothoid", "--corner-radius-mm", "500"),
                          "--corner-radius-mm", "clothoid corners at leg")
    # the default radius (radius_min + 1 %) needs legs of 1238 mm here: a larger rectangle
    big = tmp_path / "big.csv"
    big.write_text("x_mm,y_mm\n0,0\n3000,0\n3000,2000\n0,2000\n0,400\n")
    proc = run_omnigen("schedule", "--csv", big, "--corners", "clothoid", "--json", check=True)
    r = json.loads(proc.stdout)
    assert r["max_deviation_mm"] <= 0.05 and r["waypoints_off"] == [2, 3, 4]


@pytest.mark.parametrize("corners", ["fillet", "clothoid"])
def test_a_corner_turning_almost_back_is_named_with_its_turn(tmp_path, corners):
    # "need 6620000032.1 mm of it (got 331; ...)": the radius a 179.99999° corner takes, not why
    f = tmp_path / "back.csv"
    f.write_text("0,0\n1000,0\n0,0.0001\n")
    assert_one_error_line(run_omnigen("schedule", "--csv", f, "--corners", corners), "--corner-radius-mm",
                          "at leg 1 (waypoints 1-2", "its corner at waypoint 2 turning 179.99999°")


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(20, 2000), st.floats(-2.6, 2.6)), min_size=1, max_size=15),
       st.floats(1.0, 3000.0), st.booleans())
@example([(20.0, 0.0)] * 8 + [(385.0, 2.0)], 1.0, False)     # the long leg beyond the eight nearest vertices
def test_rounded_corners_over_any_polyline(tmp_path_factory, legs, radius_mm, clothoid):
    """Any polyline, either corner: a path through the first and last waypoint, the legs
    straight, the curvature within 1/R (continuous for clothoids), or a ParamError naming the
    radius (corners that do not fit their legs)."""
    heading, pts = 0.0, [(0.0, 0.0)]
    for step, turn in legs:
        heading += turn
        pts.append((round(pts[-1][0] + step * math.cos(heading), 3), round(pts[-1][1] + step * math.sin(heading), 3)))
    f = tmp_path_factory.mktemp("corners") / "w.csv"
    f.write_text("x_mm,y_mm\n" + "".join(f"{x!r},{y!r}\n" for x, y in pts))
    try:
        path = paths.fillet_waypoints(str(f), radius_mm, clothoid=clothoid)
    except ParamError as e:
        assert e.params == ("radius_mm",) and "need" in e.message
        # the corner it names turns as it says
        k, deg = re.search(r"its corner at waypoint (\d+) turning ([0-9.e+-]+)°", e.message).groups()
        d = np.diff(np.array(pts), axis=0)
        turns = (np.diff(np.arctan2(d[:, 1], d[:, 0])) + np.pi) % (2 * np.pi) - np.pi
        assert float(deg) == pytest.approx(math.degrees(abs(turns[int(k) - 2])), rel=1e-6, abs=1e-6)
        return
    arr = np.array(pts)
    _corner_checks(path, arr, radius_mm)
    if clothoid:
        d = np.diff(arr, axis=0)                 # the turns of the rounded waypoints
        turns = np.abs((np.diff(np.arctan2(d[:, 1], d[:, 0])) + np.pi) % (2 * np.pi) - np.pi)
        if len(turns) and turns.max() > 0:
            ramp = 1.0 / (radius_mm**2 * turns[turns > 0].min())
            assert np.max(np.abs(np.diff(path.kappa_per_mm))) <= ramp * path.spacing_mm * (1 + 1e-6)
