"""A floor whose schedule written out is over the format's size: checked on the image that is
used, refused only when that does not fit, and early where the rows alone show it (with the
transits between cells, per part of the floor, and for `best` where no strategy fits)."""
from __future__ import annotations

import math
import os

import pytest
import shapely
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from conftest import assert_one_error_line, run_omnigen
from test_cell_directions import _room, armed_rooms

from omnigen.errors import UserError
from omnigen.model.robot import load
from omnigen.plan import cover_schedule as CS
from omnigen.plan import coverage as C
from omnigen.plan import room as R
from omnigen.plan import schedule, tables
from omnigen.plan.compiled import compiled
from omnigen.twin import sched as S

ROBOT = load("robots/zheng2013.toml")
SENSORS = load("robots/zheng2013_sensors.toml")         # has [imu]: a row direction per part
TABLE = tables.tables_for(ROBOT)
EMPTY = R.rectangle(3000, 2000)
EXAMPLES = int(os.environ.get("ROOMS_EXAMPLES", "0"))     # make explore-rooms: fresh rooms, more of them


@pytest.fixture(scope="module")
def planned():
    """The 3 x 2 m room's crab rows, compiled robot and cruise speed."""
    rb = compiled(ROBOT, TABLE)
    return rb, C.plan(EMPTY, ROBOT, "crab-rows"), schedule.check_speed(ROBOT, None)


def _long_row_pairs(pairs: int, chunks: int):
    """Crab-rows row pairs as the encoder writes rows of `chunks` longest segments (4.1 m each)."""
    out = []
    for k in range(pairs):
        for sign, rev in ((-1, False), (1, True)):
            out += [S.Segment(60000, 9830, reverse=rev, coarse=True)] * chunks
            out += [S.Segment(9334, 1638, reverse=rev, cusp=True, settle=2),
                    S.Segment(1212, 1638, reverse=not rev, cusp=True, settle=6),
                    S.Segment(7542, 9830, sign * 2313, kind=S.KIND_CRAB, reverse=not rev, coarse=True),
                    S.Segment(9327, 1638, sign * 2313, kind=S.KIND_CRAB, reverse=not rev, cusp=True, settle=6),
                    S.Segment(7542, 9830, -sign * 2313, kind=S.KIND_CRAB, reverse=rev, coarse=True),
                    S.Segment(9327, 1638, -sign * 2313, kind=S.KIND_CRAB, reverse=rev, cusp=True, settle=6),
                    S.Segment(1212, 1638, reverse=rev, cusp=True, settle=2)]
    return out


def test_rows_longer_than_the_default_period_still_repeat():
    # 60 m rows: a row pair is 44 segments, beyond COMPACT_MAX_PERIOD; the period bound grows with
    # the longest run, and stays COMPACT_MAX_PERIOD for rows of a few metres (today's floors)
    segs = _long_row_pairs(6, 15)
    assert len(segs) // 6 > CS.COMPACT_MAX_PERIOD
    records = CS.compact_records(segs)
    assert [r.is_repeat for r in records].count(True) == 1 and len(records) == len(segs) // 6 + 1
    assert S.expand(records) == segs
    assert CS.compact_period(_long_row_pairs(2, 3)) == CS.COMPACT_MAX_PERIOD
    assert CS.compact_records(segs, max_period=CS.COMPACT_MAX_PERIOD) == segs


def test_exact_repeats_drive_the_very_segments(planned):
    # what the wheel check and the replay run on when the written-out image is over the format:
    # repeats with no tolerance, every tick the same as the segments written out
    rb, _, _ = planned
    segs = _long_row_pairs(4, 2)
    exact = CS.compact_records(segs, tol_u=0)
    assert len(exact) < len(segs) and S.expand(exact) == segs
    plain_img, exact_img = CS._encode_image(ROBOT, segs, 0), CS._encode_image(ROBOT, exact, 0)
    assert schedule._wheel_over(rb, plain_img) == schedule._wheel_over(rb, exact_img)
    a, b = CS.replay_legs(rb, plain_img, (0.0, 0.0, 0.0)), CS.replay_legs(rb, exact_img, (0.0, 0.0, 0.0))
    assert a.ticks == b.ticks and (a.ds_q16 == b.ds_q16).all() and (a.value == b.value).all()
    assert (a.trajectory.x_mm == b.trajectory.x_mm).all() and (a.trajectory.y_mm == b.trajectory.y_mm).all()
    # a room's crab values alternate (the quantisation's error diffusion): nothing repeats exactly
    rb, cover, speed = planned
    room_segs = CS.encode_legs(rb, cover.legs, speed)[0]
    assert CS.compact_records(room_segs, tol_u=0) == room_segs


def test_an_image_over_the_format_is_the_compact_one(planned):
    # the format's size made smaller than this room's written-out image: "auto" writes the
    # image "always" writes at the real size, and "never" is one error naming both sizes
    rb, cover, speed = planned
    always = CS._legs_schedule(rb, EMPTY, cover, speed, "always")
    plain = CS._legs_schedule(rb, EMPTY, cover, speed, "never")
    assert len(always.image) < len(plain.image)
    limit = len(plain.image) - 1
    small = CS._legs_schedule(rb, EMPTY, cover, speed, "auto", max_image_bytes=limit)
    assert small.image == always.image and small.records == always.records
    assert small.segments == always.segments
    assert small.report()["max_deviation_mm"] <= CS.COMPACT_EXTRA_DEVIATION_MM
    with pytest.raises(UserError) as e:
        CS._legs_schedule(rb, EMPTY, cover, speed, "never", max_image_bytes=limit)
    msg = str(e.value)
    assert f"{len(plain.image)} B" in msg and f"format's {limit} B" in msg and "--compact auto" in msg
    with pytest.raises(UserError, match=r"even with its alike rows as REPEAT records.*over the format's 100 B"):
        CS._legs_schedule(rb, EMPTY, cover, speed, "auto", max_image_bytes=100)


def test_the_rows_alone_refuse_a_floor_before_it_is_planned(planned, monkeypatch):
    rb, _, speed = planned
    along_x = C.plan_crab_rows(EMPTY, ROBOT)
    plain = CS.image_bytes(CS.encode_legs(rb, along_x.legs, speed)[0])
    # the bounds are bounds: at the plan's own size and length nothing is refused (a rectangle's
    # rows and shifts are exactly what the bound counts, their creep ends included)
    split = CS.run_split_mm(rb, speed)
    assert C.plan_crab_rows(EMPTY, ROBOT, plain_image_bytes=plain, run_split_mm=split).legs == along_x.legs
    with pytest.raises(UserError, match=f"would be at least {plain} B"):
        C.plan_crab_rows(EMPTY, ROBOT, plain_image_bytes=plain - 1, run_split_mm=split)
    with pytest.raises(UserError, match=r"crab-rows: the schedule image written out would be at least \d+ B.*"
                                        r"over the format's 300 B \(expected --compact auto"):
        C.plan_crab_rows(EMPTY, ROBOT, plain_image_bytes=300)
    monkeypatch.setattr(C, "MAX_PLAN_MM", along_x.length_mm)
    C.plan_crab_rows(EMPTY, ROBOT)
    monkeypatch.setattr(C, "MAX_PLAN_MM", 20_000.0)
    with pytest.raises(UserError, match=r"8 rows and the crab shifts between them are at least 0.03 km"):
        C.plan_crab_rows(EMPTY, ROBOT)


def test_a_hall_written_out_over_the_format_is_refused_at_once():
    # 60 x 60 m, --compact never: 240 rows of 15 segments and their creep ends, 239 shifts of 6
    proc = run_omnigen("schedule", "--room-mm", "60000x60000", "--coverage", "crab-rows", "--compact", "never")
    assert_one_error_line(proc, "60000 x 60000 mm", "at least 73902 B (1 cell, 240 rows)", "format's 65535 B",
                          "--compact auto")


def test_a_hall_too_long_for_the_format_is_refused_at_once():
    # 60 x 70 m: 240 rows along its 70 m side and their shifts, beyond the format's 16.8 km, in a second
    proc = run_omnigen("schedule", "--room-mm", "60000x70000", "--coverage", "crab-rows", "--json")
    assert_one_error_line(proc, "60000 x 70000 mm", "crab-rows", "km, beyond the schedule format's 16.8 km",
                          "expected a smaller floor")


def test_best_refuses_a_hall_no_strategy_covers_before_the_spiral(monkeypatch):
    # the hall: crab-rows' bound, rows' legs (the lap and U-turns on top of the rows, before they
    # are simulated and swept) both over 16.8 km, and the spiral's 65 m would end 2.3 m from its
    # start: one line, and the spiral is not planned at all
    def no_spiral(*a, **k):
        raise AssertionError("the spiral was planned")
    monkeypatch.setattr(C, "plan_spiral", no_spiral)
    proc = run_omnigen("schedule", "--room-mm", "60000x70000", "--coverage", "best", "--json")
    assert_one_error_line(proc, "60000 x 70000 mm", "no strategy covers the floor (4200 m²)", "format's 16.8 km",
                          "crab-rows needs at least 16.97 km", "rows at least 16.97 km",
                          "spiral ends at the path's 65 m", "expected a floor of at most about 4151 m²")
    assert C._spiral_cut_short(EMPTY, ROBOT) is None        # a room the spiral reaches the walls of


def _rows(*spans):
    """Cells' rows for the bounds: one row of 1 m at each y of each cell's span."""
    return [[C.Row(float(y), 0.0, 1000.0, 5.0, 995.0) for y in ys] for ys in spans]


def test_the_transits_bound_is_a_spanning_tree_of_the_cells():
    travel = math.radians(14.0)
    # three cells stacked 300 mm apart and one beside the lowest (spans overlapping: nothing)
    plans = _rows((0, 250), (550, 800), (1100, 1350), (100, 200))
    # two transits of a crab (under 4.1 m) and the straights either side of it
    assert C.transit_segments_lower_bound(plans, travel) == 2 * 3
    assert C.transit_segments_lower_bound(plans[:1], travel) == 0
    # a gap needing more crabbing than one segment holds: 1.5 m / sin 14° = 6.2 m, two segments
    assert C.transit_segments_lower_bound(_rows((0, 250), (1750, 2000)), travel) == 2 + 2
    # the spanning tree, not the sum over all pairs: cells 0-1-2 in a row join by two edges
    assert C.transit_segments_lower_bound(_rows((0, 0), (300, 300), (600, 600)), travel) == 2 * 3
    # the image's bound: each cell's rows and shifts, and the transits once
    assert C.plain_segments_lower_bound(plans, travel) - C.transit_segments_lower_bound(plans, travel) \
        == sum(C.plain_segments_lower_bound([r], travel) for r in plans)


def test_a_floor_over_only_for_its_transits_is_refused_early(planned):
    # a 3 x 2 m room with a table: cells below, beside and above it, the transits between them
    # some segments of the image; an image limit between the rows' bound and the bound with transits is refused early,
    # and the plan's real image is over that limit too
    rb, _, speed = planned
    room = R.rectangle(3000, 2000, [shapely.box(1200, 700, 1800, 1300)])
    split = CS.run_split_mm(rb, speed)
    sp, plans = C._crab_rows_cells(room, ROBOT, None, 0.0, C.crab_travel_deg(ROBOT))
    travel = math.radians(C.crab_travel_deg(ROBOT))
    with_transits = C.plain_image_lower_bound(plans, travel, split)
    transits = C.transit_segments_lower_bound(plans, travel)
    assert len(plans) >= 3 and transits >= 2 * (len(plans) - 2)
    p = C.plan_crab_rows(room, ROBOT)
    plain = CS.image_bytes(CS.encode_legs(rb, p.legs, speed)[0])
    assert with_transits <= plain
    limit = with_transits - 1
    assert limit >= with_transits - S.SEGMENT_BYTES * transits    # the rows and shifts alone pass
    with pytest.raises(UserError, match=f"would be at least {with_transits} B .*format's {limit} B"):
        C.plan_crab_rows(room, ROBOT, plain_image_bytes=limit, run_split_mm=split)


@settings(max_examples=4, deadline=None, derandomize=True)
@given(w=st.integers(1500, 4000), h=st.integers(1200, 3000), bx=st.floats(0.1, 0.6), by=st.floats(0.1, 0.6),
       bw=st.integers(300, 900), bh=st.integers(300, 900), angle=st.sampled_from(C.ROW_ANGLES))
def test_the_image_bound_is_never_above_the_image(planned, w, h, bx, by, bw, bh, angle):
    # a room with a table anywhere: the rows' bound, the transits between its cells included, is
    # at most what the plan's image is (so --compact never refuses only floors whose image is
    # over the format), and the length bound at most its length
    rb, _, speed = planned
    room = R.rectangle(w, h, [shapely.box(bx * w, by * h, bx * w + bw, by * h + bh)])
    try:
        p = C.plan_crab_rows(room, ROBOT, angle=angle)
    except UserError:
        return                              # the robot does not fit: nothing to bound
    plain = CS.image_bytes(CS.encode_legs(rb, p.legs, speed)[0])
    with pytest.MonkeyPatch.context() as m:
        m.setattr(C, "MAX_PLAN_MM", p.length_mm)
        again = C.plan_crab_rows(room, ROBOT, angle=angle, plain_image_bytes=plain,
                                 run_split_mm=CS.run_split_mm(rb, speed))
    assert again.legs == p.legs


@pytest.fixture(scope="module")
def sensors_compiled():
    return compiled(SENSORS, tables.tables_for(SENSORS)), schedule.check_speed(SENSORS, None)


@settings(max_examples=EXAMPLES or 2, deadline=None, derandomize=EXAMPLES == 0,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(case=armed_rooms())
# found by this test: an L whose 4.1 m rows end in creep segments; the bound counted each as
# three segments (4.1 m over the longest segment, and its creep end), the encoder wrote two
@example(case=(shapely.Polygon([(2000, 800), (2000, 0), (800, 0), (0, 0), (0, 800), (0, 4400), (800, 4400),
                                  (800, 800)]), []))
def test_the_bounds_per_part_are_never_above_the_plan(sensors_compiled, case):
    # an L, T or U with furniture, a row direction per part (the gyro robot, its 13.2° shifts):
    # the parts' bounds summed, length and image, are at most the per-cell plan's, and each
    # direction's at most its one-direction plan's (the bounds hold at the gyro's travel too)
    rb, speed = sensors_compiled
    room = _room(*case)
    split = CS.run_split_mm(rb, speed)
    travel_deg = C.crab_travel_deg(SENSORS)

    def real(p):
        return p.length_mm, CS.image_bytes(CS.encode_legs(rb, p.legs, speed)[0])
    parts = C.direction_parts(room, SENSORS, always=True)
    p = C.plan_cell_directions(room, SENSORS, always=True) if parts is not None else None
    checked = 0
    if p is not None:
        _, least_mm, least_bytes = C.parts_lower_bounds(room, SENSORS, parts, split)
        length_mm, plain = real(p)
        assert least_mm <= length_mm and least_bytes <= plain
        checked += 1
    for angle in C.ROW_ANGLES:
        try:
            q = C.plan_crab_rows(room, SENSORS, angle=angle)
        except UserError:
            continue
        _, plans = C._crab_rows_cells(room, SENSORS, None, angle, travel_deg)
        length_mm, plain = real(q)
        assert C.plan_length_lower_bound(plans, math.radians(travel_deg)) <= length_mm
        assert C.plain_image_lower_bound(plans, math.radians(travel_deg), split) <= plain
        checked += 1
    assert checked


def test_a_per_cell_plan_over_the_limits_is_refused_before_its_parts_are_planned(monkeypatch):
    # the L with 1 m arms: its parts' bounds over a limit, no part is planned (crab-rows then
    # keeps to the one-direction plans, or says why they do not fit)
    room = R.load_room("tests/rooms_cells/l_long_arms.geojson")
    parts = C.direction_parts(room, SENSORS)
    _, least_mm, least_bytes = C.parts_lower_bounds(room, SENSORS, parts)
    assert 20_000 < least_mm < 33_800 and least_bytes > 300

    def no_part(*a, **k):
        raise AssertionError("a part was planned")
    monkeypatch.setattr(C, "_crab_rows", no_part)
    assert C.plan_cell_directions(room, SENSORS, plain_image_bytes=least_bytes - 1) is None
    monkeypatch.setattr(C, "MAX_PLAN_MM", least_mm - 1.0)
    assert C.plan_cell_directions(room, SENSORS) is None
