"""The crab range a plan keeps free for the heading hold's crab correction (robots with [imu]):
the margin is the correction's need on the softest floor, the shifts' travel angle is what that
leaves, a robot without [imu] plans exactly as before, and closed loop on the isotropic contact
the correction is no longer cut at the range's end."""
from __future__ import annotations

import dataclasses
import math
import os

import pytest
import shapely
from hypothesis import HealthCheck, Phase, event, example, given, note, settings
from hypothesis import strategies as st

from strategies import robot_tables, robot_text
from omnigen.errors import UserError
from omnigen.model import drive_model as dm
from omnigen.model import true_robot
from omnigen.model.robot import load, parse
from omnigen.plan import cover_schedule as CS
from omnigen.plan import coverage as C
from omnigen.plan import legs as L
from omnigen.plan import room as R
from omnigen.plan import tables
from omnigen.plan.firmware_config import HEADING_DPHI_MAX_CDEG
from omnigen.run import sim, twin_loop
from omnigen.twin import control, store

PAPER = load("robots/zheng2013.toml")
SENSORS = load("robots/zheng2013_sensors.toml")         # has [imu]
ROOM = R.rectangle(3000, 2000, name="3 m x 2 m")
TABLE_ROOM = R.rectangle(4000, 3000, [shapely.box(1600, 1200, 2400, 1800)], name="4 m x 3 m, table")
ISOTROPIC = "[contact]\nside_slip_weight = 1.0\n"
BOUND_DEG = HEADING_DPHI_MAX_CDEG / 100


def _yaw_deg(robot, phi, weights=C.ISOTROPIC_WEIGHTS):
    return math.degrees(L.crab_yaw_rad(robot, phi, weights))


def _correction_deg(robot, phi_plan: float) -> float:
    """The crab correction a crab planned at phi_plan settles at on the isotropic contact: the
    angle c (turning the wheels on, away from straight) with which it travels in the plan's
    direction, c = |yaw_plan(phi) - yaw_floor(phi + c)|, solved by bisection (the right side
    grows slower than c where the yaw turns by less than the wheels), within the correction's
    bound."""
    sgn = 1.0 if phi_plan > 0 else -1.0
    plan = math.degrees(L.crab_yaw_rad(robot, phi_plan))

    def excess(c):
        return sgn * (plan - _yaw_deg(robot, phi_plan + sgn * c)) - c
    if excess(BOUND_DEG) > 0:
        return BOUND_DEG
    a, b = 0.0, BOUND_DEG
    for _ in range(40):
        a, b = ((a + b) / 2, b) if excess((a + b) / 2) > 0 else (a, (a + b) / 2)
    return b


# ---- the margin and the travel angle ---------------------------------------------------------------------
def test_the_paper_robots_margin_is_the_corrections_need_on_the_softest_floor():
    lo, hi = L.crab_range_deg(SENSORS)
    m = C.crab_margin_deg(SENSORS)
    search = C.CRAB_SEARCH_CDEG / 100
    assert m == pytest.approx(2.195, abs=0.001)            # 2.11° the floor, 0.08° the schedule's search
    travel = C.crab_travel_deg(SENSORS)
    assert travel == pytest.approx(13.2045, abs=1e-3)
    for sign, end in ((1, hi), (-1, lo)):
        phi = L.crab_phi_for_travel_deg(SENSORS, sign * travel)
        assert abs(phi) == pytest.approx(abs(end) - m, abs=1e-6)
        # a crab planned at the floor's need from the end is corrected to the end exactly; the
        # planned one, the schedule's search further in, stays at least that search inside
        need = sign * (abs(end) - (m - search))
        assert abs(need) + _correction_deg(SENSORS, need) == pytest.approx(abs(end), abs=1e-4)
        assert abs(end) - search - 0.02 <= abs(phi) + _correction_deg(SENSORS, phi) <= abs(end) - search
    # the old plan's crabs (14°, at ±23.12°) need more than the range leaves them: what was cut
    phi14 = L.crab_phi_for_travel_deg(SENSORS, C.CRAB_TRAVEL_DEG)
    assert phi14 + _correction_deg(SENSORS, phi14) > hi + 1.0
    # the floor's yaw grows as the side-slip weight falls: isotropic is the end of the range
    yaws = [_yaw_deg(SENSORS, hi - m, (1.0, w)) for w in (100.0, 10.0, 3.0, 1.0)]
    assert yaws == sorted(yaws, reverse=True)


def test_without_a_gyro_there_is_no_margin_and_the_travel_is_14():
    for robot in (PAPER, dataclasses.replace(SENSORS, imu=None)):
        assert C.crab_margin_deg(robot) == 0.0
        assert C.crab_travel_deg(robot) == C.CRAB_TRAVEL_DEG
        assert C.body(robot) == C.body(robot, C.CRAB_TRAVEL_DEG)


# found: a robot whose crab swing yaws the chassis by all but 2e-5 of the wheels' turn (0.009 mm
# pivots on 403 mm links), so a correction's fixed point is reached only after ~10^5 iterations
NEAR_ONE_SLOPE = {
    "name": "VcHl",
    "geometry": {"pivot_distance_mm": 0.008583425031420146, "pivot_angle_deg": 1e-09, "link_mm": 403.4287934927351,
                 "link_wheel_angle_deg": 90, "wheel_radius_mm": 2.023067468547117, "wheel_width_mm": 1.0},
    "servo": {"max_deg": 90, "center_pulse_us": 1500.0, "pulse_min_us": 203.24046647567707, "pulse_max_us": 2000.0,
              "us_per_deg": 49.53223395679552, "slew_deg_per_s": 1.0, "dead_time_ms": 1.0},
    "modules": {"FL": {"motor_reversed": True}, "FR": {"trim_us": -50.0, "reversed": False, "motor_reversed": True},
                "RL": {"trim_us": -49.99995, "motor_reversed": False}, "RR": {"reversed": True, "motor_reversed": True}},
    "motor": {"full_duty_speed_mm_s": 21827.1578542445, "max_wheel_speed_mm_s": 0.05868444577824613,
              "left_gain": 1.044077395184984, "right_gain": 0.8135361940634388},
    "drive": {"accel_mm_s2": 100000, "drive_timeout_ms": 60000, "radius_straight_mm": 0.0},
    "ir": {"active_low": False, "clear_ms": 3121, "on_clear": "abort"},
    "mcu": {"f_cpu_hz": 16000000, "baud": 19200},
}


EXAMPLES = int(os.environ.get("CRAB_MARGIN_EXAMPLES", "0"))   # make explore-crab-margin: fresh robots, more


@settings(max_examples=EXAMPLES or 40, deadline=None, derandomize=EXAMPLES == 0,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
          **({} if EXAMPLES else {"phases": [Phase.explicit, Phase.generate]}))
@given(robot_tables(plausible=True) | robot_tables(), st.sampled_from([True, True, True, False]))
@example(NEAR_ONE_SLOPE, True)
# robots the tables refuse (one line: no turning range) before any plan asks for a crab: the
# margin's swing model was asked about them anyway and divided by a pivot at the centre
@example({**NEAR_ONE_SLOPE, "geometry": {"pivot_distance_mm": 5e-324, "pivot_angle_deg": 1.0, "link_mm": 5e-324,
                                         "link_wheel_angle_deg": 89.0},
          "servo": {"max_deg": 1.0, "center_pulse_us": 500.0, "pulse_min_us": 100.0, "pulse_max_us": 551.0}}, True)
@example({**NEAR_ONE_SLOPE, "geometry": {"pivot_distance_mm": 1e-100, "pivot_angle_deg": 1.0, "link_mm": 1.0,
                                         "link_wheel_angle_deg": 89.0},
          "servo": {"max_deg": 1.0, "center_pulse_us": 500.0, "pulse_min_us": 100.0, "pulse_max_us": 551.0}}, True)
def test_any_robots_crabs_keep_the_margin_or_plan_as_before(tables_, with_imu):
    text = robot_text(tables_) + ("[imu]\n" if with_imu else "")
    try:
        robot = parse(text)
        if with_imu:            # a plan is only made for a robot whose tables build
            tables.tables_for(robot)
    except UserError as e:
        assert "\n" not in str(e)
        return
    lo, hi = L.crab_range_deg(robot)
    m = C.crab_margin_deg(robot)
    travel = C.crab_travel_deg(robot)
    note(f"range {lo:.3f}..{hi:.3f}, margin {m:.4f}, travel {travel:.4f}")
    event("with [imu]" if with_imu else "without [imu]")
    if not with_imu:
        assert m == 0.0 and travel == C.CRAB_TRAVEL_DEG
        return
    cap = min(BOUND_DEG, hi / 2, -lo / 2)
    assert 0.0 <= m <= cap + 1e-12
    assert travel <= C.CRAB_TRAVEL_DEG
    search = C.CRAB_SEARCH_CDEG / 100
    for sign, end in ((1, hi), (-1, lo)):
        phi = L.crab_phi_for_travel_deg(robot, sign * travel)
        assert abs(phi) <= abs(end) - m + 1e-6                  # inside the range by the margin
        if m < cap - 1e-9 and travel < C.CRAB_TRAVEL_DEG:       # the margin is the floor's need
            assert abs(phi) + _correction_deg(robot, phi) <= abs(end) - search + 1e-4


# ---- plans --------------------------------------------------------------------------------------------------
def test_a_robot_without_a_gyro_plans_the_rooms_as_before():
    """The paper robot's plans of the two rooms, as planned before the margin (docs/coverage.md's
    figures): 28,772.7 mm / 259.6 s and 65,709.8 mm / 596.4 s, every shift crab at ±23.12°."""
    phi14 = L.crab_phi_for_travel_deg(PAPER, C.CRAB_TRAVEL_DEG)
    for room, length, time_s in ((ROOM, 28772.7, 259.6), (TABLE_ROOM, 65709.8, 596.4)):
        p = C.plan(room, PAPER, "best")
        assert (round(p.length_mm, 1), round(p.time_s, 1)) == (length, time_s)
        phis = {round(abs(lg.phi_deg), 6) for lg in p.legs if lg.kind == "crab"}
        assert round(phi14, 6) in phis


@pytest.fixture(scope="module")
def room_schedule():
    """The 3 m x 2 m room's best plan for the sensors robot as a schedule, made once for the
    plan's checks and the closed loop."""
    cs = CS.cover_schedule_for(SENSORS, ROOM, "best", table=tables.tables_for(SENSORS))
    # its plan is coverage.plan's for the room (the image fits the EEPROM: no other was tried)
    assert len(cs.image) <= store.AREA_BYTES
    return cs


def test_a_gyro_robots_plans_keep_the_margin_and_the_clearance(room_schedule):
    m = C.crab_margin_deg(SENSORS)
    lo, hi = L.crab_range_deg(SENSORS)
    for room in (ROOM, TABLE_ROOM):
        p = room_schedule.cover if room is ROOM else C.plan(room, SENSORS, "best")
        c = p.coverage
        assert c.collision_mm2 == 0.0 and c.clearance_violation_mm2 == 0.0 and c.min_clearance_mm >= C.CLEARANCE_MM
        assert c.coverage_pct >= 98.5
        crabs = [lg.phi_deg for lg in p.legs if lg.kind == "crab"]
        assert crabs and all(lo + m - 1e-6 <= phi <= hi - m + 1e-6 for phi in crabs)


# ---- closed loop ----------------------------------------------------------------------------------------------
def _closed_on_isotropic(monkeypatch, cs):
    """The 3 m x 2 m room's schedule for the sensors robot, closed loop (the control twin with its
    heading hold, omnigen.run.twin_loop) on the isotropic contact: (report, the commanded crab
    values of the moving crab ticks, cdeg)."""
    crabs = []
    tick = control.Control.control_tick

    def recording(self, *a):
        t = tick(self, *a)
        if t.steer == control.CONTROL_STEER_CRAB and not t.stopped:
            crabs.append(t.value)
        return t
    monkeypatch.setattr(control.Control, "control_tick", recording)
    tr = true_robot.parse(ISOTROPIC, "<isotropic>")
    servo = dm.ServoModel.from_robot(SENSORS)
    loop = twin_loop.run(SENSORS, cs.image, tr, servo, tail_frames=cs.tail_frames)
    monkeypatch.setattr(control.Control, "control_tick", tick)
    cmds = sim.FrameCommands(loop.t_s, loop.servo_ocr, loop.counts, loop.forward)
    return CS.compare_driven(SENSORS, cs, cmds, servo, "twin", [], true=tr).report(), crabs


def test_closed_loop_on_the_isotropic_contact_the_crab_correction_stays_in_range(monkeypatch, room_schedule):
    rep, crabs = _closed_on_isotropic(monkeypatch, room_schedule)
    print("3 x 2 m, isotropic contact, closed loop (twin):",
          {k: round(rep[k], 2) for k in ("coverage_pct", "collision_mm2", "end_offset_mm", "end_heading_deg")},
          f"crab commanded {min(crabs)}..{max(crabs)} cdeg")
    end_cdeg = round(L.crab_range_deg(SENSORS)[1] * 100)
    # measured: ±2392 cdeg at most (planned ±2180 .. 2181, the correction 210-212); before the
    # margin 3,322 of 3,504 crab ticks asked for more than the range's 2400 (up to 2477)
    assert max(abs(v) for v in crabs) < end_cdeg
    # measured 98.67 %, 0 mm², 1.5 mm (before the margin: 94.28 %, 89 mm)
    assert rep["coverage_pct"] >= 98.0 and rep["collision_mm2"] == 0.0
    assert rep["end_offset_mm"] <= 30.0 and abs(rep["end_heading_deg"]) <= 1.0
