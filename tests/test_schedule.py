"""Schedules: planners, the fit, the speed envelope, the replay, rendering, and the
`omnigen schedule` contract. The format and its executor: tests/test_sched.py."""
from __future__ import annotations

import json
import math
import re
import struct
import subprocess

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from conftest import DEFAULT_ROBOT, REPO, run_omnigen
from omnigen import __version__, identity, kinematics, paths, planner, sched, toolchain
from omnigen import schedule as S
from omnigen.codegen import write_files
from omnigen.robot import load, parse

CORE = REPO / "firmware" / "core"


@pytest.fixture(scope="module")
def robot():
    return load(DEFAULT_ROBOT)


@pytest.fixture(scope="module")
def spiral_schedules(robot):
    path = S.default_path(robot)
    return {name: S.schedule_for(robot, path, name) for name in ("track", "clamp")}


# ---- the pipeline's figures ---------------------------------------------------------------------------
def test_circle_is_one_curvature_exact_to_the_lsb(robot):
    # the clamp planner keeps a feasible circle's curvature as it is: one segment at cruise (the
    # executor ramps it up from rest) and the last one at creep speed, where the run slows down
    path = paths.circle(500)
    sch = S.schedule_for(robot, path, "clamp")
    want = round(2**32 / 500)
    assert {seg.a for seg in sch.segments} == {want} and {seg.b for seg in sch.segments} == {0}
    assert abs(want / 2**32 - 1 / 500) <= 2**-33
    assert len(sch.segments) == 2 and sch.length_mm == pytest.approx(path.length_mm, abs=S.GRID_MM)


def test_spiral_replay_within_tolerance_with_either_planner(spiral_schedules):
    for sched in spiral_schedules.values():
        r = sched.report()
        assert r["max_deviation_mm"] <= sched.tolerance_mm
        assert 0 < r["rms_deviation_mm"] <= r["max_deviation_mm"]
        # the last segment ends where the replay reaches the planned path's end: the fit's
        # small lateral offsets on the curves leave a fraction of a millimetre along it
        assert r["length_mm"] == pytest.approx(sched.plan.length_mm, abs=0.5)
        end = np.hypot(sched.replay.x_mm[-1] - sched.plan.x_mm[-1], sched.replay.y_mm[-1] - sched.plan.y_mm[-1])
        assert end <= sched.tolerance_mm


def test_track_rejoins_the_spiral_and_clamp_does_not(spiral_schedules):
    track, clamp = spiral_schedules["track"].plan, spiral_schedules["clamp"].plan
    (st,) = track.stretches
    assert st.kind == "curvature" and st.start_mm == 0.0 and 1300 < st.length_mm < 1450
    (rj,) = track.rejoins
    # back within 1 mm for good, within a bounded length after the infeasible start
    assert rj.at_mm is not None and rj.after_mm < 1000
    i = int(np.searchsorted(track.s_mm, rj.at_mm))
    assert np.max(track.distance_to_ideal_mm[i:]) < planner.REJOIN_MM
    # the plan is the follower's curvature linear in pieces, within SIMPLIFY_MM of its path
    assert np.max(track.distance_to_ideal_mm[-len(track.s_mm) // 2:]) < planner.SIMPLIFY_MM + 0.05
    assert clamp.rejoins[0].at_mm is None
    assert clamp.departure_mm > 300 and track.departure_mm < 0.3 * clamp.departure_mm


def test_track_planner_respects_the_robot(robot, spiral_schedules):
    pl = spiral_schedules["track"].plan
    k = pl.kappa_per_mm
    assert np.max(np.abs(k)) <= pl.limits.kappa_max_per_mm * (1 + 1e-12)
    # |dkappa/ds| within the servo slew at the cruise speed (rate limit evaluated per step)
    rate = np.abs(np.diff(k)) / np.diff(pl.s_mm)
    assert np.all(rate <= pl.limits.rate_per_mm2(k[:-1]) * (1 + 1e-6) + 1e-12)
    # so no servo moves faster than its slew at the planned speed
    servo = kinematics.inverse(robot.geometry, k).servo_deg
    dservo_per_s = np.max(np.abs(np.diff(servo, axis=1)), axis=0) / np.diff(pl.s_mm) * pl.limits.speed_mm_s
    assert np.max(dservo_per_s) <= robot.servo.slew_deg_per_s * 1.01


def test_speed_ramps_from_rest_to_cruise_and_down_to_creep(robot):
    sch = S.schedule_for(robot, paths.line(2000))
    assert len(sch.segments) == 2                      # a straight is one segment, plus the slow end
    v = sch.replay.ds_q16 / 65536 * S.TICK_HZ          # the driven speed, tick by tick
    accel = robot.drive.accel_mm_s2 / S.TICK_HZ
    assert v[0] == pytest.approx(accel, abs=0.01)                      # from rest
    assert np.max(np.abs(np.diff(v[:-1]))) <= accel + 0.01              # never faster than the ramp
    assert np.max(v) == pytest.approx(robot.drive.max_speed_mm_s, abs=0.02)
    creep = S.creep_speed_mm_s(robot, robot.drive.max_speed_mm_s)
    assert v[-2] == pytest.approx(creep, abs=0.02) and v[-1] <= creep + 0.02   # the run ends slow


def test_desaturation_keeps_every_wheel_within_its_limit(robot, tmp_path):
    """A wheel limit below what the outer wheel needs on a tight circle slows the chassis there,
    and the envelope slows it down before the curve begins."""
    slow = parse(DEFAULT_ROBOT.read_text().replace("max_wheel_speed_mm_s = 200.0", "max_wheel_speed_mm_s = 130.0"),
                 "slow.toml")
    # a straight, then half a circle of 400 mm to the right, as waypoints
    t = np.linspace(0, np.pi, 40)
    pts = np.concatenate([np.column_stack([np.linspace(0, 600, 13)[:-1], np.zeros(12)]),
                          np.column_stack([600 + 400 * np.sin(t), -400 + 400 * np.cos(t)])])
    csv = tmp_path / "hook.csv"
    csv.write_text("\n".join(f"{x:.3f},{y:.3f}" for x, y in pts))
    for p in (paths.circle(-400), paths.waypoints(str(csv))):
        sch = S.schedule_for(slow, p, "track")
        rep = sch.replay
        ratio = kinematics.inverse(slow.geometry, rep.kappa_q32 / 2**32).speed_ratio
        wheel = rep.ds_q16 / 65536 * S.TICK_HZ * np.max(ratio, axis=0)
        assert np.max(wheel) <= 130.0 + 0.1


def test_half_lsb_curvature_bias_costs_far_below_a_millimetre(spiral_schedules):
    sch = spiral_schedules["clamp"]
    rep = sch.replay
    x, y, _ = S.drive_ticks(rep.value + 0.5, rep.flags, rep.ds_q16 / 65536, sch.path.pose0)
    shift = np.hypot(x - rep.x_mm, y - rep.y_mm)
    assert sch.length_mm > 20000 and np.max(shift) < 0.05


def test_mid_tick_curvature_is_what_keeps_the_replay_on_the_path(spiral_schedules):
    sch = spiral_schedules["clamp"]
    start = S.replay(sch.image, sch.path.pose0, lead_q8=0)
    dev = S.replay_deviation_mm(start, sch.plan)
    # reading kappa at the tick's start lags half a tick: millimetres on the spiral
    assert np.max(dev) > 10 * sch.report()["max_deviation_mm"]


def _smooth_curve(seed: int) -> paths.Path:
    rng = np.random.default_rng(seed)
    n = rng.integers(1, 4)
    amp = rng.uniform(-1, 1, n) * rng.uniform(50, 400) / np.arange(1, n + 1) ** 2
    length = rng.uniform(800, 4000)
    wave = " + ".join(f"{a:.4f}*sin({k}*x/{length / 2 / math.pi:.4f})" for k, a in enumerate(amp, start=1))
    return paths.explicit(wave, f"0:{length:.3f}")


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.sampled_from(["track", "clamp"]), st.sampled_from([0.05, 0.1, 0.25]))
def test_replay_within_tolerance_on_random_smooth_curves(robot, seed, planner_name, tolerance):
    sch = S.schedule_for(robot, _smooth_curve(seed), planner_name, tolerance_mm=tolerance)
    assert sch.report()["max_deviation_mm"] <= tolerance
    assert sched.segments(sch.image) == list(sch.segments)


def test_render_is_deterministic_and_holds_the_image(spiral_schedules):
    sched = spiral_schedules["track"]
    files = S.render_schedule(sched, "robots/zheng2013.toml")
    assert files == S.render_schedule(sched, "robots/zheng2013.toml")
    assert set(files) == {"schedule.h", "schedule.c", "schedule.bin"}
    assert files["schedule.bin"] == sched.image
    for name in ("schedule.h", "schedule.c"):
        first = files[name].splitlines()[0]
        assert first == f"/* generated by omnigen {__version__} from robots/zheng2013.toml — do not edit"
    c = files["schedule.c"]
    body = c[c.index("schedule_image[SCHEDULE_IMAGE_BYTES] CORE_CONST_DATA = {"):].split("};")[0]
    body = re.sub(r"/\*.*?\*/", "", body, flags=re.S)        # the per-segment comments
    values = [int(v) for v in re.findall(r"\b(\d+)U\b", body)]
    assert bytes(values) == sched.image
    h = files["schedule.h"]
    assert f"#define SCHEDULE_IMAGE_BYTES {len(sched.image)}" in h and "Regenerate" in h
    assert "Archimedean spiral" in h and identity.plan_id(sched.robot) in h


# ---- the command --------------------------------------------------------------------------------------
CONTRACT = {"planner": str, "segments": int, "bytes": int, "length_mm": float, "duration_s": float,
            "max_deviation_mm": float, "rms_deviation_mm": float, "infeasible_mm": float, "departure_mm": float,
            "departure_at_mm": list, "n_min": int, "refits": int}


def test_done_when_spiral_json_with_either_planner():
    reports = {}
    for name in ("track", "clamp"):
        proc = run_omnigen("schedule", "--spiral", "--turns", "5", "--planner", name, "--json", check=True)
        r = json.loads(proc.stdout)
        # the infeasible centre is one warning line on stderr, the JSON keeps its figures
        (line,) = proc.stderr.splitlines()
        assert line.startswith("warning: --spiral: the robot cannot follow this path within 1 mm")
        assert len(r["departure_at_mm"]) == 3 and 0 < r["n_min"] <= r["segments"]
        assert set(r) == set(CONTRACT) and all(isinstance(r[k], t) or (t is float and isinstance(r[k], int))
                                               for k, t in CONTRACT.items())
        assert r["planner"] == name and r["max_deviation_mm"] <= 1.0
        reports[name] = r
    assert reports["track"]["departure_mm"] < 0.3 * reports["clamp"]["departure_mm"]
    assert reports["track"]["infeasible_mm"] == reports["clamp"]["infeasible_mm"] > 1000


def test_cli_writes_files_and_a_plot(tmp_path):
    out, png = tmp_path / "gen", tmp_path / "plots" / "spiral.png"
    png.parent.mkdir()
    proc = run_omnigen("schedule", "--out", out, "--plot", png, check=True)
    assert "departure from the ideal path" in proc.stdout and "back within 1 mm" in proc.stdout
    assert sorted(p.name for p in out.iterdir()) == ["schedule.bin", "schedule.c", "schedule.h"]
    assert sched.check_format((out / "schedule.bin").read_bytes()) == sched.STATUS_OK
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    assert width >= 600 and height >= 800


@pytest.mark.avr
def test_generated_schedule_builds_for_the_atmega128_in_flash(spiral_schedules, tmp_path):
    write_files(tmp_path, S.render_schedule(spiral_schedules["track"], "robots/zheng2013.toml"))
    obj = tmp_path / "schedule.o"
    subprocess.run([toolchain.FW_CC, *toolchain.FW_CFLAGS, f"-I{CORE}", f"-I{tmp_path}", "-c",
                    str(tmp_path / "schedule.c"), "-o", str(obj)], check=True, capture_output=True, text=True)
    size = subprocess.run(["avr-size", "-A", str(obj)], check=True, capture_output=True, text=True).stdout
    # the image lives in flash (.progmem.data), not in RAM (.data)
    assert "progmem" in size and not any(line.startswith(".data ") and int(line.split()[1]) > 0
                                         for line in size.splitlines())


def test_the_generated_version_guard_fires(spiral_schedules, tmp_path):
    files = S.render_schedule(spiral_schedules["track"], "robots/zheng2013.toml")
    files["schedule.h"] = files["schedule.h"].replace(f"#define SCHEDULE_FORMAT_VERSION {sched.FORMAT_VERSION}",
                                                      f"#define SCHEDULE_FORMAT_VERSION {sched.FORMAT_VERSION + 1}")
    write_files(tmp_path, files)
    proc = subprocess.run([toolchain.HOST_CC, *toolchain.HOST_CFLAGS, f"-I{CORE}", f"-I{tmp_path}", "-c",
                           str(tmp_path / "schedule.c"), "-o", str(tmp_path / "s.o")], capture_output=True, text=True)
    assert proc.returncode != 0 and "Regenerate" in proc.stderr
