"""Room files nobody had tried, and what they broke: numbers a double cannot hold, rooms far
from the origin, nesting deeper than the JSON parser recurses, a byte-order mark, kinds typed
in capitals, a door with no rooms, floors larger than a schedule holds, a rows order deeper than
Python's recursion limit. Each case is one `error:` line naming the file and the fix, or a plan."""
from __future__ import annotations

import json
import time

import pytest
import shapely
from hypothesis import example, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from conftest import assert_one_error_line, geojson_polygon, room_file_error, run_omnigen, write_input
from omnigen.errors import UserError
from omnigen.model.robot import load
from omnigen.plan import coverage as C
from omnigen.plan import room as R

ROBOT = load("robots/zheng2013.toml")
SQUARE = [[0, 0], [4000, 0], [4000, 3000], [0, 3000], [0, 0]]


def _shifted(dx, dy):
    return geojson_polygon([[x + dx, y + dy] for x, y in SQUARE])


def _feature(geometry, kind=None):
    return {"type": "Feature", "properties": {} if kind is None else {"kind": kind}, "geometry": geometry}


def _room(x0, y0, x1, y1, kind="room"):
    return _feature(geojson_polygon([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]), kind)


def _door(a, b, kind="door"):
    return _feature({"type": "LineString", "coordinates": [a, b]}, kind)


@pytest.mark.parametrize("content, fragment", [
    # an integer of 401 digits: float() raised OverflowError (a traceback)
    ('{"type": "Polygon", "coordinates": [[[0, 0], [1' + "0" * 400 + ', 0], [0, 3000]]]}',
     "room, outer ring, position 2: not finite"),
    # 1e308: shapely's convex hull overflowed, a RuntimeWarning on stderr before the error line
    (geojson_polygon([[0, 0], [1e308, 0], [1e308, 1e308], [0, 1e308]]), "position 2: more than 1000 km from the origin"),
    # 1e13 mm out: the planners lost the room (one row, 8.7 % covered, no error)
    (_shifted(1e13, 1e13), "position 1: more than 1000 km from the origin"),
    # nested deeper than json's recursion: RecursionError (a traceback)
    ("[" * 100000 + "]" * 100000, "nested too deep"),
    # a door in a file without rooms was "feature 2 (obstacle): not a Polygon"
    ({"type": "FeatureCollection", "features": [_feature(geojson_polygon(SQUARE)), _door([0, 0], [1000, 0])]},
     "feature 2 (door): a door without rooms"),
])
def test_bad_room_files_are_one_clear_line(tmp_path, content, fragment):
    msg = room_file_error(tmp_path, content)
    assert fragment in msg, msg
    assert len(msg) < 400, msg          # a value is quoted cut short, never a 400-digit number


def test_a_room_1000_km_out_is_still_the_room(tmp_path):
    # the limit's other side: up to 1e9 mm from the origin the room is the room at the origin, moved
    room = R.load_room(write_input(tmp_path, "far.geojson", _shifted(1e9 - 4000, -1e9)))
    assert room.free.equals(shapely.box(1e9 - 4000, -1e9, 1e9, -1e9 + 3000))


def test_a_byte_order_mark_is_not_part_of_the_json(tmp_path):
    # Windows editors save UTF-8 with a BOM: json.loads refused it ("Unexpected UTF-8 BOM")
    path = write_input(tmp_path, "bom.geojson", b"\xef\xbb\xbf" + json.dumps(geojson_polygon(SQUARE)).encode())
    assert R.load_room(path).free.equals(shapely.box(0, 0, 4000, 3000))


def test_kinds_are_read_whatever_their_case(tmp_path):
    # "Room"/"ROOM "/"Door": the second room was taken for furniture outside the first room
    fc = {"type": "FeatureCollection", "features": [
        _room(0, 0, 3000, 3000, "Room"), _room(3000, 0, 5000, 3000, "ROOM "), _door([3000, 1000], [3000, 2000], "Door")]}
    room = R.load_room(write_input(tmp_path, "caps.geojson", fc))
    assert room.outline.area == pytest.approx(5000 * 3000)
    assert room.free.contains(shapely.Point(3000, 1500)) and not room.free.contains(shapely.Point(3000, 500))


def test_the_skip_order_is_the_depth_first_one_without_recursion():
    # the recursive search it replaces, kept here as the reference
    def recursive(n, skip):
        todo, order = set(range(1, n - 1)), []

        def dfs(cur):
            if not todo:
                return True
            for j in sorted(todo, key=lambda r: (abs(r - cur), r)):
                if abs(j - cur) >= skip:
                    todo.remove(j)
                    order.append(j)
                    if dfs(j):
                        return True
                    order.pop()
                    todo.add(j)
            return False
        return order if dfs(0) else None
    for n in range(2, 26):
        for skip in range(0, 7):
            assert C._skip_order(n, skip) == recursive(n, skip), (n, skip)
    # 3000 rows: the recursion went 1000 deep and raised RecursionError (`--coverage best` of a 1 km room)
    order = C._skip_order(3000, 3)
    assert sorted(order) == list(range(1, 2999))
    assert all(abs(b - a) >= 3 for a, b in zip([0, *order], order))


def _valid_skip_order(order, n, skip):
    return sorted(order) == list(range(1, n - 1)) and all(abs(b - a) >= skip for a, b in zip([0, *order], order))


# a 50 mm cleaning stripe's rows in a 2 x 1.5 m room: (31, 17) has no order, and the search tried
# every one (the planner hung for over ten minutes); (44, 17) has one the search backtracked for
@given(n=st.integers(2, 40), skip=st.integers(0, 20))
@example(n=31, skip=17)
@example(n=44, skip=17)
@example(n=27, skip=8)
@hsettings(max_examples=40, deadline=None)
def test_the_skip_order_exists_iff_there_are_twice_skip_rows_and_is_found_at_once(n, skip):
    t = time.process_time()
    order = C._skip_order(n, skip)
    assert time.process_time() - t < 5.0          # the search gives up within its steps
    m = n - 2
    if skip > 1 and 1 <= m < 2 * skip:
        assert order is None
    else:
        assert order is not None and _valid_skip_order(order, n, skip), (n, skip, order)


def test_a_50_mm_stripes_rows_plan_in_seconds(tmp_path):
    p = tmp_path / "cleaner.toml"
    p.write_text(open("robots/zheng2013.toml").read() + "\n[cleaning]\nwidth_mm = 50\n")
    t = time.process_time()
    plan = C.plan(R.rectangle(2000, 1500), load(p), "rows")
    assert time.process_time() - t < 60.0 and plan.summary()["coverage_of_reachable_pct"] > 90.0


@pytest.mark.parametrize("strategy, fragment", [
    ("crab-rows", "crab-rows: the floor needs 39.7 km of rows"),
    ("rows", "rows: 399 rows of 99.0 m are 39.5 km"),
])
def test_a_floor_beyond_the_schedules_length_is_refused_before_planning(strategy, fragment):
    # a 100 x 100 m hall: 47 s of planning, then "the plan leaves the schedule format's range"
    room = R.parse_room_mm("100000x100000")
    with pytest.raises(UserError) as e:
        C.plan(room, ROBOT, strategy)
    assert fragment in str(e.value) and "16.8 km" in str(e.value), str(e.value)


def test_bad_room_file_with_outputs_leaves_nothing(tmp_path):
    path = write_input(tmp_path, "huge.geojson", '{"type": "Polygon", "coordinates": [[[0, 0], [1' + "0" * 400
                  + ', 0], [0, 3000]]]}')
    out, plot = tmp_path / "out", tmp_path / "plan.png"
    proc = run_omnigen("schedule", "--room", path, "--json", "--out", out, "--plot", plot)
    assert_one_error_line(proc, str(path), "not finite")
    assert not out.exists() and not plot.exists()


def test_a_room_smaller_than_the_robot_says_why_not_collision(tmp_path):
    # "no strategy plans this room without collision", when none had planned anything to collide
    path = write_input(tmp_path, "closet.geojson", geojson_polygon([[0, 0], [250, 0], [250, 250], [0, 250]]))
    proc = run_omnigen("schedule", "--room", path, "--json")
    assert_one_error_line(proc, "closet.geojson: no strategy plans this room (spiral: ", "crab-rows: the robot does "
                          "not fit in the room", "expected")
    assert "collision" not in proc.stderr
