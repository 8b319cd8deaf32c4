"""Crab rows with a row direction per part of the floor (coverage.plan_cell_directions): an L
room's two long arms each along its length, joined by a quarter turn of arcs the firmware
drives; never a collision; without [imu] the plans are one direction per room as before."""
from __future__ import annotations

import dataclasses
import math
import os

import pytest
import shapely
from hypothesis import HealthCheck, Phase, example, given, note, settings
from hypothesis import strategies as st

from conftest import assert_one_error_line, run_omnigen
from test_rooms_random import furniture_in
from omnigen.errors import UserError
from omnigen.model import kinematics
from omnigen.model.robot import load
from omnigen.plan import cover_schedule as CS
from omnigen.plan import coverage as C
from omnigen.plan import legs as L
from omnigen.plan import room as R
from omnigen.plan.room import Room
from omnigen.twin import store

PAPER = load("robots/zheng2013.toml")
SENSORS = load("robots/zheng2013_sensors.toml")         # has [imu]
L_ROOM = "tests/rooms_cells/l_long_arms.geojson"        # 4 x 4 m less a 3 x 3 m corner: 1 m arms


@pytest.fixture(scope="module")
def l_room():
    return R.load_room(L_ROOM)


@pytest.fixture(scope="module")
def l_schedule(l_room):
    """The L's crab-rows plan (a direction per arm) as a schedule."""
    return CS.cover_schedule_for(SENSORS, l_room, "crab-rows")


@pytest.fixture(scope="module")
def l_plans(l_room, l_schedule):
    # the schedule's plan is coverage.plan's for the room (its image fits the EEPROM: no other
    # plan was tried), not planned twice
    assert len(l_schedule.image) <= store.AREA_BYTES
    return l_schedule.cover, C.plan(l_room, SENSORS, "crab-rows", cell_directions="room")


def _check_valid(p, room):
    c = p.coverage
    assert c.collision_mm2 == 0.0 and c.clearance_violation_mm2 == 0.0
    assert c.min_clearance_mm >= C.CLEARANCE_MM
    assert c.coverage_pct <= p.reach.reachable_pct + 0.5
    assert p.reach.beyond.intersection(c.covering).area < 1e-3      # what it sweeps is not "left out"
    assert p.trajectory.end_pose is not None and room.free.area > 0


def _turns(p):
    """The legs that turn the chassis (arcs with curvature), with their signed heading change."""
    out = []
    for leg in p.legs:
        if leg.kind == "arc" and not leg.straight:
            turn = leg.kappa0_per_mm * leg.length_mm * (-1.0 if leg.reverse else 1.0)
            out.append((leg, turn))
    return out


def test_an_l_room_gets_a_direction_per_arm(l_room, l_plans):
    p, room_plan = l_plans
    _check_valid(p, l_room)
    assert set(p.directions) == {0, 90}
    s = p.summary()
    assert s["row_directions_deg"] == list(p.directions)
    assert s["coverage_of_reachable_pct"] >= 97.0, s
    # each arm's rows along its length: shorter than one direction for the room (39.4 m planned)
    assert p.length_mm < room_plan.length_mm - 4000.0, (p.length_mm, room_plan.length_mm)
    assert not room_plan.directions
    bound = l_room.free_area_mm2 / C.body(SENSORS).width_mm
    print(f"L with 1 m arms: per-cell {p.length_mm / bound:.3f} x the bound, one direction "
          f"{room_plan.length_mm / bound:.3f} x; of the reachable {s['coverage_of_reachable_pct']} % "
          f"against {room_plan.summary()['coverage_of_reachable_pct']} %")


def test_the_parts_cover_the_floor_and_overlap_at_their_seams(l_room):
    parts = C.direction_parts(l_room, SENSORS)
    assert sorted(round(math.degrees(a)) for _, a in parts) == [0, 90]
    union = shapely.union_all([p for p, _ in parts])
    assert l_room.free.difference(union).area < 1.0 and union.difference(l_room.free).area < 1.0
    # the arm along x is the 4 m one, the arm along y the 3 m one above it
    by_angle = {round(math.degrees(a)): p for p, a in parts}
    assert by_angle[0].bounds[2] == pytest.approx(4000.0) and by_angle[90].bounds[3] == pytest.approx(4000.0)
    # they overlap along the 1 m seam, SEAM_OVERLAP_MM into each other
    overlap = by_angle[0].intersection(by_angle[90]).area
    assert overlap == pytest.approx(1000.0 * 2 * C.SEAM_OVERLAP_MM, rel=0.1)


def test_the_turn_is_arcs_within_radius_min_summing_to_a_quarter(l_plans):
    p, _ = l_plans
    turns = _turns(p)
    assert turns, "no arc turns the chassis"
    kmax = 1.0 / kinematics.radius_min_mm(SENSORS)
    assert all(abs(leg.kappa0_per_mm) <= kmax and leg.kappa0_per_mm == leg.kappa1_per_mm for leg, _ in turns)
    # one quarter turn between the two parts (the swings' yaw makes up the rest)
    assert sum(t for _, t in turns) == pytest.approx(math.pi / 2, abs=0.01)
    # every arc is a run of its own (a cusp before and after it): the servos steer at rest
    for i, leg in enumerate(p.legs):
        if leg.kind == "arc" and not leg.straight:
            assert L.is_cusp(SENSORS, p.legs[i - 1], leg) and L.is_cusp(SENSORS, leg, p.legs[i + 1])
    # and the heading: the rows of the second part run at a quarter turn from the first's
    tr = p.trajectory
    assert math.degrees(tr.theta_rad[-1]) == pytest.approx(90.0, abs=0.01)


def test_without_imu_the_plan_is_one_direction_per_room(l_room):
    auto = C.plan(l_room, PAPER, "crab-rows")
    room = C.plan(l_room, PAPER, "crab-rows", cell_directions="room")
    assert auto.legs == room.legs and auto.pose0 == room.pose0 and not auto.directions
    assert "row_directions_deg" not in auto.summary()
    # the sensors' robot file differs only in its sensors: without its gyro its one-direction
    # plan is the same (with it the crabs keep the heading hold's margin: tests/test_crab_margin.py)
    no_gyro = dataclasses.replace(SENSORS, imu=None)
    assert C.plan(l_room, no_gyro, "crab-rows", cell_directions="room").legs == auto.legs
    # asked for, a robot without a gyro plans per cell too
    asked = C.plan(l_room, PAPER, "crab-rows", cell_directions="per-cell")
    assert set(asked.directions) == {0, 90}


def test_a_room_where_it_does_not_pay_keeps_one_direction():
    # the corpus' L (1.5 m arms): the split is planned, but one direction is quicker, so
    # crab-rows plans one direction for the room, as it would without the per-cell choice
    room = R.load_room("tests/rooms/l_empty.geojson")
    split = C.plan_cell_directions(room, SENSORS)
    one = C.plan(room, SENSORS, "crab-rows", cell_directions="room")
    assert split is not None and set(split.directions) == {0, 90} and split.time_s > one.time_s
    p = C.plan(room, SENSORS, "crab-rows")
    assert not p.directions and p.legs == one.legs
    # a rectangle does not split at all
    assert C.direction_parts(R.parse_room_mm("4000x3000"), SENSORS) is None


def test_a_part_no_turn_reaches_is_said_and_one_direction_taken(monkeypatch):
    # the U with long arms: every plan's second turn (into the far arm) made to find no place
    room = R.load_room("tests/rooms_cells/u_long_arms.geojson")
    turn, calls = C._Chain.turn, []

    def failing_second(self, *a):
        calls.append(a)
        if len(calls) % 2 == 0:
            raise C._NoTransit("no place to turn")
        return turn(self, *a)
    monkeypatch.setattr(C._Chain, "turn", failing_second)
    p = C.plan_cell_directions(room, SENSORS)
    assert p.directions == (90, 0)
    _check_valid(p, room)
    s = p.summary()
    left = [u for u in s["unreachable"] if "per-cell plan could not" in u["reason"]]
    assert len(left) == 1 and left[0]["area_mm2"] > 2.5e6          # the far arm, 1 x 3 m
    assert s["coverage_of_reachable_pct"] >= 97.0 and s["reachable_pct"] < 80.0
    # crab-rows then takes the one-direction plan, which covers the arm
    best = C.plan(room, SENSORS, "crab-rows")
    assert not best.directions and best.coverage.coverage_pct > p.coverage.coverage_pct + 20.0


@pytest.mark.parametrize("name", ["l_long_arms", "u_long_arms", "t_long_stem"])
def test_the_turns_are_reached_without_millimetre_zig_zags(name):
    # a turn placed just beside the robot's line was reached by dozens of crab pairs a few
    # millimetres long (57 crabs of 0.2 and 1.8 mm before the U's second turn), each a swing
    # across the crab range: places on the line are tried too, so every crab here is a real one
    p = C.plan_cell_directions(R.load_room(f"tests/rooms_cells/{name}.geojson"), SENSORS)
    crabs = [lg.length_mm for lg in p.legs if lg.kind == "crab"]
    assert len(p.directions) >= 2 and len(crabs) <= 30, len(crabs)
    assert min(crabs) >= 10.0, sorted(crabs)[:5]


def test_the_u_with_long_arms_driven_closed_loop_keeps_the_clearance():
    # the control twin with its heading hold through the physics (omnigen.run.twin_loop): two
    # turns, the rows after each carried by what it leaves; 6.32 mm with the millimetre
    # zig-zags before the second turn, over the 5 mm clearance, 4.03 mm without the settle's
    # wait for the gyro after a swing into an arc run; measured 3.49 mm
    from omnigen.model import drive_model, true_robot
    from omnigen.run import sim, twin_loop
    cs = CS.cover_schedule_for(SENSORS, R.load_room("tests/rooms_cells/u_long_arms.geojson"), "crab-rows")
    assert cs.cover.directions == (90, 0, 90)
    servo = drive_model.ServoModel.from_robot(SENSORS)
    loop = twin_loop.run(SENSORS, cs.image, true_robot.IDEAL, servo, tail_frames=cs.tail_frames)
    rep = CS.compare_driven(SENSORS, cs, sim.FrameCommands(loop.t_s, loop.servo_ocr, loop.counts, loop.forward),
                            servo, "twin", [], true=true_robot.IDEAL).report()
    print("U with long arms, per-cell, control twin closed loop:",
          {k: rep[k] for k in ("coverage_of_reachable_pct", "collision_mm2", "max_deviation_mm")})
    assert rep["collision_mm2"] == 0 and rep["coverage_of_reachable_pct"] >= 97.0
    assert rep["max_deviation_mm"] <= 4.0 < C.CLEARANCE_MM


def test_a_bad_choice_is_one_line():
    with pytest.raises(UserError) as e:
        C.use_cell_directions(SENSORS, "diagonal")
    assert str(e.value).startswith("--cell-directions: unknown choice") and "\n" not in str(e.value)
    room = R.parse_room_mm("3000x2000")
    with pytest.raises(UserError, match="--cell-directions"):
        C.plan(room, SENSORS, "best", cell_directions="diagonal")


def test_the_per_cell_l_schedule_encodes_within_the_limits(l_schedule):
    cs = l_schedule
    assert set(cs.cover.directions) == {0, 90}
    rep = cs.report()
    print("L with 1 m arms, per-cell, schedule:", {k: rep[k] for k in ("bytes", "max_deviation_mm", "coverage_pct")})
    assert rep["bytes"] == len(cs.image) <= store.AREA_BYTES          # fits the EEPROM's schedule area
    from omnigen import mcu
    from omnigen.plan.schedule import size_notes
    warnings, error = size_notes(cs.image, mcu.part_of(SENSORS))       # and the flash, built in
    assert error is None and warnings == []
    # the bit-exact replay keeps to the plan: the turn's arcs at quantised steering (whole 0.5 µs
    # pulse ticks) take it 0.58 mm off, the crab rows alone stay within 0.3 mm
    assert rep["max_deviation_mm"] <= 1.0
    assert rep["collision_mm2"] == 0


def test_schedule_json_names_the_directions_and_the_option_chooses(tmp_path):
    args = ("schedule", "--robot", "robots/zheng2013_sensors.toml", "--room", L_ROOM, "--coverage", "crab-rows",
            "--json")
    import json
    auto = json.loads(run_omnigen(*args, check=True).stdout)
    assert auto["row_directions_deg"] == [0, 90] and auto["collision_mm2"] == 0
    room = json.loads(run_omnigen(*args, "--cell-directions", "room", check=True).stdout)
    assert "row_directions_deg" not in room and room["length_mm"] > auto["length_mm"] + 4000.0
    assert_one_error_line(run_omnigen(*args, "--cell-directions", "diagonal"), "--cell-directions", "diagonal")
    # without a room it has nothing to choose for
    assert_one_error_line(run_omnigen("schedule", "--spiral", "--cell-directions", "room", "--out", tmp_path / "s"),
                          "--cell-directions", "only applies to a room")
    assert not (tmp_path / "s").exists()


@pytest.mark.simavr
def test_the_per_cell_l_driven_by_the_sensors_firmware_open_loop(tmp_path):
    # the sensors' firmware as it is (the gyro read, not steering): the turn driven open loop
    import json
    proc = run_omnigen("sim", "--robot", "robots/zheng2013_sensors.toml", "--room", L_ROOM, "--coverage",
                       "crab-rows", "--json", check=True)
    rep = json.loads(proc.stdout)
    print("L with 1 m arms, per-cell, sensors firmware in simavr:",
          {k: rep[k] for k in ("coverage_of_reachable_pct", "collision_mm2", "max_deviation_mm", "rms_deviation_mm")})
    assert rep["finished"] and rep["strategy"] == "crab-rows"
    assert rep["collision_mm2"] == 0 and rep["coverage_of_reachable_pct"] >= 97.0
    # co-simulated with the heading hold (the sensors robot's `sim`): measured 2.00 mm with the
    # cross-track term and the bias mean that improves at rest (1.12 mm without them; where the
    # 0.9 mm comes from is not analysed yet; 3.0 mm was this check's bound before). 3.39 mm
    # when the turn was reached by millimetre zig-zags (Chain.turn now also tries places on the
    # robot's line), 2.73 mm while the arc law's first ticks out of each crab pair steered
    # against the swing's yaw the gyro had not shown yet (+2.3 mm for a moment; the settle into
    # an arc run now waits GYRO_LAG_TICKS for it); within the 5 mm clearance the plan keeps
    assert rep["max_deviation_mm"] <= 2.2


# ---- random rooms with arms -----------------------------------------------------------------------------
GRID = 100


@st.composite
def armed_rooms(draw):
    """An L, T or U of arms 0.8-1.6 m wide and 2-4.5 m long (corners on a 10 cm grid), with
    0-2 pieces of furniture (0.2-0.8 m) somewhere in it."""
    kind = draw(st.sampled_from(["L", "T", "U"]))
    w = draw(st.integers(8, 16)) * GRID
    a = draw(st.integers(20, 45)) * GRID            # the base's length
    b = draw(st.integers(20, 45)) * GRID            # the arms' length
    base = shapely.box(0, 0, a, w)
    if kind == "L":
        arms = [shapely.box(0, 0, w, b)]
    elif kind == "T":
        x = draw(st.integers(0, (a - w) // GRID)) * GRID
        arms = [shapely.box(x, 0, x + w, b)]
    else:
        arms = [shapely.box(0, 0, w, b), shapely.box(a - w, 0, a, b)]
    outline = shapely.union_all([base, *arms])
    return outline, furniture_in(draw, outline, 2, 8)


def _room(outline, furniture):
    free = outline
    for f in furniture:
        free = free.difference(f)
    free = max(getattr(free, "geoms", [free]), key=lambda g: g.area)
    return Room("random arms", outline, tuple(f.intersection(outline) for f in furniture), free)


EXAMPLES = int(os.environ.get("ROOMS_EXAMPLES", "0"))     # make explore-rooms: fresh rooms, more of them


@settings(max_examples=EXAMPLES or 4, deadline=None, derandomize=EXAMPLES == 0,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
          **({} if EXAMPLES else {"phases": [Phase.explicit, Phase.generate]}))
@given(armed_rooms())
@example((shapely.Polygon([(0, 0), (4000, 0), (4000, 1000), (1000, 1000), (1000, 4000), (0, 4000)]),
          [shapely.box(2000, 300, 2600, 700)]))
# found by explore-rooms: a U whose arms stand 100 mm apart; a transit's steep piece had room
# beside it on both sides together but under 1 mm on either (a traceback in the crab pairs)
@example((shapely.Polygon([(3300, 0), (0, 0), (0, 3400), (1600, 3400), (1600, 1600), (1700, 1600), (1700, 3400),
                           (3300, 3400)]), []))
# found by explore-rooms: a part left out of the per-part plan (a strip beside two pieces of
# furniture) was reported unreachable in full, though the next part's rows swept most of it:
# coverage 97.71 % of the floor, "reachable" 97.06 %
@example((shapely.Polygon([(2000, 0), (1100, 0), (900, 0), (0, 0), (0, 1100), (0, 3400), (900, 3400), (1100, 3400),
                           (2000, 3400), (2000, 1100)]),
          [shapely.box(700, 0, 1300, 800), shapely.box(800, 800, 1600, 1000)]))
def test_random_rooms_with_arms_never_collide(case):
    outline, furniture = case
    note(f"outline {outline.wkt}, furniture {[f.bounds for f in furniture]}")
    room = _room(outline, furniture)
    # any split there is, paying or not: the turns and the parts' seams are what is checked
    try:
        p = C.plan_cell_directions(room, SENSORS, always=True)
    except UserError as e:
        assert "\n" not in str(e)
        return
    if p is not None:
        note(f"per-cell: {p.summary()}")
        _check_valid(p, room)
        assert len(set(p.directions)) == 2
    try:
        best = C.plan(room, SENSORS, "crab-rows")
    except UserError as e:
        assert "\n" not in str(e)
        return
    _check_valid(best, room)
