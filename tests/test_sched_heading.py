"""A crab segment's planned heading (the HEADING flag, `b` in 0.01 deg from the schedule's start):
firmware/core/sched.c's check against its twin, bit for bit, built with a gyro (OMNIGEN_IMU:
accepted on a crab, refused elsewhere) and without (refused: that firmware has no heading hold
to read it); images without the flag check as before in both."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import DEFAULT_ROBOT
from ctest import build_host, run
from hypothesis import example, given, settings
from hypothesis import strategies as st

from omnigen.gen import board, generate
from omnigen.gen import sources as gen_sources
from omnigen.model.robot import load
from omnigen.plan import tables
from omnigen.twin import kin
from omnigen.twin import sched as S

ROBOT = load(DEFAULT_ROBOT)
TABLE = tables.tables_for(ROBOT)
LIM = board.sched_limits(ROBOT, TABLE)


def ratio_at(k):
    return tuple(int(r) for r in kin.kin_lookup(TABLE, [k])[1][:, 0])


@pytest.fixture(scope="module")
def drivers(tmp_path_factory):
    d = tmp_path_factory.mktemp("sched_heading")
    generate.write_generated(gen_sources.render_tables(ROBOT, TABLE, "robots/zheng2013.toml"), d / "gen")
    out = {}
    for imu in (False, True):
        sub = d / ("imu" if imu else "plain")
        sub.mkdir()
        out[imu] = build_host("sched_driver", sub, core=("sched.c", "kin.c", "bytes.c"), gen=d / "gen",
                              gen_sources=("tables.c",), defines=("OMNIGEN_IMU",) if imu else ())
    return out


def limits_line(lim: S.Limits) -> str:
    return (f"limits {lim.plan_hash.hex()} {lim.max_step_q16} {lim.max_wheel_step_q16} {lim.kappa_max_q32} "
            f"{lim.crab_max_cdeg} {lim.accel_max_q16}")


def image_of(segs) -> bytes:
    return S.encode(segs, LIM.accel_max_q16, 0, 120, 200, LIM.plan_hash, "test")


def _raw_flags(image: bytes, index: int, flags: int) -> bytes:
    """The image with record `index`'s flags byte replaced (CRC recomputed): what encode refuses."""
    b = bytearray(image[:-S.CRC_BYTES])
    b[S.HEADER_BYTES + index * S.SEGMENT_BYTES] = flags
    return bytes(b) + S.crc16(bytes(b)).to_bytes(2, "little")


I32 = st.integers(-(1 << 31), (1 << 31) - 1)
crab = st.builds(lambda phi, b, heading, n: S.Segment(n, 1000, phi, b if heading else 0, S.KIND_CRAB,
                                                      heading=heading),
                 st.integers(-LIM.crab_max_cdeg - 5, LIM.crab_max_cdeg + 5), I32, st.booleans(), st.integers(1, 4000))


@settings(max_examples=40, deadline=None)
@given(segs=st.lists(crab, min_size=1, max_size=6), stray=st.one_of(st.none(), st.integers(0, 5)),
       extra=st.sampled_from((S.FLAG_HEADING, S.FLAG_HEADING | 0x40, 0x40, 0)))
@example(segs=[S.Segment(400, 1000, 800, -911, S.KIND_CRAB, heading=True)], stray=None, extra=0)
@example(segs=[S.Segment(400, 1000, 800, 0, S.KIND_CRAB)], stray=0, extra=S.FLAG_HEADING)   # on an arc
@example(segs=[S.Segment(400, 1000, 800, 5, S.KIND_CRAB)], stray=None, extra=0)   # b without the flag
def test_the_check_with_and_without_a_gyro_equals_its_twin(drivers, tmp_path_factory, segs, stray, extra):
    # all one crab run (no kind change without a cusp): the same direction throughout
    image = image_of(segs)
    if stray is not None and stray < len(segs):      # a flag on an arc, or an unknown bit
        image = _raw_flags(image, stray, (S.KIND_ARC if extra & S.FLAG_HEADING else S.KIND_CRAB) | extra)
    f = tmp_path_factory.mktemp("img") / "img.bin"
    f.write_bytes(image)
    for imu, driver in drivers.items():
        lim = dataclasses.replace(LIM, heading=imu)
        want = S.check(image, lim, ratio_at)
        got = run(driver, [f], [limits_line(lim), "check 100000"])
        assert got[0].split()[1] == str(want), (imu, got)
        flagged = any(image[S.HEADER_BYTES + i * S.SEGMENT_BYTES] & S.FLAG_HEADING for i in range(len(segs)))
        if not flagged:             # without the flag both firmwares read the image alike
            assert want == S.check(image, dataclasses.replace(LIM, heading=not imu), ratio_at)


def test_a_heading_crab_is_read_by_a_gyro_firmware_only():
    image = image_of([S.Segment(400, 1000, 800, -911, S.KIND_CRAB, heading=True)])
    assert S.segments(image)[0].heading and S.segments(image)[0].b == -911
    assert S.check(image, dataclasses.replace(LIM, heading=True), ratio_at) == S.STATUS_OK
    assert S.check(image, LIM, ratio_at) == S.STATUS_LIMITS
    with pytest.raises(S.FormatRangeError, match="heading flag"):
        image_of([S.Segment(400, 1000, 0, 0, S.KIND_ARC, heading=True)])


def test_the_encoder_fills_each_crabs_plan_heading_for_a_gyro_robot_only():
    """A crab lane change: by default (no [imu]) the image is the one without headings, byte for
    byte; with them each crab carries the replay's heading after the swing into it — the swing's
    planned yaw here, as legs' own model of the swing gives it — and nothing else changes."""
    from omnigen.plan import cover_schedule as CS
    from omnigen.plan import legs as L
    legs = CS.crab_lane_change(ROBOT, 60.0, 300.0)
    plain = CS.legs_schedule_for(ROBOT, legs, name="lane")
    assert plain.image == CS.legs_schedule_for(ROBOT, legs, name="lane", plan_headings=False).image
    assert not any(g.heading for g in S.segments(plain.image))
    with_h = CS.legs_schedule_for(ROBOT, legs, name="lane", plan_headings=True)
    recs = S.segments(with_h.image)
    crabs = [g for g in recs if g.kind == S.KIND_CRAB]
    assert crabs and all(g.heading for g in crabs) and not any(g.heading for g in recs if g.kind != S.KIND_CRAB)
    crab = crabs[0]
    yaw = L.swing(ROBOT, L.straight_servo_deg(ROBOT), CS.realized_servo_deg(compiled_robot(), S.KIND_CRAB, crab.a)
                  ).theta_rad[-1]
    assert all(abs(g.b - math.degrees(yaw) * 100) <= 1 for g in crabs)
    stripped = [S.Segment(g.length_u, g.step_q12, g.a, 0, g.kind, g.reverse, g.coarse, g.cusp, g.settle) for g in recs]
    assert stripped == S.segments(plain.image)
    lim = dataclasses.replace(LIM, heading=True)
    assert S.check(with_h.image, lim, ratio_at) == S.STATUS_OK


def compiled_robot():
    from omnigen.plan.compiled import compiled
    return compiled(ROBOT, TABLE)


def _crab_values(image: bytes, fault_at: int | None, rate_units: int = 256 * 98) -> list[int]:
    """The control twin with its heading hold over `image`, the gyro turning steadily (the robot
    does not); the gyro out at tick fault_at (open loop one tick, then closed again). The crab
    ticks' commanded angles."""
    from omnigen.twin import control
    c = control.Control(ROBOT, image, heading=True)
    c.mode = control.CONTROL_DONE
    c.heading_after(0)
    c.control_run()
    out = []
    for j in range(100000):
        t = c.control_tick()
        c.heading_after((j + 1) * rate_units, gyro_ok=j != fault_at)
        if t.steer == control.CONTROL_STEER_CRAB:
            out.append(t.value)
        if c.mode != control.CONTROL_RUN:
            return out
    raise AssertionError("the run did not end")


def test_a_loop_restarted_mid_run_falls_back_to_the_settled_reference():
    """The start a plan heading counts from is known only while the loop has run since the
    run's start: after a gyro fault mid-run the crab holds the heading it settled in, as an
    image without headings does; without the fault the plan's heading moves the crab's angle."""
    from omnigen.plan import cover_schedule as CS
    legs = CS.crab_lane_change(ROBOT, 60.0, 300.0)
    with_h = CS.legs_schedule_for(ROBOT, legs, name="lane", plan_headings=True).image
    plain = CS.legs_schedule_for(ROBOT, legs, name="lane").image
    assert _crab_values(with_h, 5) == _crab_values(plain, 5)
    assert _crab_values(with_h, None) != _crab_values(plain, None)


@settings(max_examples=5, deadline=None)
@given(ratio=st.floats(-0.24, 0.24).filter(lambda v: abs(v) > 0.02), length_mm=st.floats(250.0, 900.0),
       straight_mm=st.sampled_from((0.0, 100.0)))
@example(ratio=0.2, length_mm=300.0, straight_mm=100.0)
@example(ratio=0.024, length_mm=250.0, straight_mm=0.0)       # the run's last tick is a crab's
def test_every_crab_carries_the_heading_its_replay_has(ratio, length_mm, straight_mm):
    """Over lane changes left and right, with or without the straights: each crab's b is the
    replay's chassis heading on its driven ticks (to the 0.01 deg it is rounded to), the image
    passes a gyro firmware's check, and its commands are those of the image without headings."""
    from omnigen.plan import cover_schedule as CS
    from omnigen.twin import control
    legs = CS.crab_lane_change(ROBOT, ratio * length_mm, length_mm, straight_mm)   # within the crab range
    cs = CS.legs_schedule_for(ROBOT, legs, name="lane", plan_headings=True)
    rep, traj = cs.replay, cs.replay.trajectory
    crab_ticks = [t for t, (f, ds) in enumerate(zip(rep.flags, rep.ds_q16)) if f & S.KIND_MASK == S.KIND_CRAB and ds > 0]
    heads = {g.b for g in S.segments(cs.image) if g.kind == S.KIND_CRAB}
    assert crab_ticks and all(g.heading for g in S.segments(cs.image) if g.kind == S.KIND_CRAB)
    # a crab does not turn the chassis: every driven crab tick's sample has one heading, the b
    legs_of = np.asarray(traj.leg)
    for t in crab_ticks:
        theta = math.degrees(float(rep.theta_after_rad[t]))
        assert any(abs(b / 100 - theta) <= 0.005 + 1e-9 for b in heads)
        assert math.degrees(float(traj.theta_rad[np.flatnonzero(legs_of == t)[0]])) == pytest.approx(theta, abs=1e-9) \
            or t == crab_ticks[0]
    assert S.check(cs.image, dataclasses.replace(LIM, heading=True), ratio_at) == S.STATUS_OK
    assert control.run_frames(ROBOT, cs.image).servo_ocr.tolist() == \
        control.run_frames(ROBOT, CS.legs_schedule_for(ROBOT, legs, name="lane").image).servo_ocr.tolist()
