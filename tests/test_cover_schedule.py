"""Coverage plans as schedules: legs -> format-2 segments -> the twin and the firmware."""
from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
import shapely
from conftest import assert_one_error_line, plans_once, run_omnigen
from ctest import build_host
from ctest import run as run_c

from omnigen.gen import sources as gen_sources
from omnigen.gen import board, generate
from omnigen.plan import schedule, tables
from omnigen.plan.compiled import compiled
from omnigen.run import sim
from omnigen.twin import store
from omnigen.plan import cover_schedule as CS
from omnigen.model import drive_model as dm
from omnigen.plan import legs as L
from omnigen.plan import room as R
from omnigen.twin import sched as S
from omnigen.errors import UserError
from omnigen.model.robot import load

ROBOT = load("robots/zheng2013.toml")
SLEW = dm.ServoModel.from_robot(ROBOT)
COUNT_MM = ROBOT.motor.full_duty_speed_mm_s / 256 * sim.FRAME_S     # one duty count for one frame

# Three runs from rest to rest: forwards, backwards, a crab; lengths off the 1/16 mm grid.
RUNS = [L.arc(1000.7), L.arc(300.3, reverse=True), L.crab(400.1, 20.0)]


def _run_lengths(csched):
    """The commanded length of each run (segments between cusps), mm."""
    out, acc = [], 0.0
    for seg in csched.segments:
        acc += seg.length_mm
        if seg.cusp:
            out.append(acc)
            acc = 0.0
    return out + [acc]


def _driven_runs(cmds):
    """Wheel travel of each run between stops, from the frames' duty counts (the left side;
    every run here has both sides at ratio 1)."""
    on = cmds.counts[0] > 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
    return [float(cmds.counts[0, a:b].sum() * COUNT_MM) for a, b in zip(edges[::2], edges[1::2])]


@pytest.fixture(scope="module")
def three_runs():
    cs = CS.legs_schedule_for(ROBOT, RUNS, name="three runs")
    return cs, sim.firmware_for(ROBOT, cs, "robots/zheng2013.toml")


@pytest.mark.simavr
def test_every_run_drives_its_last_step(three_runs):
    # A run ends with a step cut to the segment's end: the frame after that tick must carry it
    # (the settle or the end does not cut it off), so each run's wheel travel is its length
    # within the duty's error diffusion (one count).
    cs, elf = three_runs
    res = sim.run_firmware(ROBOT, cs, elf, SLEW)
    got = _driven_runs(res.commands)
    want = _run_lengths(cs)
    assert len(got) == len(want) == 3
    for g, w in zip(got, want):
        assert abs(g - w) <= COUNT_MM, (got, want)


# ---- legs -> image -> the twin ----------------------------------------------------------------------
TABLE = tables.tables_for(ROBOT)
EMPTY = R.rectangle(3000, 2000)
WITH_TABLE = R.rectangle(4000, 3000, [shapely.box(1600, 1200, 2400, 1800)])


@pytest.fixture(scope="module")
def crab_rows():
    return CS.cover_schedule_for(ROBOT, EMPTY, "crab-rows", table=TABLE)


@pytest.fixture(scope="module")
def crab_rows_compact():
    """The same plan as a compact image (it fits the EEPROM written out: "auto" would not)."""
    return CS.cover_schedule_for(ROBOT, EMPTY, "crab-rows", table=TABLE, compact="always")


@pytest.fixture(scope="module")
def table_room():
    """The 4 x 3 m room with a table, its best plan as a schedule (planned once for the tests
    that check it and drive it)."""
    return CS.cover_schedule_for(ROBOT, WITH_TABLE, "best", table=TABLE)


@pytest.fixture(scope="module")
def lane_change():
    """A crab lane change of 300 mm over 1300 mm: its legs and its schedule (also the built-in
    schedule of the firmware the EEPROM tests store a room in)."""
    legs = CS.crab_lane_change(ROBOT, 300.0, 1300.0)
    return legs, CS.legs_schedule_for(ROBOT, legs, name="lane change", table=TABLE)


def _ratio_at(k):
    return schedule.table_ratio(TABLE, k)


def _runs(segments):
    out = [[]]
    for g in segments:
        out[-1].append(g)
        if g.cusp:
            out.append([])
    return out


def test_a_room_plan_encodes_checks_and_replays(crab_rows):
    cs = crab_rows
    lim = board.sched_limits(ROBOT, TABLE)
    assert S.segments(cs.image) == list(cs.image_records) and S.expand(S.segments(cs.image)) == list(cs.segments)
    assert S.check(cs.image, lim, _ratio_at) == S.STATUS_OK          # what the firmware checks
    # a cusp where the plan stops, none elsewhere; kind and direction change only there
    assert cs.cusps == cs.cover.cusps == 35
    runs = _runs(cs.segments)
    assert len(runs) == len(CS.runs_of(ROBOT, cs.cover.legs)) == 36
    for run, legs_idx in zip(runs, CS.runs_of(ROBOT, cs.cover.legs)):
        leg = cs.cover.legs[legs_idx[0]]
        assert {(g.kind, g.reverse) for g in run} == {(S.KIND_CRAB if leg.kind == "crab" else S.KIND_ARC,
                                                      leg.reverse)}
        # the run's length: the plan's, longer by its steering's scrub (0.07 % straight ahead);
        # a crab pair's crabs also stretched so that the pair ends where the plan does
        plan_mm = sum(cs.cover.legs[i].length_mm for i in legs_idx)
        got = sum(g.length_mm for g in run)
        if leg.kind == "crab":
            assert plan_mm * (1 - CS.PAIR_MAX_STRETCH) <= got <= plan_mm * (1 + CS.PAIR_MAX_STRETCH) / 0.999 + 0.01
        else:
            assert plan_mm <= got <= plan_mm / 0.999 + 0.01
        # from rest to rest: the last segment at creep speed
        assert run[-1].step_q12 == schedule.step_q12_floor(schedule.creep_speed_mm_s(ROBOT, 120.0))
    # every cusp's settle covers the dead time and the swing to the next run's steering
    for a, b in zip(cs.segments, cs.segments[1:]):
        if a.cusp:
            end = a.a if a.kind == S.KIND_CRAB else S.sched_value_at(S.sched_decode(a.pack()), a.length_q16)
            swing = np.max(np.abs(CS.servo_of_value(ROBOT, a.kind, end) - CS.servo_of_value(ROBOT, b.kind, b.a)))
            need_s = ROBOT.servo.dead_time_ms / 1000 + swing / ROBOT.servo.slew_deg_per_s
            assert a.settle >= math.ceil(need_s * 50 - 1e-9) + 1
    # no tick commands a wheel beyond its limit (the firmware's arithmetic, its lead)
    assert schedule._wheel_over(compiled(ROBOT, TABLE), cs.image) == []
    # the bit-exact replay, swings included, against the plan by arc length
    rep = cs.report()
    print("3 x 2 m crab rows:", json.dumps(rep))
    assert rep["max_deviation_mm"] <= 0.3
    assert rep["coverage_pct"] >= 95 and rep["collision_mm2"] == 0
    assert rep["bytes"] == len(cs.image) <= store.AREA_BYTES


@pytest.mark.parametrize("which", ["plain", "compact"])
def test_the_c_executor_steps_a_room_schedule_as_the_twin(which, crab_rows, crab_rows_compact, tmp_path):
    cs = crab_rows if which == "plain" else crab_rows_compact
    assert (cs.repeats > 0, cs.image[2]) == ((False, S.FORMAT_PLAIN) if which == "plain" else (True, S.FORMAT_VERSION))
    gen = tmp_path / "gen"
    generate.write_generated(gen_sources.render_tables(ROBOT, TABLE, "robots/zheng2013.toml"), gen)
    driver = build_host("sched_driver", tmp_path, core=("sched.c", "kin.c", "bytes.c"), gen=gen,
                        gen_sources=("tables.c",))
    f = tmp_path / "room.bin"
    f.write_bytes(cs.image)
    cfg = board.firmware_config(ROBOT, TABLE)
    settle, lead = cfg.settle_ticks, cfg.lead_q8
    ex = S.Sched(cs.image)
    ex.start(settle)
    want = []
    while True:
        state, o = ex.tick(lead)
        want.append(f"t {state} {o.ds_q16} {o.a} {o.flags} {ex.position_q8()} {ex.step_q16} {ex.index}")
        if state == S.END:
            break
    assert run_c(driver, [f], [f"start {settle}", f"run {lead} 1"]) == want
    assert sum(1 for line in want if line.split()[1] == str(S.SETTLE)) > 35      # the cusps' settles ran


@pytest.mark.parametrize("strategy, bound_mm", [("rows", 1.0), ("spiral", 0.05)])
def test_other_strategies_encode_and_replay(strategy, bound_mm):
    cs = CS.cover_schedule_for(ROBOT, EMPTY, strategy, table=TABLE)
    rep = cs.report()
    print(f"3 x 2 m {strategy}:", json.dumps(rep))
    assert S.check(cs.image, board.sched_limits(ROBOT, TABLE), _ratio_at) == S.STATUS_OK
    assert rep["strategy"] == strategy and rep["collision_mm2"] == 0
    assert rep["max_deviation_mm"] <= bound_mm
    assert rep["planner"] == ("track" if strategy == "spiral" else "legs")
    assert rep["cusps"] == 0


def test_the_table_room_fits_the_eeprom(table_room):
    # The 4 m x 3 m room with a table: its best plan's image against the EEPROM's schedule area.
    cs = table_room
    rep = cs.report()
    print("4 x 3 m with a table:", json.dumps(rep))
    assert rep["coverage_pct"] >= 90 and rep["collision_mm2"] == 0
    assert rep["bytes"] <= store.AREA_BYTES
    assert rep["max_deviation_mm"] <= 0.5


def test_crab_pairs_are_encoded_to_end_where_the_plan_does():
    # Rows 3.7 m long shifted by crab pairs (a crab away from the wall, one back in reverse at
    # the mirrored angle): each pair swings from crab to crab, so its values are chosen together
    # and its lengths solved; the replay stays on the plan all along, the rows after the pairs
    # included (a heading error a pair left would drift them sideways).
    phi = L.crab_phi_for_travel_deg(ROBOT, 14.0)
    half = 125.25 / math.sin(math.radians(14.0))
    legs = []
    for k in range(6):
        legs += [L.arc(3700.0, reverse=k % 2 == 1), L.crab(half, -phi if k % 2 == 0 else phi, reverse=k % 2 == 0),
                 L.crab(half, phi if k % 2 == 0 else -phi, reverse=k % 2 == 1)]
    legs.append(L.arc(3700.0, reverse=False))
    runs = CS.runs_of(ROBOT, legs)
    assert CS._chained(legs, runs)
    values = CS._crab_values(compiled(ROBOT, TABLE), legs)
    stretch = values.stretch
    crabs = [lg for lg in legs if lg.kind == "crab"]
    assert set(values) >= {id(lg) for lg in crabs}
    for lg in crabs:        # a value near the plan's, a length within the stretch allowed
        assert abs(values[id(lg)] - lg.phi_deg * 100) <= CS.PAIR_SEARCH_CDEG
        assert abs(stretch[id(lg)] - 1.0) <= CS.PAIR_MAX_STRETCH
    cs = CS.legs_schedule_for(ROBOT, legs, name="crab pairs", table=TABLE)
    rep = cs.report()
    print("crab pairs:", json.dumps(rep))
    assert rep["cusps"] == 6 * 3
    assert rep["max_deviation_mm"] <= 0.1        # 0.63 mm with each crab chosen on its own
    # the last row ends where the plan's does
    ref, t = cs.reference, cs.replay.trajectory
    assert math.hypot(t.x_mm[-1] - ref.x_mm[-1], t.y_mm[-1] - ref.y_mm[-1]) <= 0.1


def test_an_image_that_fits_the_eeprom_beats_a_shorter_plans(monkeypatch):
    # The U: the start chosen for the cells' order drives 2.2 m less, but its compact image is a
    # few bytes larger than the plan's from the lowest cell. With an area between the two, the
    # schedule is the plan whose image fits. Each plan made once: cover_schedule_for's tries
    # below take the two made here (the planner is deterministic)
    plans_once(monkeypatch)
    room = R.load_room("tests/rooms/u_shape.geojson")
    short = CS.cover_schedule_for(ROBOT, room, "crab-rows", table=TABLE, compact="always")
    from omnigen.plan import coverage as C
    lowest = CS._legs_schedule(compiled(ROBOT, TABLE), room, C.plan(room, ROBOT, "crab-rows", order_start=False),
                               short.speed_mm_s, "always")
    assert short.cover.length_mm < lowest.cover.length_mm - 2000.0 and len(lowest.image) < len(short.image)
    monkeypatch.setattr(store, "AREA_BYTES", len(lowest.image))
    cs = CS.cover_schedule_for(ROBOT, room, "crab-rows", table=TABLE)
    assert cs.image == lowest.image and cs.cover.legs == lowest.cover.legs
    assert cs.report()["collision_mm2"] == 0


def test_a_crab_lane_change_plan(lane_change):
    legs, cs = lane_change
    ref = cs.reference
    # the swing into the crab yaws the chassis; the crab's travel, yaw included, makes the offset
    assert (ref.x_mm[-1], ref.y_mm[-1]) == pytest.approx((1500.0, 300.0), abs=1e-3)
    assert ref.theta_rad[-1] == pytest.approx(0.0, abs=1e-9)
    yaw = L.crab_yaw_rad(ROBOT, legs[1].phi_deg)
    assert np.min(ref.theta_rad) == pytest.approx(yaw, abs=1e-6)
    assert cs.report()["max_deviation_mm"] <= 0.2
    with pytest.raises(UserError, match="crab travelling at"):
        CS.crab_lane_change(ROBOT, 300.0, 1000.0)


# ---- the command line --------------------------------------------------------------------------------
def test_schedule_room_json_and_files(tmp_path):
    proc = run_omnigen("schedule", "--room-mm", "3000x2000", "--coverage", "crab-rows", "--json",
                       "--out", tmp_path / "out", "--plot", tmp_path / "out" / "room.png", check=True)
    rep = json.loads(proc.stdout)
    assert set(rep) == {"planner", "segments", "bytes", "length_mm", "duration_s", "max_deviation_mm",
                        "rms_deviation_mm", "infeasible_mm", "departure_mm", "strategy", "coverage_pct",
                        "collision_mm2", "cusps", "reachable_pct", "coverage_of_reachable_pct", "unreachable_mm2",
                        "unreachable", "records", "repeats"}
    assert rep["strategy"] == "crab-rows" and rep["collision_mm2"] == 0 and rep["cusps"] == 35
    # the image's records: the segments, fewer where alike rows are REPEAT records
    assert rep["records"] < rep["segments"] if rep["repeats"] else rep["records"] == rep["segments"]
    assert rep["bytes"] == 66 + 14 * rep["records"]
    # the reachable floor: all but the strip the clearance keeps along the walls
    assert rep["coverage_pct"] <= rep["reachable_pct"] < 100.0 and rep["coverage_of_reachable_pct"] >= 99.0
    assert [u["reason"].split(" (")[0] for u in rep["unreachable"]] == ["within 12 mm of a wall or furniture"]
    image = (tmp_path / "out" / "schedule.bin").read_bytes()
    assert len(image) == rep["bytes"]
    assert (tmp_path / "out" / "room.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "legs encoded exactly" in (tmp_path / "out" / "schedule.h").read_text()
    assert _widest_blank_band(tmp_path / "out" / "room.png") < 0.08      # no empty half page between panels
    run_omnigen("schedule", "--room-mm", "1500x4000", "--coverage", "crab-rows", "--json", "--plot",
                tmp_path / "tall.png", check=True)
    assert _widest_blank_band(tmp_path / "tall.png") < 0.08              # nor for a tall room


def _widest_blank_band(png) -> float:
    """The tallest run of wholly white pixel rows inside the image, as a fraction of its height."""
    import matplotlib.image as mpimg
    img = mpimg.imread(png)[..., :3]
    blank = np.all(img > 0.99, axis=(1, 2))
    widest = run = 0
    for b in blank:
        run = run + 1 if b else 0
        widest = max(widest, run)
    return widest / img.shape[0]


def test_schedule_room_geojson_text_report(tmp_path):
    room = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Polygon",
                                         "coordinates": [[[0, 0], [2500, 0], [2500, 1800], [0, 1800]]]}},
        {"type": "Feature", "geometry": {"type": "Polygon",
                                         "coordinates": [[[1000, 700], [1500, 700], [1500, 1100], [1000, 1100]]]}}]}
    f = tmp_path / "room.geojson"
    f.write_text(json.dumps(room))
    proc = run_omnigen("schedule", "--room", f, check=True)
    out = proc.stdout
    assert "room: room.geojson, free area 4.300 m², 1 obstacle(s)" in out
    assert "collision 0 mm²" in out and "fits the EEPROM's 3840-byte schedule area" in out


@pytest.mark.parametrize("args, fragments", [
    (["--room-mm", "3000by2000"], ["--room-mm", "not a room size"]),
    (["--room-mm", "3x2"], ["--room-mm", "looks like metres"]),
    (["--room-mm", "0x2000"], ["--room-mm", "not a positive size"]),
    (["--room", "missing.geojson"], ["missing.geojson", "not found"]),
    (["--room-mm", "300x300"], ["300 x 300 mm", "no strategy plans this room", "does not fit"]),
    (["--room", os.path.abspath("tests/rooms/l_empty.geojson"), "--coverage", "rows"],
     ["l_empty.geojson", "rows: no rectangular cell of the room fits U-turns", "the largest, 3000 x 1500 mm"]),
    (["--room-mm", "3000x2000", "--circle-mm", "500"], ["--circle-mm", "conflicts with --room-mm"]),
    (["--room-mm", "3000x2000", "--room", "x.geojson"], ["--room", "conflicts with --room-mm"]),
    (["--room-mm", "3000x2000", "--planner", "clamp"], ["--planner", "does not apply to a room"]),
    # accepted and ignored, even negative (without a room: "not a distance")
    (["--room-mm", "3000x2000", "--max-departure-mm", "5"], ["--max-departure-mm", "does not apply to a room"]),
    (["--room-mm", "3000x2000", "--max-departure-mm", "-1"], ["--max-departure-mm", "does not apply to a room"]),
    (["--coverage", "rows"], ["--coverage", "only applies to a room"]),
    (["--room-mm", "3000x2000", "--coverage", "zigzag"], ["--coverage", "invalid choice"]),
])
def test_room_options_bad_input_is_one_line(args, fragments, tmp_path):
    proc = run_omnigen("schedule", *args, "--out", tmp_path / "out", cwd=tmp_path)
    assert_one_error_line(proc, *fragments)
    assert not (tmp_path / "out").exists()


def test_room_geojson_bad_input_is_one_line(tmp_path):
    bad = tmp_path / "bad.geojson"
    bad.write_text('{"type": "Polygon", "coordinates": [[[0, 0], [3000, 0], [0, 2000], [3000, 2000]]]}')
    assert_one_error_line(run_omnigen("schedule", "--room", bad), "bad.geojson", "not a simple polygon")
    bad.write_text('{"type": "Polygon"')
    assert_one_error_line(run_omnigen("schedule", "--room", bad), "bad.geojson", "not JSON")


# ---- driven by the firmware in simavr -----------------------------------------------------------------
@pytest.mark.simavr
def test_a_crab_lane_change_driven_by_the_firmware(lane_change):
    legs, cs = lane_change
    elf = sim.firmware_for(ROBOT, cs, "robots/zheng2013.toml")
    res = sim.run_firmware(ROBOT, cs, elf, SLEW)
    p = res.path
    heading = np.degrees(p.theta_rad)
    end = (p.x_mm[-1], p.y_mm[-1])
    print(f"crab lane change 300 mm over 1300 mm (phi {legs[1].phi_deg:.2f} deg): end ({end[0]:.3f}, "
          f"{end[1]:.3f}) mm, heading at the end {heading[-1]:+.4f} deg, during the crab "
          f"{heading.min():+.3f} deg, max deviation {res.report()['max_deviation_mm']:.3f} mm")
    assert abs(heading[-1] - heading[0]) <= 0.5
    assert math.hypot(end[0] - 1500.0, end[1] - 300.0) <= 2.0
    # the heading during the manoeuvre is the swing's yaw (legs.crab_yaw_rad), and returns
    assert heading.min() == pytest.approx(math.degrees(L.crab_yaw_rad(ROBOT, legs[1].phi_deg)), abs=0.1)
    assert res.report()["max_deviation_mm"] <= 2.0
    np.testing.assert_array_equal(res.commands.servo_ocr[:, :res.twin.servo_ocr.shape[1]], res.twin.servo_ocr)


@pytest.mark.simavr
def test_the_best_plan_of_an_empty_room_driven_by_the_firmware(tmp_path):
    proc = run_omnigen("sim", "--room-mm", "3000x2000", "--json", "--plot", tmp_path / "run.png", check=True)
    rep = json.loads(proc.stdout)
    print("3 x 2 m best, firmware in simavr:", json.dumps(rep))
    assert rep["strategy"] == "crab-rows" and rep["finished"]
    assert rep["coverage_pct"] >= 95
    assert rep["collision_mm2"] == 0
    assert rep["max_deviation_mm"] <= 2.0
    assert (tmp_path / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.simavr
def test_firmware_and_twin_drive_a_room_alike(crab_rows):
    elf = sim.firmware_for(ROBOT, crab_rows, "robots/zheng2013.toml")
    fw = sim.run_firmware(ROBOT, crab_rows, elf, SLEW)
    n = fw.twin.servo_ocr.shape[1]
    np.testing.assert_array_equal(fw.commands.servo_ocr[:, :n], fw.twin.servo_ocr)
    np.testing.assert_array_equal(fw.commands.counts[:, :n], fw.twin.counts)
    on = fw.twin.counts[np.array(sim.SIDE_OF_MODULE)] > 0
    np.testing.assert_array_equal(fw.commands.forward[:, :n][on], fw.twin.forward[on])
    assert fw.report()["max_servo_error_ticks"] <= 0.5


@pytest.mark.simavr
def test_the_table_room_runs_from_the_eeprom(table_room, lane_change, tmp_path):
    # The 4 m x 3 m room's schedule stored in the EEPROM (as an upload leaves it) of a firmware
    # whose built-in schedule is something else: checked after reset, run, driven as planned.
    cs, (_, other) = table_room, lane_change
    elf = sim.firmware_for(ROBOT, other, "robots/zheng2013.toml")
    ee = tmp_path / "ee.bin"
    ee.write_bytes(store.eeprom_image(cs.image))
    res = sim.run_firmware(ROBOT, cs, elf, SLEW, uart_extra=[(sim.RUN_AT_S + 0.1, b"?\n")], eeprom=ee)
    status = next(line for line in res.trace.lines() if line.startswith("status"))
    assert "src=stored" in status and "sst=ok" in status and f"scrc={cs.crc:04X}" in status
    rep = res.report()
    print("4 x 3 m with a table, from the EEPROM, firmware in simavr:", json.dumps(rep))
    assert rep["finished"] and rep["coverage_pct"] >= 90 and rep["collision_mm2"] == 0
    assert rep["max_deviation_mm"] <= 2.0


# ---- compact images: alike rows as REPEAT records ---------------------------------------------------------
def _row_pair(length_u: int, crab: int, jitter: int = 0):
    """A crab-rows row pair as the encoder writes it: the row, its brake, the back-off, the shift,
    the re-cover, and back."""
    def pair(sign, rev):
        return [S.Segment(length_u, 9830, reverse=rev, coarse=True),
                S.Segment(9334 - jitter, 1638, reverse=rev, cusp=True, settle=2),
                S.Segment(1212, 1638, reverse=not rev, cusp=True, settle=6),
                S.Segment(15779, 9830, sign * crab, kind=S.KIND_CRAB, reverse=not rev, coarse=True),
                S.Segment(9327, 1638, sign * crab, kind=S.KIND_CRAB, reverse=not rev, cusp=True, settle=6)]
    return pair(-1, False) + pair(1, True)


def test_alike_rows_become_one_period_and_a_repeat():
    rows = [g for k in range(6) for g in _row_pair(50000, 2313, jitter=(-1) ** k * 3)]
    lead = [S.Segment(800, 4000, cusp=True, settle=3)]
    records = CS.compact_records(lead + rows + lead)
    assert [r.is_repeat for r in records].count(True) == 1
    rep = next(r for r in records if r.is_repeat)
    assert (rep.period, rep.passes) == (10, 5) and len(records) == 1 + 10 + 1 + 1
    driven = S.expand(records)
    assert len(driven) == len(lead + rows + lead)
    # the period holds the passes' mean lengths: the rows' ends do not creep
    assert sum(g.length_q16 for g in driven) == sum(g.length_q16 for g in lead + rows + lead)
    assert all(CS._alike(a, b, CS.COMPACT_LENGTH_TOL_U) for a, b in zip(driven, lead + rows + lead))


def test_rows_that_differ_stay_plain():
    longer = [g for k in range(4) for g in _row_pair(50000 + 2 * k, 2313)]        # 1/8 mm longer each time
    assert CS.compact_records(longer) == longer
    other_crab = _row_pair(50000, 2313) + _row_pair(50000, 2313 + CS.COMPACT_CRAB_TOL_CDEG + 1)
    assert CS.compact_records(other_crab, crab_tol_cdeg=CS.COMPACT_CRAB_TOL_CDEG) == other_crab
    near_crab = _row_pair(50000, 2313) + _row_pair(50000, 2309)
    assert len(CS.compact_records(near_crab, crab_tol_cdeg=4)) == 11
    # no cusp at the period's end: no REPEAT (the check would refuse it)
    no_cusp = [S.Segment(100, 1000)] * 8
    assert CS.compact_records(no_cusp) == no_cusp


def test_crab_pairs_lengths_solved_per_pass_still_repeat():
    # a crab pair's lengths are solved per pass (a few tenths of a mm apart): with the crab
    # tolerance on, crabs within COMPACT_CRAB_LENGTH_TOL_U repeat; straights keep theirs
    def pairs(d_crab_u, d_row_u=0):
        out = []
        for k in range(4):      # each pass longer than the one before (no period of two passes)
            out += [S.Segment(50000 + k * d_row_u, 9830, coarse=True),
                    S.Segment(9334, 1638, cusp=True, settle=2),
                    S.Segment(7000 + k * d_crab_u // 16, 9830, -2313, kind=S.KIND_CRAB, reverse=True,
                              coarse=True),
                    S.Segment(9327, 1638, -2313, kind=S.KIND_CRAB, reverse=True, cusp=True, settle=10),
                    S.Segment(7000, 9830, 2313, kind=S.KIND_CRAB, coarse=True),
                    S.Segment(9327, 1638, 2313, kind=S.KIND_CRAB, cusp=True, settle=6)]
        return out
    tol = CS.COMPACT_CRAB_TOL_CDEG
    near = pairs(CS.COMPACT_CRAB_LENGTH_TOL_U // 3)         # the last pass within the tolerance of the first
    assert len(CS.compact_records(near, crab_tol_cdeg=tol)) == 6 + 1
    assert CS.compact_records(near) == near                 # no crab tolerance: exact lengths only
    far = pairs(CS.COMPACT_CRAB_LENGTH_TOL_U + 16)          # the next pass already beyond it
    assert CS.compact_records(far, crab_tol_cdeg=tol) == far
    rows = pairs(0, d_row_u=2)                              # a row 1/8 mm longer every other pass
    assert CS.compact_records(rows, crab_tol_cdeg=tol) == rows


def test_a_compact_room_image_is_the_plan_within_its_bound(crab_rows, crab_rows_compact):
    plain, cs = crab_rows.report(), crab_rows_compact.report()
    assert cs["records"] < plain["records"] == plain["segments"] == cs["segments"]
    assert cs["bytes"] < plain["bytes"] and cs["repeats"] >= 1
    assert cs["cusps"] == plain["cusps"] and cs["length_mm"] == pytest.approx(plain["length_mm"], abs=0.5)
    assert cs["max_deviation_mm"] <= plain["max_deviation_mm"] + CS.COMPACT_EXTRA_DEVIATION_MM
    lim = board.sched_limits(ROBOT, TABLE)
    assert S.check(crab_rows_compact.image, lim, _ratio_at) == S.STATUS_OK
    assert S.expand(S.segments(crab_rows_compact.image)) == list(crab_rows_compact.segments)


@pytest.mark.simavr
def test_a_compact_room_image_runs_from_the_eeprom_as_the_twin(crab_rows, crab_rows_compact, lane_change, tmp_path):
    """Format 3 stored in the EEPROM of a firmware whose built-in schedule is something else:
    checked after reset, run, every frame the twin's."""
    cs, (_, other) = crab_rows_compact, lane_change
    elf = sim.firmware_for(ROBOT, other, "robots/zheng2013.toml")
    ee = tmp_path / "ee.bin"
    ee.write_bytes(store.eeprom_image(cs.image))
    fw = sim.run_firmware(ROBOT, cs, elf, SLEW, uart_extra=[(sim.RUN_AT_S + 0.1, b"?\n")], eeprom=ee)
    status = next(line for line in fw.trace.lines() if line.startswith("status"))
    assert "src=stored" in status and "sst=ok" in status and f"scrc={cs.crc:04X}" in status
    n = fw.twin.servo_ocr.shape[1]
    np.testing.assert_array_equal(fw.commands.servo_ocr[:, :n], fw.twin.servo_ocr)
    np.testing.assert_array_equal(fw.commands.counts[:, :n], fw.twin.counts)
    rep = fw.report()
    print("3 x 2 m crab rows, compact, from the EEPROM, firmware in simavr:", json.dumps(rep))
    assert rep["finished"] and rep["coverage_pct"] >= 95 and rep["collision_mm2"] == 0
    assert rep["max_deviation_mm"] <= crab_rows.report()["max_deviation_mm"] + CS.COMPACT_EXTRA_DEVIATION_MM


def test_a_curvature_ramp_beyond_the_format_is_one_error_naming_it():
    # 0.003 /mm over 1 mm is beyond the arc slope's 2^-9 /mm²; over 2 mm it is within
    with pytest.raises(UserError, match=r"curvature ramp of 0.003 /mm² is beyond the schedule format's 0.00195 "
                                        r"/mm².*over at least 1.5 mm"):
        CS.legs_schedule_for(ROBOT, [L.arc(1.0, 0.0, 0.003)])
    ok = CS.legs_schedule_for(ROBOT, [L.arc(2.0, 0.0, 0.003), L.arc(100.0, 0.003)])
    assert float(ok.deviation_mm.max()) < 1.0


def test_a_wheel_limit_no_speed_meets_is_one_error_naming_it():
    """The speed passes end: at the slowest step the format holds a wheel still beyond
    motor.max_wheel_speed_mm_s is the motor's limit, said in one line (it was `a bug to
    report`); a limit the passes can meet is met."""
    text = open("robots/zheng2013.toml").read()
    assert "max_wheel_speed_mm_s = 200.0" in text
    from omnigen.model.kinematics import radius_min_mm
    from omnigen.model.robot import parse
    for v, fails in ((0.01, True), (0.1, False)):
        robot = parse(text.replace("max_wheel_speed_mm_s = 200.0", f"max_wheel_speed_mm_s = {v}"), "slow.toml")
        k = 0.999 / radius_min_mm(robot)
        legs = [L.arc(30, 0, k), L.arc(300, k), L.arc(30, k, 0)]
        if fails:
            with pytest.raises(UserError, match=r"a wheel would turn 1.69 x motor.max_wheel_speed_mm_s \(0.01 mm/s\) "
                                                r"even at the slowest speed"):
                CS.legs_schedule_for(robot, legs)
        else:
            cs = CS.legs_schedule_for(robot, legs)
            assert not schedule._wheel_over(compiled(robot), cs.image)


def test_rows_refuse_a_radius_min_tighter_than_their_ramps():
    from omnigen.plan import coverage
    from omnigen.model.robot import parse
    text = open("robots/zheng2013.toml").read()
    # a pivot 5 mm from the centre turns very tight
    tight = parse(text.replace("pivot_distance_mm = 92.0", "pivot_distance_mm = 5.0")
                  .replace("link_mm = 75.0", "link_mm = 4.0"), "tight.toml")
    from omnigen.model.kinematics import radius_min_mm
    if radius_min_mm(tight) * math.pi / 2 > coverage.RAMP_MM * 0.999:
        pytest.fail(f"the test robot is not tight enough (radius_min {radius_min_mm(tight):.1f} mm)")
    with pytest.raises(UserError, match=r"tight.toml: rows: radius_min .* too tight for the turns' 30 mm curvature"):
        coverage._quarter_legs(tight, 1.0)


def test_a_gyro_robot_settles_into_an_arc_run_until_the_gyro_shows_the_swing():
    # the heading hold's arc law acts once the wheels roll, on a heading whose reads arrive
    # GYRO_LAG_TICKS late: a cusp out of a crab into a straight waits for them; a cusp into a
    # crab (the crab law settles on its own) and everything without [imu] stay as they were
    import dataclasses
    sensors = load("robots/zheng2013_sensors.toml")
    legs = CS.crab_lane_change(sensors, 120.0, 700.0)
    gyro = CS.legs_schedule_for(sensors, legs, plan_headings=False).segments
    plain = CS.legs_schedule_for(dataclasses.replace(sensors, imu=None), legs, plan_headings=False).segments
    assert len(gyro) == len(plain)
    extra = []
    for i, (g, p) in enumerate(zip(gyro, plain)):
        assert dataclasses.replace(g, settle=p.settle) == p
        if g.settle != p.settle:
            extra.append(i)
            assert g.cusp and g.kind == S.KIND_CRAB and gyro[i + 1].kind == S.KIND_ARC
            assert g.settle == p.settle + CS.GYRO_LAG_TICKS == p.settle + 2
    assert len(extra) == 1          # the crab's end; the straight into the crab keeps its settle
    assert any(g.cusp and g.kind == S.KIND_ARC and gyro[i + 1].kind == S.KIND_CRAB for i, g in enumerate(gyro))
