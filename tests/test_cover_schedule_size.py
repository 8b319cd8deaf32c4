"""A floor whose schedule written out is over the format's size: checked on the image that is
used, refused only when that does not fit, and early where the rows alone show it."""
from __future__ import annotations

import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from conftest import assert_one_error_line, run_omnigen

from omnigen.errors import UserError
from omnigen.model.robot import load
from omnigen.plan import cover_schedule as CS
from omnigen.plan import coverage as C
from omnigen.plan import room as R
from omnigen.plan import schedule, tables
from omnigen.plan.compiled import compiled
from omnigen.twin import sched as S

ROBOT = load("robots/zheng2013.toml")
TABLE = tables.tables_for(ROBOT)
EMPTY = R.rectangle(3000, 2000)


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
    # 60 x 70 m: 280 rows of 59.5 m and their shifts, beyond the format's 16.8 km, in a second
    proc = run_omnigen("schedule", "--room-mm", "60000x70000", "--coverage", "crab-rows", "--json")
    assert_one_error_line(proc, "60000 x 70000 mm", "crab-rows", "km, beyond the schedule format's 16.8 km",
                          "expected a smaller floor")


@settings(max_examples=4, deadline=None, derandomize=True)
@given(w=st.integers(1500, 4000), h=st.integers(1200, 3000), bx=st.floats(0.1, 0.6), by=st.floats(0.1, 0.6),
       bw=st.integers(300, 900), bh=st.integers(300, 900), angle=st.sampled_from(C.ROW_ANGLES))
def test_the_image_bound_is_never_above_the_image(planned, w, h, bx, by, bw, bh, angle):
    # a room with a table anywhere: the rows' bound is at most what the plan's image is (so
    # --compact never refuses only floors whose image is over the format)
    rb, _, speed = planned
    room = R.rectangle(w, h, [shapely.box(bx * w, by * h, bx * w + bw, by * h + bh)])
    try:
        p = C.plan_crab_rows(room, ROBOT, angle=angle)
    except UserError:
        return                              # the robot does not fit: nothing to bound
    plain = CS.image_bytes(CS.encode_legs(rb, p.legs, speed)[0])
    C.plan_crab_rows(room, ROBOT, angle=angle, plain_image_bytes=plain, run_split_mm=CS.run_split_mm(rb, speed))
