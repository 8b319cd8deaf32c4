"""Random floor files, valid and not: FeatureCollections of rooms that may overlap, touch or
stand apart, doors on a shared wall or off it, furniture across walls, each feature possibly
spoilt (no geometry, another type, a third coordinate, a ring unclosed or turned, a kind in
capitals, a value that is not a number). The loader gives a Room or one error line naming the
file; a room it accepts is planned without collision or refused in one line. Bounded counts:
the loader's examples are fast, the plans a few; `make explore-rooms` draws 2,000 fresh files
(ROOMS_STRUCTURE_EXAMPLES) and plans a twentieth of them."""
from __future__ import annotations

import json
import math
import os

from hypothesis import HealthCheck, Phase, event, example, given, settings
from hypothesis import strategies as st

from omnigen.errors import UserError
from omnigen.model.robot import load
from omnigen.plan import coverage as C
from omnigen.plan import room as R

ROBOT = load("robots/zheng2013.toml")
GRID = 250      # mm: corners on a 25 cm grid, so rooms meet exactly when they meet
# ROOMS_STRUCTURE_EXAMPLES=N: N fresh files for the loader and N/20 plans (a longer hunt by hand)
EXPLORE = int(os.environ.get("ROOMS_STRUCTURE_EXAMPLES", "0"))
SETTINGS = dict(deadline=None, derandomize=not EXPLORE, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
                phases=[Phase.explicit, Phase.generate])


def _rect(x0, y0, w, h):
    return [[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h], [x0, y0]]


@st.composite
def rings(draw, x0, y0, w, h):
    """The rectangle's ring as a file may write it."""
    ring = _rect(x0, y0, w, h)
    how = draw(st.sampled_from(["plain", "plain", "unclosed", "clockwise", "3d", "repeated", "collinear"]))
    if how == "unclosed":
        ring = ring[:-1]
    elif how == "clockwise":
        ring = ring[::-1]
    elif how == "3d":
        ring = [[x, y, 2500] for x, y in ring]
    elif how == "repeated":
        ring = [ring[0], *ring]
    elif how == "collinear":
        ring = [ring[0], [x0 + w / 2, y0], *ring[1:]]
    return ring


def _spoil(draw, geometry):
    """The geometry got wrong one way a hand-written file gets it wrong."""
    how = draw(st.sampled_from(["null", "point", "multi", "string", "nan", "bool", "empty"]))
    if how == "null":
        return None
    if how == "point":
        return {"type": "Point", "coordinates": [0, 0]}
    if how == "multi":
        return {"type": "MultiPolygon", "coordinates": [geometry["coordinates"]]}
    coords = json.loads(json.dumps(geometry["coordinates"]))
    if how == "string":
        coords[0][0] = ["0", "0"]
    elif how == "nan":
        coords[0][0] = [float("nan"), 0]
    elif how == "bool":
        coords[0][0] = [True, 0]
    elif how == "empty":
        coords = []
    return {**geometry, "coordinates": coords}


@st.composite
def floors(draw, spoilt=True):
    """A floor file; spoilt: a third of them with one feature's geometry got wrong. Rooms mostly
    share a wall with the one before (right of it or above it), sometimes overlap it or stand
    apart; doors mostly on a shared wall, sometimes off it, of no length or a Polygon."""
    feats = []
    kinds = st.sampled_from(["room", "room", "Room", " ROOM "])
    boxes, walls = [], []
    for i in range(draw(st.integers(1, 3))):
        w, h = draw(st.integers(5, 14)) * GRID, draw(st.integers(5, 14)) * GRID
        if not boxes:
            x0, y0 = 0, 0
        else:
            px0, py0, px1, py1 = boxes[-1]
            gap = draw(st.sampled_from([0, 0, 0, 0, -GRID, GRID]))     # share, overlap, apart
            if draw(st.booleans()):     # to the right, overlapping in y by at least a metre
                x0, y0 = px1 + gap, draw(st.integers(int(py0 - h + 1000) // GRID, int(py1 - 1000) // GRID)) * GRID
                lo, hi = max(py0, y0), min(py1, y0 + h)
                walls.append(((x0, lo), (x0, hi)) if gap == 0 else ((px1, py0), (px1, py1)))
            else:                       # above it
                x0, y0 = draw(st.integers(int(px0 - w + 1000) // GRID, int(px1 - 1000) // GRID)) * GRID, py1 + gap
                lo, hi = max(px0, x0), min(px1, x0 + w)
                walls.append(((lo, y0), (hi, y0)) if gap == 0 else ((px0, py1), (px1, py1)))
        boxes.append((x0, y0, x0 + w, y0 + h))
        ring = draw(rings(x0, y0, w, h))
        feats.append({"type": "Feature", "properties": {"kind": draw(kinds)},
                      "geometry": {"type": "Polygon", "coordinates": [ring]}})
    for (a, b) in walls:
        if draw(st.integers(0, 3)) == 0:
            continue                    # a wall without a door: the room behind it cut off
        along = draw(st.sampled_from([0.0, 0.25, 0.5]))
        width = draw(st.sampled_from([0, 100, 400, 800, 1500, 99999]))      # 99999: beyond the wall
        ax, ay = a[0] + (b[0] - a[0]) * along, a[1] + (b[1] - a[1]) * along
        span = math.hypot(b[0] - a[0], b[1] - a[1])
        u = ((b[0] - a[0]) / span, (b[1] - a[1]) / span) if span else (0.0, 1.0)
        off = draw(st.sampled_from([0, 0, 0, 0.5, 50]))     # on the wall, within 1 mm, off it
        geometry = {"type": "LineString", "coordinates": [[ax + off * u[1], ay + off * u[0]],
                                                          [ax + u[0] * width + off * u[1], ay + u[1] * width + off * u[0]]]}
        if draw(st.integers(0, 7)) == 0:
            geometry = {"type": "Polygon", "coordinates": [_rect(ax, ay, 100, 100)]}
        feats.append({"type": "Feature", "properties": {"kind": draw(st.sampled_from(["door", "Door"]))},
                      "geometry": geometry})
    x1, y1 = max(b[2] for b in boxes), max(b[3] for b in boxes)
    for _ in range(draw(st.integers(0, 3))):
        fw, fh = draw(st.integers(1, 4)) * GRID, draw(st.integers(1, 4)) * GRID
        fx, fy = draw(st.integers(-1, int(x1 // GRID))) * GRID, draw(st.integers(-1, int(y1 // GRID))) * GRID
        geometry = {"type": "Polygon", "coordinates": [draw(rings(fx, fy, fw, fh))]}
        feats.append({"type": "Feature", "properties": draw(st.sampled_from([{}, {"kind": "table"}, None, [1]])),
                      "geometry": geometry})
    if draw(st.booleans()):         # without any kind: the first room, then furniture
        feats = [feats[0], *feats[len(boxes):]]
        for f in feats:
            f["properties"] = {}
        feats = [f for f in feats if f["geometry"]["type"] != "LineString"]
    if spoilt and feats and draw(st.integers(0, 2)) == 0:
        i = draw(st.integers(0, len(feats) - 1))
        if feats[i]["geometry"]["type"] == "Polygon":
            feats[i]["geometry"] = _spoil(draw, feats[i]["geometry"])
    return {"type": "FeatureCollection", "features": feats or [{"type": "Feature", "geometry": None}]}


def _load(tmp_path, data):
    path = tmp_path / "floor.geojson"
    path.write_text(json.dumps(data), encoding="utf-8")     # NaN as NaN: Python's JSON, as a file may hold
    try:
        return R.load_room(path), None
    except UserError as e:
        msg = str(e)
        assert msg.startswith(str(path)) and "\n" not in msg and "expected" in msg, msg
        return None, msg


# two rooms sharing a wall with a door on it, the second kind in capitals: it used to be furniture
TWO_ROOMS = {"type": "FeatureCollection", "features": [
    {"type": "Feature", "properties": {"kind": "room"}, "geometry": {"type": "Polygon", "coordinates": [
        _rect(0, 0, 3000, 3000)]}},
    {"type": "Feature", "properties": {"kind": "Room"}, "geometry": {"type": "Polygon", "coordinates": [
        _rect(3000, 0, 2000, 3000)]}},
    {"type": "Feature", "properties": {"kind": "door"}, "geometry": {"type": "LineString", "coordinates": [
        [3000, 1000], [3000, 2000]]}}]}


@settings(max_examples=EXPLORE or 250, **SETTINGS)
@given(data=floors())
@example(data=TWO_ROOMS)
def test_a_floor_file_loads_or_is_one_line(tmp_path_factory, data):
    room, msg = _load(tmp_path_factory.mktemp("f"), data)
    assert (room is None) != (msg is None)
    event("loaded" if room is not None else "refused: " + msg.split(": ", 1)[1].split(" (got")[0][:70])
    if room is not None:
        assert room.free.area > 0 and room.free.is_valid


@settings(max_examples=EXPLORE // 20 or 6, **SETTINGS)
@given(data=floors(spoilt=False))
@example(data=TWO_ROOMS)
def test_a_floor_the_loader_takes_is_planned_without_collision(tmp_path_factory, data):
    room, _ = _load(tmp_path_factory.mktemp("p"), data)
    if room is None:
        return
    try:
        plan = C.plan(room, ROBOT, "crab-rows")
    except UserError as e:
        assert "\n" not in str(e), str(e)
        event("not planned")
        return
    event("planned")
    assert plan.coverage.collision_mm2 == 0.0 and plan.coverage.clearance_violation_mm2 == 0.0
