"""The legs' motion model against the simulator's physics; coverage metrics; the strategies."""
from __future__ import annotations

import dataclasses
import math
import re
import time
from pathlib import Path

import numpy as np
import pytest
import shapely
from conftest import plans_once
from hypothesis import example, given, settings
from hypothesis import strategies as st

from omnigen.plan import coverage as C
from omnigen.model import drive_model as dm
from omnigen.model import kinematics as k
from omnigen.plan import legs as L
from omnigen.plan import room as R
from omnigen.errors import UserError
from omnigen.model import footprint as fp
from omnigen.model.robot import Cleaning, load

ROBOT = load("robots/zheng2013.toml")
FRAME_S = 0.02


# ---- ideal commands for drive_model ---------------------------------------------------------------
def _runs(legs):
    """Legs grouped into runs between stops."""
    runs, prev = [], None
    for lg in legs:
        if L.is_cusp(ROBOT, prev, lg):
            runs.append([])
        runs[-1].append(lg)
        prev = lg
    return runs


def _s_of_t(total, v, a):
    """Distance along a run against time: ramp up, cruise, ramp down (rest to rest)."""
    if total >= v * v / a:
        T, tr = total / v + v / a, v / a
        def s(t):
            t = np.clip(t, 0, T)
            return np.where(t < tr, a * t * t / 2,
                            np.where(t < T - tr, v * tr / 2 + v * (t - tr), total - a * (T - t) ** 2 / 2))
    else:
        T = 2 * math.sqrt(total / a)
        def s(t):
            t = np.clip(t, 0, T)
            return np.where(t < T / 2, a * t * t / 2, total - a * (T - t) ** 2 / 2)
    return T, s


def frame_commands(legs):
    """What an ideal executor commands per 20 ms frame: at each cusp the wheels stopped while the
    servos swing to the next run's steering; then per frame the steering at the position the
    servo acts on (one dead time ahead: it sees the command then) and the wheel speeds for the
    distance of the frame: chassis speed x the model's speed ratio (arc), equal (crab), signed."""
    dead = ROBOT.servo.dead_time_ms / 1000
    cmds, wheels = [L.straight_servo_deg(ROBOT)], [np.zeros(4)]
    for run in _runs(legs):
        target = L.leg_servo_deg(ROBOT, run[0], "start")
        n = math.ceil((dead + np.max(np.abs(target - cmds[-1])) / ROBOT.servo.slew_deg_per_s) / FRAME_S) + 3
        cmds += [target] * n
        wheels += [np.zeros(4)] * n
        bounds = np.concatenate([[0], np.cumsum([lg.length_mm for lg in run])])
        v = min(L.leg_speed_mm_s(ROBOT, lg) for lg in run)
        T, s_of = _s_of_t(bounds[-1], v, ROBOT.drive.accel_mm_s2)

        def steering(sq):
            sq = min(max(sq, 0.0), bounds[-1] - 1e-9)
            i = min(int(np.searchsorted(bounds, sq, side="right")) - 1, len(run) - 1)
            lg = run[i]
            if lg.kind == "crab":
                return L.crab_servo_deg(ROBOT, lg.phi_deg), np.ones(4), lg.reverse
            kap = lg.kappa0_per_mm + (lg.kappa1_per_mm - lg.kappa0_per_mm) * (sq - bounds[i]) / lg.length_mm
            st = k.inverse(ROBOT.geometry, [kap])
            return st.servo_deg[:, 0], st.speed_ratio[:, 0], lg.reverse

        tf = np.arange(math.ceil(T / FRAME_S) + 1) * FRAME_S
        s = s_of(tf)
        for j in range(len(tf) - 1):
            cmd, _, _ = steering(float(s_of(tf[j] + dead + FRAME_S / 2)))
            _, ratio, rev = steering(float((s[j] + s[j + 1]) / 2))
            cmds.append(cmd)
            wheels.append((-1 if rev else 1) * (s[j + 1] - s[j]) / FRAME_S * ratio)
        cmds.append(cmds[-1])
        wheels.append(np.zeros(4))
    cmds += [cmds[-1]] * 3
    wheels += [np.zeros(4)] * 3
    return np.arange(len(cmds)) * FRAME_S, np.array(cmds).T, np.array(wheels).T


PLAN = [L.arc(400), L.arc(30, 0, 1 / 500), L.arc(500, 1 / 500),      # straight, ramp, arc: one run
        L.arc(500, -1 / 400, reverse=True),                            # cusp: reverse arc
        L.crab(600, 20.0),                                             # cusp: crab at 20°
        L.crab(300, -15.0, reverse=True),                              # cusp: crab back at -15°
        L.arc(300, 1 / 400), L.crab(300, 20.0), L.arc(300)]            # arc state into crab, out


@pytest.mark.parametrize("upto", [1, 4, 5, 6, 8, len(PLAN)])
@pytest.mark.parametrize("substeps, mm, deg", [(10, 5.0, 0.15), (40, 1.0, 0.05)])
def test_leg_model_agrees_with_drive_model(upto, substeps, mm, deg):
    # End poses after the cusps of PLAN (3.3 m of legs): drive_model (the servo's dead time and
    # slew, per 20 ms frame cut into `substeps`) against legs.simulate. Measured: within 4.8 mm
    # and 0.12° at drive_model's default 10 substeps, within 0.7 mm and 0.035° at 40: the
    # difference is drive_model's discretisation of the swings (its servo rate is a numerical
    # derivative), largest for the swing from an arc's steering into a crab, which moves the
    # chassis 136 mm and turns it 1.9° (both models agree on that to 0.01 mm at 640 substeps).
    legs = PLAN[:upto]
    t, cmd, wheel = frame_commands(legs)
    driven = dm.drive(ROBOT, t, cmd, wheel, dm.ServoModel.from_robot(ROBOT), substeps=substeps)
    model = L.simulate(ROBOT, legs)
    x, y, th = model.end_pose
    assert math.hypot(driven.x_mm[-1] - x, driven.y_mm[-1] - y) < mm
    assert abs(math.degrees(driven.theta_rad[-1] - th)) < deg


def test_leg_semantics():
    # arc forward: theta' = kappa; reverse: velocity -u(theta), theta' = -kappa
    tr = L.simulate(ROBOT, [L.arc(math.pi * 500, 1 / 500)])
    assert tr.end_pose[2] == pytest.approx(math.pi)
    rev = L.simulate(ROBOT, [L.arc(math.pi * 500, 1 / 500, reverse=True)])
    assert rev.end_pose[2] == pytest.approx(-math.pi)
    # steering slid A sideways by Y(kappa) (the swing); A then circles the centre on its left,
    # forwards and backwards alike, and ends a diameter across
    off = float(L.limits_for(ROBOT).swing_offset_mm(1 / 500))
    for t in (tr, rev):
        assert t.end_pose[0] == pytest.approx(0.0, abs=0.01)
        assert t.end_pose[1] == pytest.approx(off + 1000.0, abs=0.01)
    # crab: after the yaw, translation at theta + phi (+ pi reversed), no rotation
    cr = L.simulate(ROBOT, [L.crab(1000, 24.0), L.crab(1000, 24.0, reverse=True)])
    yaw = L.crab_yaw_rad(ROBOT, 24.0)
    x, y, th = cr.leg_end_pose[0]
    assert th == pytest.approx(yaw)
    assert math.degrees(math.atan2(y, x)) == pytest.approx(24.0 + math.degrees(yaw))
    assert cr.end_pose[:2] == pytest.approx((0.0, 0.0), abs=1e-9)
    assert cr.cusps == 1
    # cusps: direction, kind or steering changes; a curvature-continuous joint is none
    assert L.simulate(ROBOT, [L.arc(100), L.arc(50, 0, 0.002), L.arc(100, 0.002)]).cusps == 0
    assert L.simulate(ROBOT, [L.arc(100), L.arc(100, 0.002)]).cusps == 1


def test_time_model():
    # one run of 1200 mm at 120 mm/s with 200 mm/s² ramps: 10 s + 0.6 s; a cusp adds the dead
    # time and the largest servo change over the slew (20 ms + 24°/300°/s = 0.1 s) and a run
    one = L.simulate(ROBOT, [L.arc(1200)])
    assert one.time_s == pytest.approx(1200 / 120 + 120 / 200)
    two = L.simulate(ROBOT, [L.arc(1200), L.crab(1200, 24.0)])
    assert two.time_s == pytest.approx(2 * (1200 / 120 + 120 / 200) + 0.02 + 24 / 300)


# ---- metrics on hand-checkable cases -------------------------------------------------------------------
CORRIDOR = R.rectangle(3000, 400)


def test_straight_leg_in_a_corridor_covers_its_rectangle():
    tr = L.simulate(ROBOT, [L.arc(2000)], (200.0, 200.0, 0.0))
    cov = C.evaluate(CORRIDOR, ROBOT, tr)
    a, b = 289.1388162 / 2, 260.5101878 / 2
    rect = (2000 + 2 * a) * 2 * b
    assert cov.covered_mm2 == pytest.approx(rect, rel=1e-6)
    assert cov.coverage_pct == pytest.approx(100 * rect / 1.2e6, rel=1e-6)
    assert cov.collision_mm2 == 0.0 and cov.clearance_violation_mm2 == 0.0
    assert cov.min_clearance_mm == pytest.approx(200 - a, abs=1e-6)
    assert cov.missed.area == pytest.approx(1.2e6 - rect, rel=1e-6)


def test_collision_and_clearance():
    # 2800 mm from x = 200: the front reaches 3144.6, 144.6 mm through the end wall
    tr = L.simulate(ROBOT, [L.arc(2800)], (200.0, 200.0, 0.0))
    cov = C.evaluate(CORRIDOR, ROBOT, tr)
    assert cov.collision_mm2 == pytest.approx(144.5694081 * 260.5101878, rel=1e-6)
    # 3 mm from the end wall: no collision, but inside the 5 mm clearance
    tr = L.simulate(ROBOT, [L.arc(3000 - 200 - 144.5694081 - 3.0)], (200.0, 200.0, 0.0))
    cov = C.evaluate(CORRIDOR, ROBOT, tr)
    assert cov.collision_mm2 == pytest.approx(0.0, abs=1e-6)
    # the buffered footprint 2 mm through the wall, plus its two rounded corners' caps
    cap = 25 * math.acos(3 / 5) - 3 * 4
    assert cov.clearance_violation_mm2 == pytest.approx(2.0 * 260.5101878 + cap, rel=0.01)
    assert cov.min_clearance_mm == pytest.approx(3.0, abs=1e-6)


def test_a_swing_sweeps_area():
    # standing still and steering into a crab at 24° sweeps more than the straight footprint
    tr = L.simulate(ROBOT, [L.crab(0.1, 24.0)], (1500.0, 200.0, 0.0))
    cov = C.evaluate(CORRIDOR, ROBOT, tr)
    assert cov.covered_mm2 > 289.1 * 260.5 + 1000


def test_sixty_metre_path_evaluates_in_seconds():
    legs = [L.arc(2000), L.arc(30, 0, 1 / 400), L.arc(math.pi * 400 - 30, 1 / 400), L.arc(30, 1 / 400, 0)] * 24
    tr = L.simulate(ROBOT, legs, (500.0, 500.0, 0.0))
    assert tr.length_mm > 60_000
    # this process's CPU time: other work on the machine slows the wall clock, not the evaluation
    t0 = time.process_time()
    C.evaluate(R.rectangle(4000, 3000), ROBOT, tr)
    assert time.process_time() - t0 < 5.0


# ---- strategies ------------------------------------------------------------------------------------------
EMPTY = R.rectangle(3000, 2000)
TABLE = R.rectangle(4000, 3000, [shapely.box(1600, 1200, 2400, 1800)], name="4 x 3 m, table")


@pytest.fixture(scope="module")
def plans():
    return {(room.name, s): C.plan(room, ROBOT, s) for room in (EMPTY, TABLE) for s in ("spiral", "crab-rows")} | \
        {(EMPTY.name, "rows"): C.plan(EMPTY, ROBOT, "rows")}


def _check_valid(p, room):
    c = p.coverage
    assert c.collision_mm2 == 0.0 and c.clearance_violation_mm2 == 0.0
    assert c.min_clearance_mm >= C.CLEARANCE_MM
    # the plan replays to the same trajectory from its start pose (legs are all it needs)
    if p.legs:
        again = L.simulate(ROBOT, p.legs, p.pose0)
        assert again.end_pose == pytest.approx(p.trajectory.end_pose)
        assert room.free.contains(shapely.Point(again.end_pose[:2]))


def test_crab_rows_targets(plans):
    for room in (EMPTY, TABLE):
        p = plans[(room.name, "crab-rows")]
        _check_valid(p, room)
        assert p.coverage.coverage_pct >= (95.0 if room is EMPTY else 90.0)
        assert all(lg.kind == "arc" and lg.straight or lg.kind == "crab" for lg in p.legs)   # no turns
        lo, hi = L.crab_range_deg(ROBOT)
        assert all(lo <= lg.phi_deg <= hi for lg in p.legs)
        assert np.max(np.abs(np.diff(np.unwrap(p.trajectory.theta_rad)))) < math.radians(10)


def test_rows_uses_no_curvature_tighter_than_radius_min(plans):
    p = plans[(EMPTY.name, "rows")]
    _check_valid(p, EMPTY)
    kmax = 1 / k.radius_min_mm(ROBOT)
    assert max(max(abs(lg.kappa0_per_mm), abs(lg.kappa1_per_mm)) for lg in p.legs) <= kmax
    assert p.coverage.coverage_pct > 90.0
    # beside the table the room's rectangles are too shallow for a skip-row order of U-turns
    with pytest.raises(UserError, match="rows: no rectangular cell of the room fits U-turns of radius_min"):
        C.plan(TABLE, ROBOT, "rows")


def test_floor_a_strategy_leaves_out_but_sweeps_counts_as_reached():
    """rows' floor beyond their rectangle is reported unreachable only where the plan does not
    sweep it, and a plan never covers more than its reachable floor (tests/test_cell_directions.py
    holds the same for a per-part plan's left-out parts, which the next part's rows may sweep)."""
    room = R.load_room(Path(__file__).parent / "rooms" / "t_shape.geojson")
    p = C.plan(room, ROBOT, "rows")
    assert not p.reach.beyond.is_empty
    assert p.reach.beyond.intersection(p.coverage.covering).area < 1e-3
    assert p.coverage.coverage_pct <= p.reach.reachable_pct + 0.5
    assert p.reach.reachable.area + p.reach.beyond.area <= room.free.area + 1e-3


def test_rows_plan_the_largest_rectangle_of_an_l_and_say_what_they_leave(monkeypatch):
    # 4 x 3 m less a 2 x 1 m corner: U-turns need a rectangle, so rows cover the 4 x 2 m cell
    # and report the arm above it as floor they do not plan in, with the reason (best's rows
    # candidate below is this plan, not made anew)
    plans_once(monkeypatch)
    room = R.room_from_geojson({"type": "Polygon", "coordinates": [[[0, 0], [4000, 0], [4000, 2000], [2000, 2000],
                                                                     [2000, 3000], [0, 3000]]]}, "l.geojson")
    p = C.plan(room, ROBOT, "rows")
    _check_valid(p, room)
    assert p.strategy == "rows" and p.cusps == 0
    arm = shapely.box(0, 2000, 2000, 3000)
    assert p.coverage.swept.intersection(arm).area < 1e-6          # the arm is not entered
    s = p.summary()
    beyond = [u for u in s["unreachable"] if u["reason"].startswith("beyond the 4000 x 2000 mm rectangle")]
    assert len(beyond) == 1 and beyond[0]["area_mm2"] == pytest.approx(arm.area, rel=0.02)
    assert "crab-rows covers the rest" in beyond[0]["reason"]
    assert s["reachable_pct"] == pytest.approx(100 * 4000 * 2000 / room.free.area, abs=1.5)
    assert s["coverage_of_reachable_pct"] >= 95.0
    # best still takes crab rows, which reach the arm
    assert C.plan(room, ROBOT, "best").strategy == "crab-rows"


def test_spiral_is_truncated_inside(plans):
    for room in (EMPTY, TABLE):
        p = plans[(room.name, "spiral")]
        _check_valid(p, room)
        assert p.path is not None and p.plan is not None
        # starts at the free area's innermost point: 1000 mm from the walls of the 3 x 2 m room
        cx, cy, r = C.spiral_start(room)
        assert p.pose0[:2] == pytest.approx((cx, cy))
    assert C.spiral_start(EMPTY)[2] == pytest.approx(1000.0, abs=1.0)


def test_best_meets_the_targets(plans, monkeypatch):
    # best on the empty 3 x 2 m room: >= 95 %, collision 0; on the room with the table: >= 90 %;
    # its candidates are the strategies' plans above (the planner is deterministic), not made anew
    rooms = {EMPTY.name: EMPTY, TABLE.name: TABLE}
    plans_once(monkeypatch, [(rooms[name], ROBOT, s, p) for (name, s), p in plans.items()])
    for room, target in ((EMPTY, 95.0), (TABLE, 90.0)):
        best = C.plan(room, ROBOT, "best")
        _check_valid(best, room)
        assert best.coverage.coverage_pct >= target
        others = [p for (name, _), p in plans.items() if name == room.name]
        assert best.coverage.coverage_pct >= max(p.coverage.coverage_pct for p in others) - C.BEST_TIE_PCT
    # 4 points apart, coverage decides; within half a point, the shorter time
    fast, slow = plans[(EMPTY.name, "rows")], plans[(EMPTY.name, "crab-rows")]
    assert fast.time_s < slow.time_s and fast.coverage.coverage_pct < slow.coverage.coverage_pct - 1
    assert C._pick([slow, fast]) is slow
    near = dataclasses.replace(fast, coverage=dataclasses.replace(
        fast.coverage, coverage_pct=slow.coverage.coverage_pct - 0.4))
    assert C._pick([slow, near]) is near


def test_unknown_strategy():
    with pytest.raises(UserError, match="--strategy: unknown strategy"):
        C.plan(EMPTY, ROBOT, "zigzag")


# ---- rooms of any shape: cells, transits, the reachable floor ---------------------------------------------
ROOMS = "tests/rooms"


def test_box_erosion_and_dilation_are_exact():
    from omnigen.plan import cspace
    # an L: the centre of a 200 x 100 box keeps 100 / 50 mm from every wall
    ell = shapely.Polygon([(0, 0), (3000, 0), (3000, 1500), (1500, 1500), (1500, 3000), (0, 3000)])
    er = cspace.erode_box(ell, 100, 50)
    want = shapely.Polygon([(100, 50), (2900, 50), (2900, 1450), (1400, 1450), (1400, 2950), (100, 2950)])
    assert er.symmetric_difference(want).area < 1e-6
    # a pillar narrower than the box still keeps the box off it (not just its corners)
    room = shapely.box(0, 0, 2000, 2000).difference(shapely.box(990, 990, 1010, 1010))
    er = cspace.erode_box(room, 100, 50)
    assert not er.contains(shapely.Point(1000, 1000 - 50 - 10 + 1))
    assert er.contains(shapely.Point(1000, 1000 - 50 - 10 - 1))
    assert cspace.dilate_box(er, 100, 50).symmetric_difference(room).area < 1e-3


def test_cells_split_where_a_wall_runs_along_the_cut():
    ell = shapely.Polygon([(0, 0), (3000, 0), (3000, 1500), (1500, 1500), (1500, 3000), (0, 3000)])
    cs = C.cells(ell)
    assert sorted(round(c.area) for c in cs) == [1500 * 1500, 3000 * 1500]
    # slanted walls continue a cell: a triangle is one cell, monotone in y
    assert len(C.cells(shapely.Polygon([(0, 0), (3000, 0), (1000, 2500)]))) == 1
    # an obstacle splits the floor beside it into cells on either side
    assert len(C.cells(shapely.box(0, 0, 4000, 3000).difference(shapely.box(1600, 1200, 2400, 1800)))) == 4


@pytest.mark.parametrize("name", ["l_empty", "l_sofa_pillar"])
def test_l_rooms_are_covered_by_best(name):
    room = R.load_room(f"{ROOMS}/{name}.geojson")
    t0 = time.perf_counter()
    best = C.plan(room, ROBOT, "best")
    assert time.perf_counter() - t0 < 20.0
    _check_valid(best, room)
    s = best.summary()
    assert best.strategy == "crab-rows"
    assert s["coverage_of_reachable_pct"] >= 97.0
    assert s["reachable_pct"] >= 98.0 and s["coverage_pct"] <= s["reachable_pct"] + 0.05
    # what is left unreachable is the strip the clearance keeps along the walls and furniture
    assert {u["reason"].split(" (")[0] for u in s["unreachable"]} <= {f"within {C.EDGE_MM:g} mm of a wall or furniture"}


def test_a_part_behind_a_passage_narrower_than_the_robot_is_cut_off():
    room = R.load_room(f"{ROOMS}/two_rooms_narrow_gap.geojson")
    p = C.plan(room, ROBOT, "crab-rows")
    _check_valid(p, room)
    s = p.summary()
    assert s["coverage_of_reachable_pct"] >= 97.0
    assert 50.0 < s["reachable_pct"] < 56.0
    reasons = {u["reason"]: u for u in s["unreachable"]}
    cut = reasons["cut off from the start (the way there is narrower than the footprint)"]
    assert cut["area_mm2"] > 3.2e6 and cut["bounds_mm"][0] > 2300     # the far room
    narrow = reasons["narrower than the footprint (with the clearance)"]
    assert 1990 < narrow["bounds_mm"][0] and narrow["bounds_mm"][2] < 2310     # the passage
    # nothing of the far room is swept
    assert p.coverage.swept.intersection(shapely.box(2300, 0, 4000, 2000)).area == 0.0


# ---- a cleaning stripe narrower than the chassis ----------------------------------------------------------
def _cleaning_robot(tmp_path, width, offset=0.0):
    text = open("robots/zheng2013.toml").read() + f"\n[cleaning]\nwidth_mm = {width}\noffset_mm = {offset}\n"
    p = tmp_path / "cleaner.toml"
    p.write_text(text)
    return load(p)


def test_a_cleaning_stripe_is_planned_to_and_measured(tmp_path):
    robot = _cleaning_robot(tmp_path, 200.0, 60.0)
    assert robot.cleaning.width_mm == 200.0 and robot.cleaning.offset_mm == 60.0
    room = R.load_room(f"{ROOMS}/l_empty.geojson")
    p = C.plan(room, robot, "crab-rows")
    c = p.coverage
    assert c.collision_mm2 == 0.0 and c.clearance_violation_mm2 == 0.0
    # the stripe's figure is the coverage, the hull's beside it; the hull covers more
    assert c.hull_coverage_pct > c.coverage_pct > 80.0
    assert c.cleaned is not None and c.cleaned.area < c.swept.area
    # rows spaced to the stripe: a narrower stripe, more rows, a longer plan than the hull's
    hull = C.plan(room, ROBOT, "crab-rows")
    assert p.length_mm > 1.15 * hull.length_mm
    s = p.summary()
    assert s["hull_coverage_pct"] == round(c.hull_coverage_pct, 2)
    assert s["coverage_of_reachable_pct"] >= 97.0
    # the stripe cannot reach as close to the walls as the hull: the reason says so
    assert any("cleaning stripe" in u["reason"] for u in s["unreachable"])
    assert "hull_coverage_pct" not in hull.summary()


@pytest.mark.parametrize("width, offset, fragment", [(300.0, 0.0, "cleaning.width_mm: wider than the wheels' hull"),
                                                     (200.0, 200.0, "cleaning.offset_mm: outside the wheels' hull"),
                                                     # 1 mm: one row planned, 0.03 % cleaned, exit 0
                                                     (1.0, 0.0, "cleaning.width_mm: narrower than the planners take"),
                                                     # 20 mm: over five minutes of planning a 3 x 2 m room
                                                     (49.9, 0.0, "expected at least 50 mm")])
def test_a_stripe_outside_the_hull_is_the_robot_files_error(tmp_path, width, offset, fragment):
    # refused as the file loads: `omnigen generate` and `angles` took a 2000 mm stripe, exit 0
    with pytest.raises(UserError, match=fragment):
        _cleaning_robot(tmp_path, width, offset)
    # and by the planners for a robot made in code
    robot = dataclasses.replace(ROBOT, cleaning=Cleaning(width, offset))
    with pytest.raises(UserError, match=fragment):
        C.plan(R.rectangle(3000, 2000), robot, "best")


@settings(max_examples=40, deadline=None)
@given(width=st.floats(0.001, 2000), offset=st.floats(-1000, 1000))
@example(width=2000.0, offset=0.0)
@example(width=200.0, offset=1000.0)
def test_any_stripe_the_file_takes_lies_within_the_hull(tmp_path_factory, width, offset):
    try:
        robot = _cleaning_robot(tmp_path_factory.mktemp("c"), width, offset)
    except UserError as e:
        assert re.match(r".*cleaner\.toml: cleaning\.(width|offset)_mm: ", str(e)), str(e)
        return
    half_length, hull_width = fp.straight_hull_mm(robot)
    assert C.MIN_STRIPE_MM <= robot.cleaning.width_mm <= hull_width + 1e-9
    assert abs(robot.cleaning.offset_mm) <= half_length
    bd = C.body(robot)
    assert (bd.half_length_mm, bd.width_mm) == (half_length, hull_width)     # the planners' hull


def test_cleaning_keys_are_checked(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(open("robots/zheng2013.toml").read() + "\n[cleaning]\noffset_mm = 10\n")
    with pytest.raises(UserError, match="cleaning.width_mm"):
        load(p)
    p.write_text(open("robots/zheng2013.toml").read() + "\n[cleaning]\nwidth_mm = -5\n")
    with pytest.raises(UserError, match="cleaning.width_mm"):
        load(p)


def test_a_floor_of_two_rooms_is_one_plan_through_the_door():
    room = R.load_room(f"{ROOMS}/two_rooms_door_floor.geojson")
    p = C.plan(room, ROBOT, "crab-rows")         # best's choice here (docs/coverage.md's corpus table)
    _check_valid(p, room)
    s = p.summary()
    assert s["coverage_of_reachable_pct"] >= 97.0 and s["reachable_pct"] >= 98.0
    # both rooms are covered, and the path goes through the door (x = 3000, y 900..1700)
    for box in (shapely.box(0, 0, 3000, 3000), shapely.box(3000, 0, 5500, 2500)):
        assert p.coverage.swept.intersection(box).area > 0.97 * box.intersection(room.free).area
    xs, ys = p.trajectory.x_mm, p.trajectory.y_mm
    crossing = np.nonzero(np.diff(np.sign(xs - 3000.0)))[0]
    assert len(crossing) and all(900 < ys[i] < 1700 for i in crossing)


def test_a_door_narrower_than_the_robot_cuts_the_room_behind_it_off(tmp_path):
    import json
    data = json.load(open(f"{ROOMS}/two_rooms_door_floor.geojson"))
    door = next(f for f in data["features"] if f["properties"]["kind"] == "door")
    door["geometry"]["coordinates"] = [[3000, 900], [3000, 1150]]       # 250 mm: narrower than 260.5 mm
    path = tmp_path / "narrow_door.geojson"
    path.write_text(json.dumps(data))
    room = R.load_room(path)
    p = C.plan(room, ROBOT, "crab-rows")
    _check_valid(p, room)
    cut = [u for u in p.summary()["unreachable"] if u["reason"].startswith("cut off")]
    assert cut and cut[0]["area_mm2"] > 0.9 * 2500 * 2500 and cut[0]["bounds_mm"][0] >= 3000


def test_a_room_shorter_than_a_diagonal_shift_zig_zags_its_shifts():
    # 600 x 400 mm: a 14° shift between the rows outruns the 300 mm rows, so it zig-zags
    room = R.rectangle(600, 400)
    p = C.plan(room, ROBOT, "crab-rows")
    _check_valid(p, room)
    assert p.summary()["coverage_of_reachable_pct"] >= 97.0


def test_a_sliver_cell_gets_one_row_on_its_longer_wall():
    # a 20 mm cell between a wall's cut (y = 140) and a piece of furniture's (y = 160) that
    # ends at x = 2500: one row, along the wall, not two rows 20 mm apart over its width
    sliver, above = shapely.box(0, 140, 3000, 160), shapely.box(0, 160, 2500, 460)
    transit = shapely.box(5, 100, 2995, 500)
    rows = C.cell_rows(sliver, transit, [above], 130.0, 250.5)
    assert [r.y_mm for r in rows] == [140.0]
    assert rows[0].x_lo_mm == 0.0 and rows[0].x_hi_mm == 3000.0
    # a cell taller than SLIVER_MM keeps a row at each bounded side
    tall = shapely.box(0, 140, 3000, 140 + C.SLIVER_MM + 20)
    assert [r.y_mm for r in C.cell_rows(tall, transit, [], 130.0, 250.5)] == [140.0, 140.0 + C.SLIVER_MM + 20]
    # a passage walled all along both sides (no cell beyond either): a row at each wall, or
    # the single row leaves a strip along one of them
    assert [r.y_mm for r in C.cell_rows(sliver, transit, [], 130.0, 250.5)] == [140.0, 160.0]


def test_a_narrow_cell_is_one_zig_zag_across_it(monkeypatch):
    # a 600 mm strip beside a cupboard: its cell's rows are ~300 mm long, each shift a crab
    # pair longer than the row; one zig-zag across the strip covers it with less path
    room = R.rectangle(3000, 2000, [shapely.box(600, 0, 3000, 1300)])
    zig = C.plan_crab_rows(room, ROBOT)
    monkeypatch.setattr(C, "NARROW_CELL_MM", 0.0)
    by_rows = C.plan_crab_rows(room, ROBOT)
    for p in (zig, by_rows):
        _check_valid(p, room)
    assert zig.length_mm < by_rows.length_mm - 1000.0
    assert zig.summary()["coverage_of_reachable_pct"] >= 98.5
    assert zig.summary()["coverage_of_reachable_pct"] >= by_rows.summary()["coverage_of_reachable_pct"] - 0.5


def test_crab_pairs_leave_no_straight_back_after_a_shift():
    plain = C.plan_crab_rows(EMPTY, ROBOT, shift_pairs=False)
    pairs = C.plan_crab_rows(EMPTY, ROBOT, shift_pairs=True)
    _check_valid(pairs, EMPTY)
    bound = EMPTY.free_area_mm2 / C.body(ROBOT).width_mm
    # 7 shifts, each ~1,000 mm shorter: no straight back along the diagonal
    assert pairs.length_mm < plain.length_mm - 7 * 900.0
    assert pairs.length_mm <= 1.4 * bound
    assert pairs.coverage.coverage_pct >= plain.coverage.coverage_pct - 0.05
    # every shift: a crab out and a crab back in reverse at the mirrored angle, both as long
    crabs = [lg for lg in pairs.legs if lg.kind == "crab"]
    assert len(crabs) == 14
    for out, back in zip(crabs[::2], crabs[1::2]):
        assert out.reverse != back.reverse and out.phi_deg == pytest.approx(-back.phi_deg)
        assert out.length_mm == pytest.approx(back.length_mm, abs=1.0)
    # ... each climbing half the rows' spacing at the crab's travel angle
    spacing = (np.max(pairs.trajectory.y_mm) - np.min(pairs.trajectory.y_mm)) / 7
    for lg in crabs:
        assert 2 * lg.length_mm * math.sin(math.radians(C.CRAB_TRAVEL_DEG)) == pytest.approx(spacing, rel=0.01)


def test_the_start_is_where_the_cells_greedy_order_costs_least(monkeypatch):
    # the U's cells taken greedily from the lowest cell's first row leave a long way back; the
    # start _best_start picks (the greedy order run on the roadmap's costs from every row end
    # of every cell) drives less transit for the same floor
    room = R.load_room("tests/rooms/u_shape.geojson")
    p = C.plan(room, ROBOT, "crab-rows")
    monkeypatch.setattr(C, "_best_start", lambda plans, entry, rm, near=None, toward=None: None)
    lowest = C.plan(room, ROBOT, "crab-rows")
    for q in (p, lowest):
        _check_valid(q, room)
    assert p.pose0 != lowest.pose0
    assert p.length_mm < lowest.length_mm - 2000.0          # 50.5 m against 52.7 m
    assert p.summary()["coverage_of_reachable_pct"] >= lowest.summary()["coverage_of_reachable_pct"] - 0.05


def test_a_cells_exit_side_follows_its_rows():
    row = C.Row(0.0, 0.0, 2000.0, 5.0, 1995.0)
    rows = [dataclasses.replace(row, y_mm=250.0 * k) for k in range(4)]
    assert C._cell_exit_hi(rows, False) is False and C._cell_exit_hi(rows[:3], False) is True
    narrow = [dataclasses.replace(r, x_hi_mm=400.0, t_hi_mm=395.0) for r in rows]
    assert C._cell_exit_hi(narrow, True) is True           # the zig-zag across keeps the side
