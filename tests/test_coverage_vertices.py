"""Furniture of many vertices: a steep short transit segment is one crab pair, not 64 pieces,
so a round table's plan grows with its vertex count about linearly."""
from __future__ import annotations

import math

import shapely
from hypothesis import example, given, settings
from hypothesis import strategies as st

from omnigen.model.robot import load
from omnigen.plan import coverage as C
from omnigen.plan import room as R

ROBOT = load("robots/zheng2013.toml")
TRAVEL = math.radians(C.crab_travel_deg(ROBOT))
FREE = shapely.box(-5000, -5000, 5000, 5000)
shapely.prepare(FREE)


def _round_table_room(n: int, size_mm: float = 3000.0, radius_mm: float = 400.0):
    c = size_mm / 2
    ring = [(c + radius_mm * math.cos(2 * math.pi * k / n), c + radius_mm * math.sin(2 * math.pi * k / n))
            for k in range(n)]
    return R.rectangle(size_mm, size_mm, [shapely.Polygon(ring)])


@settings(max_examples=25, deadline=None, derandomize=True)
@given(dy=st.floats(0.5, 300.0), steep=st.floats(0.0, 0.9999), left=st.booleans(), down=st.booleans())
@example(dy=5.0, steep=0.0, left=False, down=False)         # a round table's edge beside its top
@example(dy=14.9, steep=0.5, left=True, down=True)
@example(dy=1.0, steep=0.9375, left=False, down=False)      # the pairs' crab out under 0.05 mm: fell short
@example(dy=9.53, steep=0.9966, left=True, down=False)      # a 64-gon table's edge: its cell was missed
def test_a_steep_segment_with_room_beside_it_is_one_crab_pair(dy, steep, left, down):
    # steeper than the crab travels (steep: the crab's slope over the segment's), all the room
    # it needs on either side: a crab pair (one out, one back), or one crab where a side needs
    # under SINGLE_ZIG_MM, and a straight to the end, whatever its length
    b = C._Builder(ROBOT, (0.0, 0.0, 0.0), pairs=True)
    dx = (-1 if left else 1) * steep * dy / math.tan(TRAVEL)
    q = (dx, -dy if down else dy)
    C._drive_segment(b, q, FREE, TRAVEL)
    crabs = [leg for leg in b.legs if leg.kind == "crab"]
    assert 1 <= len(crabs) <= 2 and len(b.legs) <= 4, b.legs
    assert math.dist(b.pose[:2], q) < 0.1


def test_a_round_tables_plan_grows_with_its_vertices_no_faster_than_they_do():
    # the same 0.8 m table of 32 and 128 vertices in a 3 x 3 m room: the finer one's transits
    # hug four times the vertices, at most a crab pair each (it was 64 pieces per short edge)
    coarse, fine = (C.plan_crab_rows(_round_table_room(n), ROBOT) for n in (32, 128))
    assert len(fine.legs) <= len(coarse.legs) + 4 * 128
    for p in (coarse, fine):
        assert p.coverage.collision_mm2 == 0 and p.coverage.clearance_violation_mm2 == 0
        assert p.summary()["coverage_of_reachable_pct"] >= 98.5
    assert fine.coverage.coverage_pct >= coarse.coverage.coverage_pct - 0.2


@settings(max_examples=30, deadline=None, derandomize=True)
@given(n=st.integers(3, 400), radius=st.floats(50.0, 2000.0), jitter=st.floats(0.0, 3.0),
       seed=st.integers(0, 2**16), hole=st.booleans())
@example(n=128, radius=400.0, jitter=0.0, seed=0, hole=True)
def test_the_planned_floor_lies_within_the_free_floor_and_near_it(n, radius, jitter, seed, hole):
    # a round wall or table of n corners (jittered by up to `jitter` mm): the thinned floor the
    # crab rows plan in lies within the exact one, its edges within 3 mm of the exact ones; a ring with nothing to
    # thin within SIMPLIFY_MM is the same ring (a sharp corner moved by up to twice the step: 3 mm)
    import random
    rnd = random.Random(seed)
    ring = [(3000 + (radius + rnd.uniform(-jitter, jitter)) * math.cos(2 * math.pi * k / n),
             3000 + (radius + rnd.uniform(-jitter, jitter)) * math.sin(2 * math.pi * k / n)) for k in range(n)]
    circle = shapely.Polygon(ring)
    if not circle.is_valid:
        return
    free = shapely.difference(shapely.box(0, 0, 6000, 6000), circle) if hole else circle
    planned = C.planning_free(free)
    assert shapely.difference(planned, free).area <= 1e-6 * free.area
    # (a spike of a jittered ring narrower than the step may vanish: the robot never reaches it)
    assert free.boundary.buffer(3.05 * C.SIMPLIFY_MM).covers(planned.boundary)
    assert free.area - planned.area <= free.boundary.length * 3.05 * C.SIMPLIFY_MM
    assert (planned is free) == (len(shapely.simplify(circle.exterior, C.SIMPLIFY_MM).coords) >=
                                 len(shapely.simplify(circle.exterior, 0.0).coords))


def test_rectilinear_rooms_are_planned_in_their_exact_floor():
    for f in ("tests/rooms/room_4_pieces.geojson", "tests/rooms/l_sofa_pillar.geojson"):
        free = R.load_room(f).free
        assert C.planning_free(free) is free
