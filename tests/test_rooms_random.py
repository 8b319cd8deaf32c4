"""Random rooms through the loader and the planner: never a traceback, never a collision.

Orthogonal rooms (unions of rectangles) with rectangular furniture, against walls or free
standing: `best` covers >= 95 % of the floor it can reach. General polygons (star-shaped, slanted
walls) with a hole: planned without collision or said why not; the figure is reported (a
hypothesis event). ROOMS_EXAMPLES sets the example count (`make explore-rooms`: 300).
"""
from __future__ import annotations

import math
import os

import shapely
from hypothesis import HealthCheck, Phase, event, example, given, note, settings
from hypothesis import strategies as st

from omnigen.plan import coverage as C
from omnigen.plan import room as R
from omnigen.errors import UserError
from omnigen.model.robot import load

ROBOT = load("robots/zheng2013.toml")
EXAMPLES = int(os.environ.get("ROOMS_EXAMPLES", "0"))
# the normal suite: a fixed set of examples (derandomized); explore-rooms: fresh ones each run
# (a failure there reproduces as it is: no shrinking, which takes minutes on plans this size)
SETTINGS = dict(deadline=None, derandomize=EXAMPLES == 0,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
                **({} if EXAMPLES else {"phases": [Phase.explicit, Phase.generate]}))


def _coords(poly):
    return [[round(x, 3), round(y, 3)] for x, y in poly.exterior.coords]


def _geojson(outline, furniture):
    feats = [{"type": "Feature", "properties": {"kind": "room"},
              "geometry": {"type": "Polygon", "coordinates": [_coords(outline)] +
                           [[[round(x, 3), round(y, 3)] for x, y in r.coords] for r in outline.interiors]}}]
    feats += [{"type": "Feature", "properties": {"kind": "furniture"},
               "geometry": {"type": "Polygon", "coordinates": [_coords(f)]}} for f in furniture]
    return {"type": "FeatureCollection", "features": feats}


GRID = 100      # mm: corners on a 10 cm grid, as a tape measure gives them


@st.composite
def orthogonal_rooms(draw):
    """A union of 1-3 overlapping rectangles (1.2-3.5 m sides) and 0-4 pieces of furniture
    (0.2-1.2 m), some against a wall, clipped to the room."""
    rects = []
    for i in range(draw(st.integers(1, 3))):
        w, h = draw(st.integers(12, 35)) * GRID, draw(st.integers(12, 35)) * GRID
        if rects:       # overlapping the previous rectangle by at least 1 m along both axes
            px0, py0, px1, py1 = rects[-1].bounds
            x0 = draw(st.integers(int(px0 - w + 1000) // GRID, int(px1 - 1000) // GRID)) * GRID
            y0 = draw(st.integers(int(py0 - h + 1000) // GRID, int(py1 - 1000) // GRID)) * GRID
        else:
            x0 = y0 = 0
        rects.append(shapely.box(x0, y0, x0 + w, y0 + h))
    outline = shapely.union_all(rects)
    return outline, furniture_in(draw, outline, 4, 12)


def furniture_in(draw, outline, count_max: int, size_max: int) -> list:
    """Up to count_max rectangles of 2..size_max grid steps a side on the grid, anywhere within
    the outline's bounds (against a wall or free standing; the room clips them)."""
    furniture = []
    x0, y0, x1, y1 = outline.bounds
    for _ in range(draw(st.integers(0, count_max))):
        w, h = draw(st.integers(2, size_max)) * GRID, draw(st.integers(2, size_max)) * GRID
        fx = draw(st.integers(int(x0) // GRID, int(x1 - w) // GRID)) * GRID
        fy = draw(st.integers(int(y0) // GRID, int(y1 - h) // GRID)) * GRID
        furniture.append(shapely.box(fx, fy, fx + w, fy + h))
    return furniture


@st.composite
def general_rooms(draw):
    """A star-shaped polygon of 5-9 corners (radii 1.2-3 m: slanted walls) with a convex hole
    (a round table or a pillar) or none."""
    n = draw(st.integers(5, 9))
    angles = sorted(draw(st.lists(st.floats(0, 2 * math.pi, allow_nan=False), min_size=n, max_size=n,
                                  unique=True)))
    radii = draw(st.lists(st.floats(1200, 3000), min_size=n, max_size=n))
    pts = [(3000 + r * math.cos(a), 3000 + r * math.sin(a)) for a, r in zip(angles, radii)]
    outline = shapely.Polygon(pts)
    holes = []
    if draw(st.booleans()):
        cx, cy = draw(st.floats(2000, 4000)), draw(st.floats(2000, 4000))
        r = draw(st.floats(150, 500))
        k = draw(st.integers(3, 8))
        holes.append(shapely.Polygon([(cx + r * math.cos(2 * math.pi * i / k), cy + r * math.sin(2 * math.pi * i / k))
                                      for i in range(k)]))
    return outline, holes


def _load(outline, furniture):
    """The room as the loader takes it from a file's JSON (None: the loader refuses it, with one
    clear line)."""
    try:
        return R.room_from_geojson(_geojson(outline, furniture), "random.geojson")
    except UserError as e:
        assert str(e).startswith("random.geojson: ") and "\n" not in str(e)
        return None


def _plan(room):
    try:
        return C.plan(room, ROBOT, "best")
    except UserError as e:          # a room no strategy can plan: one line saying why
        assert "\n" not in str(e) and str(e).startswith(room.name)
        event("not planned")
        return None


def _no_collision(p):
    c = p.coverage
    assert c.collision_mm2 == 0.0 and c.clearance_violation_mm2 == 0.0
    assert c.min_clearance_mm >= C.CLEARANCE_MM
    assert c.coverage_pct <= p.reach.reachable_pct + 0.5


@settings(max_examples=EXAMPLES or 5, **SETTINGS)
@given(orthogonal_rooms())
# found by explore-rooms: a 300 mm passage between furniture and a wall, one row of the robot's
# width; its single row (a sliver cell) left a 20 mm strip along one side (90.2 %)
@example((shapely.box(0, 0, 1200, 1200), [shapely.box(500, 500, 900, 1200), shapely.box(0, 0, 1000, 600),
                                          shapely.box(0, 500, 900, 1000)]))
def test_orthogonal_rooms_with_furniture(case):
    outline, furniture = case
    note(f"outline {outline.wkt}, furniture {[f.bounds for f in furniture]}")
    room = _load(outline, furniture)
    if room is None:
        return
    p = _plan(room)
    if p is None:
        # only a room the robot does not fit in is refused
        assert C.reach_of(room, ROBOT).reachable.area == 0
        return
    _no_collision(p)
    s = p.summary()
    event(f"coverage of the reachable floor >= {math.floor(s['coverage_of_reachable_pct'])} %")
    if s["reachable_pct"] > 0:
        assert s["coverage_of_reachable_pct"] >= 95.0, s


@settings(max_examples=EXAMPLES or 3, **SETTINGS)
@given(general_rooms())
def test_general_rooms_with_a_hole(case):
    outline, holes = case
    note(f"outline {outline.wkt}, holes {[h.wkt for h in holes]}")
    room = _load(outline, holes)
    if room is None:
        return
    p = _plan(room)
    if p is None:
        return
    _no_collision(p)
    s = p.summary()
    event(f"{p.strategy}: coverage of the reachable floor {5 * math.floor(s['coverage_of_reachable_pct'] / 5)} % "
          "and up")
