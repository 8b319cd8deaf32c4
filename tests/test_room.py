"""Rooms, the footprint over the wheels, the crab range and the crab yaw."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import shapely

from conftest import geojson_polygon, room_file_error, write_input
from omnigen.model import footprint as fp
from omnigen.model import kinematics as k
from omnigen.plan import legs as L
from omnigen.plan import room as R
from omnigen.errors import UserError
from omnigen.model.robot import load, parse

ROBOT = load("robots/zheng2013.toml")


# ---- footprint -----------------------------------------------------------------------------------
def test_footprint_straight_is_289_by_261():
    # wheels at D = C + CD·u(41° + 12°): x = 114.57 + 30 (wheel radius), y = 120.26 + 10 (half width)
    length, width = fp.extent_mm(ROBOT, L.straight_servo_deg(ROBOT))
    assert length == pytest.approx(289.14, abs=0.01)
    assert width == pytest.approx(260.51, abs=0.01)
    assert width == pytest.approx(k.width_over_wheels_mm(ROBOT.geometry), abs=1e-9)
    # straight ahead every wheel is along x: the hull is exactly the box
    assert fp.footprint(ROBOT, L.straight_servo_deg(ROBOT)).area == pytest.approx(length * width, rel=1e-12)


@pytest.mark.parametrize("phi", [24.0, -24.0])
def test_footprint_at_crab_24_is_333_by_310(phi):
    length, width = fp.extent_mm(ROBOT, L.crab_servo_deg(ROBOT, phi))
    assert length == pytest.approx(333.0, abs=0.1)
    assert width == pytest.approx(309.5, abs=0.1)


@pytest.mark.parametrize("sign", [1, -1])
def test_footprint_at_radius_min_is_323_by_278(sign):
    kappa = sign / k.radius_min_mm(ROBOT)
    length, width = fp.extent_mm(ROBOT, k.inverse(ROBOT.geometry, [kappa]).servo_deg[:, 0])
    assert length == pytest.approx(323.0, abs=0.1)
    assert width == pytest.approx(277.7, abs=0.1)


def test_footprint_world_pose_and_wheel_rectangles():
    # each wheel's rectangle is 2r x width: its four corners are in the hull, rotated with the pose
    s0 = L.straight_servo_deg(ROBOT)
    poly = fp.footprint(ROBOT, s0, (1000.0, 500.0, math.pi / 2))
    x0, y0, x1, y1 = poly.bounds
    assert (x1 - x0, y1 - y0) == pytest.approx((260.51, 289.14), abs=0.01)
    assert ((x0 + x1) / 2, (y0 + y1) / 2) == pytest.approx((1000.0, 500.0), abs=1e-9)


# ---- crab range and yaw ----------------------------------------------------------------------------
def test_crab_range_paper_robot_is_24():
    assert L.crab_range_deg(ROBOT) == pytest.approx((-24.0, 24.0), abs=1e-12)


def test_crab_range_follows_pulse_limits_and_trim(paper_robot_text):
    # pulse_max 1800 µs with trims up to ±50 µs accepted at run time: FL (straight at +12°,
    # 1633.3 µs) may go to 1800 - 50 µs, 10.5° of +phi; -phi stays bound by max_deg (FR, RL)
    text = paper_robot_text.replace("pulse_max_us = 2000.0", "pulse_max_us = 1800.0")
    robot = parse(text, "narrow-pulses.toml")
    lo, hi = L.crab_range_deg(robot)
    assert hi == pytest.approx((1800 - 50 - 1500) / robot.servo.us_per_deg - 12.0)
    assert lo == pytest.approx(-24.0)
    # a smaller servo range narrows it on both sides: max_deg - 12°
    robot = parse(paper_robot_text.replace("max_deg = 36.0", "max_deg = 30.0"), "narrow.toml")
    assert L.crab_range_deg(robot) == pytest.approx((-18.0, 18.0))


def test_wheels_are_parallel_at_crab_phi():
    st = L.crab_servo_deg(ROBOT, 20.0)
    # the wheel heading is the servo angle minus the straight-ahead angle, for every module
    assert np.allclose(st - L.straight_servo_deg(ROBOT), 20.0)
    corners = fp.wheel_corners_mm(ROBOT, st[:, None])[0].reshape(4, 4, 2)
    for m in range(4):
        edge = corners[m, 0] - corners[m, 3]        # along the wheel (the +a corners minus the -a ones)
        heading = math.degrees(math.atan2(edge[1], edge[0])) % 180.0    # a wheel's plane: mod 180°
        assert heading == pytest.approx(20.0, abs=1e-9)


def test_crab_yaw_is_minus_0394_phi_without_translation():
    s0 = L.straight_servo_deg(ROBOT)
    for phi in (5.0, 12.0, 24.0, -24.0):
        sw = L.swing(ROBOT, s0, s0 + phi)
        assert math.degrees(sw.theta_rad[-1]) / phi == pytest.approx(-0.394, abs=0.001)
        assert abs(sw.x_mm[-1]) < 1e-9 and abs(sw.y_mm[-1]) < 1e-9
    assert math.degrees(L.crab_yaw_rad(ROBOT, 24.0)) == pytest.approx(-9.47, abs=0.01)
    # travel relative to the heading before the switch: phi + yaw, up to 14.5°
    assert L.crab_travel_range_deg(ROBOT) == pytest.approx((-14.53, 14.53), abs=0.01)
    # the yaw returns when phi returns to 0 (the same path through the servo angles)
    back = L.swing(ROBOT, s0 + 24.0, s0, (0.0, 0.0, L.crab_yaw_rad(ROBOT, 24.0)))
    assert abs(back.theta_rad[-1]) < 1e-12


def test_swing_offset_is_odd_so_reverse_arcs_mirror():
    kk = np.linspace(-1 / 327.3, 1 / 327.3, 11)
    off = L.limits_for(ROBOT).swing_offset_mm(kk)
    assert np.allclose(off, -off[::-1], atol=1e-9)


# ---- rooms -------------------------------------------------------------------------------------------
def test_room_mm_option():
    room = R.parse_room_mm("3000x2000")
    assert room.outline.bounds == (0.0, 0.0, 3000.0, 2000.0)
    assert room.free_area_mm2 == 6e6
    for bad, frag in (("3000", "not a room size"), ("3x2", "looks like metres"), ("0x2000", "not a positive")):
        with pytest.raises(UserError, match=frag):
            R.parse_room_mm(bad)


SQUARE = [(0, 0), (4000, 0), (4000, 3000), (0, 3000), (0, 0)]
TABLE = [(1600, 1200), (2400, 1200), (2400, 1800), (1600, 1800), (1600, 1200)]


def test_geojson_polygon_with_hole_and_obstacle_features(tmp_path):
    room = R.load_room(write_input(tmp_path, "room.geojson", geojson_polygon(SQUARE, TABLE)))
    assert room.free_area_mm2 == pytest.approx(12e6 - 0.48e6)
    assert len(room.obstacles) == 1
    fc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": geojson_polygon(SQUARE)},
        {"type": "Feature", "properties": {"name": "table"}, "geometry": geojson_polygon(TABLE)},
        # a cupboard against the wall, partly outside: clipped to the room
        {"type": "Feature", "properties": {}, "geometry": geojson_polygon([(3600, 2500), (4200, 2500), (4200, 3100),
                                                                 (3600, 3100)])}]}
    room = R.load_room(write_input(tmp_path, "fc.geojson", fc))
    assert room.free_area_mm2 == pytest.approx(12e6 - 0.48e6 - 400 * 500)
    feature = R.load_room(write_input(tmp_path, "f.geojson", {"type": "Feature", "geometry": geojson_polygon(SQUARE)}))
    assert feature.free.equals(shapely.box(0, 0, 4000, 3000))


@pytest.mark.parametrize("content, fragment", [
    ("{not json", "not JSON (line 1"),
    ({"type": "Point", "coordinates": [0, 0]}, "not a GeoJSON polygon (got type 'Point'"),
    ({"type": "Feature", "geometry": {"type": "MultiPolygon", "coordinates": []}}, "room: not a Polygon"),
    (geojson_polygon([(0, 0), (4000, 3000), (4000, 0), (0, 3000)]), "not a simple polygon (Self-intersection"),
    (geojson_polygon(SQUARE, [(5000, 100), (5500, 100), (5500, 500)]), "hole 1: not inside the outer ring"),
    (geojson_polygon([(0, 0), (4, 0), (4, 3), (0, 3)]), "looks like metres"),
    (geojson_polygon([(0, 0), (4000, 0), (8000, 0)]), "encloses no area"),
    (geojson_polygon([(0, 0), (4000, 0)]), "fewer than 3 distinct corners"),
    (geojson_polygon([(0, 0), (4000, "a"), (0, 3000)]), "not [x, y] numbers"),
    ({"type": "FeatureCollection", "features": []}, "has no features"),
    ({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": geojson_polygon(SQUARE)},
        {"type": "Feature", "geometry": geojson_polygon([(0, 0), (4000, 0), (4000, 3000), (0, 3000)])}]},
     "no free area"),
    ({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": geojson_polygon(SQUARE)},
        {"type": "Feature", "geometry": geojson_polygon([(9000, 0), (9500, 0), (9500, 500)])}]},
     "obstacle 1 lies outside the room"),
])
def test_geojson_bad_input_is_one_clear_line(tmp_path, content, fragment):
    msg = room_file_error(tmp_path, content)
    assert fragment in msg, msg


def test_missing_room_file(tmp_path):
    with pytest.raises(UserError, match="not found"):
        R.load_room(tmp_path / "nope.geojson")


# ---- a floor of several rooms -------------------------------------------------------------------------
def _floor(tmp_path, features):
    p = tmp_path / "floor.geojson"
    p.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return p


def _room(x0, y0, x1, y1):
    return {"type": "Feature", "properties": {"kind": "room"},
            "geometry": {"type": "Polygon", "coordinates": [[[x0, y0], [x1, y0], [x1, y1], [x0, y1]]]}}


def _door(a, b):
    return {"type": "Feature", "properties": {"kind": "door"}, "geometry": {"type": "LineString", "coordinates": [a, b]}}


def test_rooms_sharing_a_wall_with_a_door_are_one_floor(tmp_path):
    room = R.load_room(_floor(tmp_path, [_room(0, 0, 3000, 3000), _room(3000, 0, 5500, 2500),
                                         _door([3000, 900], [3000, 1700])]))
    assert room.outline.area == pytest.approx(3000 * 3000 + 2500 * 2500)
    # the shared wall is an obstacle but for the door: free beside the door, blocked beside the wall
    assert room.free.contains(shapely.Point(3000, 1300))
    assert not room.free.contains(shapely.Point(3000, 500)) and not room.free.contains(shapely.Point(3000, 2000))
    assert room.free.area == pytest.approx(room.outline.area - (2500 - 800) * R.WALL_MM, rel=1e-3)


@pytest.mark.parametrize("features, fragment", [
    ([_room(0, 0, 3000, 3000), _room(3000, 0, 5500, 2500), _door([1000, 0], [1800, 0])],
     "feature 3 (door): not on a wall two rooms share"),
    ([_room(0, 0, 3000, 3000), _room(2000, 0, 5500, 2500)], "features 1 and 2 (rooms) overlap"),
    ([_room(0, 0, 3000, 3000), _room(4000, 0, 5500, 2500)], "the rooms do not make one floor"),
    ([_room(0, 0, 3000, 3000), {"type": "Feature", "properties": {"kind": "door"},
                                "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1]]]}}],
     "feature 2 (door): not a LineString"),
    ([_room(0, 0, 3000, 3000), _door([3000, 900], [3000, 900])], "feature 2 (door): fewer than 2 distinct"),
    ([_room(0, 0, 3, 3), _room(3, 0, 5, 2)], "looks like metres"),
])
def test_floor_bad_input_is_one_clear_line(tmp_path, features, fragment):
    with pytest.raises(UserError) as e:
        R.load_room(_floor(tmp_path, features))
    assert fragment in str(e.value) and "\n" not in str(e.value) and str(e.value).startswith(str(tmp_path))
