"""Schedules: planners, fit, fixed-point format, the C core against its Python twin bit for bit,
rendering, and the `omnigen schedule` contract (the issue's done-when figures)."""
from __future__ import annotations

import json
import math
import random
import re
import struct
import subprocess

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from conftest import DEFAULT_ROBOT, REPO, run_omnigen
from omnigen import __version__, kinematics, paths, planner
from omnigen import schedule as S
from omnigen.codegen import write_files
from omnigen.robot import load, parse

HOST_CFLAGS = ["-std=c11", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Werror"]
AVR_CFLAGS = ["-mmcu=atmega128", "-DF_CPU=16000000UL", "-Os", "-std=c11", "-Wall", "-Wextra", "-Werror"]
CORE = REPO / "firmware" / "core"


@pytest.fixture(scope="module")
def robot():
    return load(DEFAULT_ROBOT)


@pytest.fixture(scope="module")
def spiral_schedules(robot):
    path = S.default_path(robot)
    return {name: S.schedule_for(robot, path, name) for name in ("track", "clamp")}


# ---- format ---------------------------------------------------------------------------------------
def test_crc16_is_ccitt_false():
    assert S.crc16(b"123456789") == 0x29B1          # the catalogue check value


def _random_segments(rng, n):
    segs = []
    for _ in range(n):
        coarse = rng.random() < 0.5
        length_u = rng.randint(1, S.MAX_SEGMENT_U)
        k0 = rng.randint(-2**26, 2**26)
        # any slope whose end curvature stays in the format's range
        span = (S.KAPPA_LIMIT_Q32 // 2) * 65536 // length_u
        slope = max(-2**31, min(2**31 - 1, rng.randint(-span, span)))
        segs.append(S.Segment(length_u, k0, slope, rng.randint(1, S.STEP_Q12_MAX), coarse))
    return segs


def test_encode_decode_roundtrip_and_validation():
    rng = random.Random(7)
    segs = _random_segments(rng, 40)
    image = S.encode(segs)
    assert len(image) == S.HEADER.size + 40 * S.SEGMENT.size + S.CRC_BYTES
    assert S.decode(image) == segs
    assert S.check_image(image) == S.STATUS_OK
    bad_magic = b"XS" + image[2:]
    bad_version = image[:2] + bytes([S.FORMAT_VERSION + 1]) + image[3:]
    flipped = bytearray(image)
    flipped[20] ^= 0x04
    assert S.check_image(bad_magic) == S.STATUS_VERSION
    assert S.check_image(bad_version) == S.STATUS_VERSION
    assert S.check_image(image[:-1]) == S.STATUS_SIZE
    assert S.check_image(image[:5]) == S.STATUS_SIZE
    assert S.check_image(bytes(flipped)) == S.STATUS_CRC


@pytest.mark.parametrize("seg, fragment", [
    (S.Segment(0, 0, 0, 100), "segment length"),
    (S.Segment(10, 0, 0, 0), "speed"),
    (S.Segment(10, 0, 0, S.STEP_Q12_MAX + 1), "speed"),
    (S.Segment(10, S.KAPPA_LIMIT_Q32 + 1, 0, 100), "curvature"),
    (S.Segment(65535, 0, 2**31 - 1, 100), "curvature"),
])
def test_encode_refuses_out_of_format(seg, fragment):
    with pytest.raises(S.FormatRangeError, match=fragment):
        S.encode([seg])


def test_encode_refuses_an_image_beyond_64k():
    with pytest.raises(S.FormatRangeError, match="bytes"):
        S.encode([S.Segment(1, 0, 0, 1)] * 6000)


def test_cursor_steps_the_segments_arithmetic():
    rng = random.Random(3)
    segs = _random_segments(rng, 6)
    cur = S.Cursor(S.encode(segs))
    start = 0
    for seg in segs:
        for u in (0, 1, seg.length_u // 2, seg.length_u - 1):
            cur.rewind()
            cur.advance(start + (u << seg.shift))
            assert cur.kappa_q32() == seg.kappa_q32_at(u)
            assert cur.step_q16 == seg.step_q12 << 4
        start += seg.length_q16
    cur.rewind()
    assert cur.advance(start - 1) == 1
    assert cur.advance(1) == 0                      # reaching the end is the end
    assert cur.position_q16() == start and cur.step_q16 == 0
    assert cur.kappa_q32() == segs[-1].kappa_q32_at(segs[-1].length_u)   # held at the end
    assert cur.advance(10) == 0 and cur.position_q16() == start


# ---- the C core, bit for bit ------------------------------------------------------------------------
DRIVER_C = r"""
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "sched.h"
#ifdef WITH_BUILTIN
#include "schedule.h"
static uint8_t read_builtin(uint16_t offset) { return CORE_READ_U8(&schedule_image[offset]); }
#endif

static uint8_t image[65536];
static uint8_t read_image(uint16_t offset) { return image[offset]; }

int main(int argc, char **argv)
{
    sched_t s;
    sched_status_t st;
    char cmd[16];
    unsigned long ds;
    if (argc < 2)
        return 2;
#ifdef WITH_BUILTIN
    if (strcmp(argv[1], "builtin") == 0) {
        st = sched_open(&s, read_builtin, SCHEDULE_IMAGE_BYTES);
    } else
#endif
    {
        FILE *f = fopen(argv[1], "rb");
        size_t n;
        if (!f)
            return 2;
        n = fread(image, 1, sizeof image, f);
        fclose(f);
        st = sched_open(&s, read_image, (uint16_t)n);
    }
    printf("status %d\n", (int)st);
    if (st != SCHED_OK)
        return 0;
    while (scanf("%15s", cmd) == 1) {
        if (strcmp(cmd, "replay") == 0) {
            for (;;) {
                uint32_t step = sched_step_q16(&s);
                sched_t lead = s;
                uint8_t on;
                sched_advance(&lead, step >> 1);
                on = sched_advance(&s, step);
                printf("%ld %lu %lu\n", (long)sched_kappa_q32(&lead), (unsigned long)step,
                       (unsigned long)sched_position_q16(&s));
                if (!on)
                    break;
            }
        } else if (strcmp(cmd, "a") == 0 && scanf("%lu", &ds) == 1) {
            unsigned on = sched_advance(&s, (uint32_t)ds);
            printf("%u %ld %lu %lu\n", on, (long)sched_kappa_q32(&s), (unsigned long)sched_step_q16(&s),
                   (unsigned long)sched_position_q16(&s));
        } else if (strcmp(cmd, "l") == 0 && scanf("%lu", &ds) == 1) {
            sched_t lead = s;
            unsigned on = sched_advance(&lead, (uint32_t)ds);
            printf("%u %ld\n", on, (long)sched_kappa_q32(&lead));
        } else if (strcmp(cmd, "r") == 0) {
            sched_rewind(&s);
            printf("r %lu\n", (unsigned long)sched_length_q16(&s));
        }
    }
    return 0;
}
"""


def _python_commands(image: bytes, commands: list[str]) -> list[str]:
    """What the driver prints, computed by the Python twin."""
    status = S.check_image(image)
    out = [f"status {status}"]
    if status != S.STATUS_OK:
        return out
    cur = S.Cursor(image)
    for c in commands:
        if c == "r":
            cur.rewind()
            out.append(f"r {cur.length_q16}")
        elif c.startswith("a "):
            on = cur.advance(int(c[2:]))
            out.append(f"{on} {cur.kappa_q32()} {cur.step_q16} {cur.position_q16()}")
        elif c.startswith("l "):
            lead = cur.copy()
            on = lead.advance(int(c[2:]))
            out.append(f"{on} {lead.kappa_q32()}")
    return out


@pytest.fixture(scope="module")
def c_driver(tmp_path_factory, spiral_schedules):
    """The host driver over core/sched.c and the spiral's generated schedule.c (strict flags)."""
    d = tmp_path_factory.mktemp("sched_c")
    write_files(d, S.render_schedule(spiral_schedules["track"], "robots/zheng2013.toml"))
    (d / "driver.c").write_text(DRIVER_C)
    exe = d / "driver"
    subprocess.run(["gcc", *HOST_CFLAGS, "-DWITH_BUILTIN", f"-I{CORE}", f"-I{d}", str(d / "driver.c"),
                    str(CORE / "sched.c"), str(d / "schedule.c"), "-o", str(exe)], check=True,
                   capture_output=True, text=True)
    return exe, d


def _run_driver(exe, image_arg, commands):
    proc = subprocess.run([str(exe), str(image_arg)], input="\n".join(commands) + "\n",
                          capture_output=True, text=True, check=True, timeout=60)
    return proc.stdout.splitlines()


@pytest.mark.parametrize("planner_name", ["track", "clamp"])
def test_c_replay_equals_python_replay_on_the_spiral(c_driver, spiral_schedules, planner_name, tmp_path):
    exe, d = c_driver
    sched = spiral_schedules[planner_name]
    if planner_name == "track":
        image_arg = "builtin"          # the PROGMEM array of the generated schedule.c
        assert (d / "schedule.bin").read_bytes() == sched.image
    else:
        image_arg = tmp_path / "clamp.bin"
        image_arg.write_bytes(sched.image)
    lines = _run_driver(exe, image_arg, ["replay"])
    assert lines[0] == "status 0"
    rep = sched.replay
    want = [f"{k} {st} {p}" for k, st, p in zip(rep.kappa_q32.tolist(), rep.step_q16.tolist(),
                                                np.cumsum(rep.ds_q16).tolist())]
    assert lines[1:] == want
    assert len(want) == rep.ticks > 8000


def test_c_stepping_equals_python_on_random_schedules(c_driver, tmp_path):
    exe, _ = c_driver
    rng = random.Random(2024)
    for trial in range(12):
        segs = _random_segments(rng, rng.randint(1, 30))
        image = S.encode(segs)
        total = sum(s.length_q16 for s in segs)
        commands = []
        for _ in range(400):
            r = rng.random()
            if r < 0.6:
                commands.append(f"a {rng.randint(0, 1 << 20)}")          # a tick or so
            elif r < 0.75:
                commands.append(f"a {rng.randint(0, total // 4)}")       # across segments
            elif r < 0.95:
                commands.append(f"l {rng.randint(0, 1 << 18)}")          # a lead cursor
            else:
                commands.append("r")
        commands.append(f"a {2**32 - 1}")                                 # past the end
        commands.append(f"a {1}")
        f = tmp_path / f"r{trial}.bin"
        f.write_bytes(image)
        assert _run_driver(exe, f, commands) == _python_commands(image, commands)


def test_c_open_status_equals_python_on_corrupt_images(c_driver, spiral_schedules, tmp_path):
    exe, _ = c_driver
    image = spiral_schedules["clamp"].image
    rng = random.Random(5)
    cases = [image[:-1], image + b"\0", image[:11], b"", b"OS" + image[2:3], b"XS" + image[2:],
             image[:2] + b"\x02" + image[3:], image[:3] + b"\x0d" + image[4:],
             image[:4] + struct.pack("<H", 0) + image[6:]]
    for _ in range(20):
        b = bytearray(image)
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        cases.append(bytes(b))
    for n, case in enumerate(cases):
        f = tmp_path / f"c{n}.bin"
        f.write_bytes(case)
        assert _run_driver(exe, f, []) == [f"status {S.check_image(case)}"], n
    assert {S.check_image(c) for c in cases} >= {S.STATUS_SIZE, S.STATUS_VERSION, S.STATUS_CRC}


@pytest.mark.avr
def test_generated_schedule_and_core_build_for_the_atmega128(c_driver, tmp_path):
    _, d = c_driver
    for src in (CORE / "sched.c", d / "schedule.c"):
        subprocess.run(["avr-gcc", *AVR_CFLAGS, f"-I{CORE}", f"-I{d}", "-c", str(src),
                        "-o", str(tmp_path / (src.stem + ".o"))], check=True, capture_output=True, text=True)
    size = subprocess.run(["avr-size", "-A", str(tmp_path / "schedule.o")], check=True,
                          capture_output=True, text=True).stdout
    # the image lives in flash (.progmem.data), not in RAM (.data)
    assert "progmem" in size and not any(line.startswith(".data ") and int(line.split()[1]) > 0
                                         for line in size.splitlines())


def test_the_generated_version_guard_fires(c_driver, tmp_path):
    _, d = c_driver
    stale = (d / "schedule.h").read_text().replace(
        f"#define SCHEDULE_FORMAT_VERSION {S.FORMAT_VERSION}", f"#define SCHEDULE_FORMAT_VERSION {S.FORMAT_VERSION + 1}")
    (tmp_path / "schedule.h").write_text(stale)
    (tmp_path / "schedule.c").write_text((d / "schedule.c").read_text())
    proc = subprocess.run(["gcc", *HOST_CFLAGS, f"-I{CORE}", f"-I{tmp_path}", "-c", str(tmp_path / "schedule.c"),
                           "-o", str(tmp_path / "s.o")], capture_output=True, text=True)
    assert proc.returncode != 0 and "Regenerate" in proc.stderr


# ---- the pipeline's figures ---------------------------------------------------------------------------
def test_circle_is_one_curvature_exact_to_the_lsb(robot):
    # the clamp planner keeps a feasible circle's curvature as it is
    path = paths.circle(500)
    sched = S.schedule_for(robot, path, "clamp")
    want = round(2**32 / 500)
    assert {seg.kappa0_q32 for seg in sched.segments} == {want} and {seg.slope for seg in sched.segments} == {0}
    assert abs(want / 2**32 - 1 / 500) <= 2**-33
    # without speed ramps (an accel the ramps are a single level for) it is one segment
    quick = parse(DEFAULT_ROBOT.read_text().replace("accel_mm_s2 = 200.0", "accel_mm_s2 = 100000.0"), "quick.toml")
    one = S.schedule_for(quick, path, "clamp")
    assert len(one.segments) == 1 and one.segments[0].coarse
    assert one.segments[0].kappa0_q32 == want and one.length_mm == pytest.approx(path.length_mm, abs=S.GRID_MM)


def test_spiral_replay_within_tolerance_with_either_planner(spiral_schedules):
    for sched in spiral_schedules.values():
        r = sched.report()
        assert r["max_deviation_mm"] <= sched.tolerance_mm
        assert 0 < r["rms_deviation_mm"] <= r["max_deviation_mm"]
        assert r["length_mm"] == pytest.approx(sched.plan.length_mm, abs=S.GRID_MM)


def test_track_rejoins_the_spiral_and_clamp_does_not(spiral_schedules):
    track, clamp = spiral_schedules["track"].plan, spiral_schedules["clamp"].plan
    (st,) = track.stretches
    assert st.kind == "curvature" and st.start_mm == 0.0 and 1300 < st.length_mm < 1450
    (rj,) = track.rejoins
    # back within 1 mm for good, within a bounded length after the infeasible start
    assert rj.at_mm is not None and rj.after_mm < 1000
    i = int(np.searchsorted(track.s_mm, rj.at_mm))
    assert np.max(track.distance_to_ideal_mm[i:]) < planner.REJOIN_MM
    assert np.max(track.distance_to_ideal_mm[-len(track.s_mm) // 2:]) < 0.1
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


def test_speed_profile_ramps_and_desaturation(robot):
    sched = S.schedule_for(robot, paths.line(2000))
    level = robot.drive.accel_mm_s2 * S.RAMP_LEVEL_TICKS / S.TICK_HZ
    speeds = [seg.step_q12 / 4096 * S.TICK_HZ for seg in sched.segments]
    assert max(speeds) == pytest.approx(robot.drive.max_speed_mm_s, abs=0.01)
    assert speeds[0] <= level + 0.01 and speeds[-1] <= level + 0.01
    assert all(abs(a - b) <= level + 0.01 for a, b in zip(speeds, speeds[1:]))
    # each ramp level lasts RAMP_LEVEL_TICKS ticks (to a node of the 1 mm grid)
    for seg, v in zip(sched.segments[:4], speeds[:4]):
        assert seg.length_mm == pytest.approx(v * S.RAMP_LEVEL_TICKS / S.TICK_HZ, abs=1.0)
    # a wheel limit below what the outer wheel needs on a tight circle slows the chassis
    slow = parse(DEFAULT_ROBOT.read_text().replace("max_wheel_speed_mm_s = 200.0", "max_wheel_speed_mm_s = 130.0"), "slow.toml")
    tight = S.schedule_for(slow, paths.circle(-400), "clamp")
    ratio = float(np.max(kinematics.inverse(slow.geometry, [-1 / 400]).speed_ratio))
    top = max(seg.step_q12 for seg in tight.segments) / 4096 * S.TICK_HZ
    assert top * ratio <= 130.0 + 0.02 and top == pytest.approx(130.0 / ratio, abs=0.02)


def test_half_lsb_curvature_bias_costs_far_below_a_millimetre(spiral_schedules):
    sched = spiral_schedules["clamp"]
    base = sched.replay
    biased = S.replay(sched.image, sched.path.pose0, kappa_bias_q32=0.5)
    shift = np.hypot(biased.x_mm - base.x_mm, biased.y_mm - base.y_mm)
    assert sched.length_mm > 20000 and np.max(shift) < 0.05


def test_mid_tick_curvature_is_what_keeps_the_replay_on_the_path(spiral_schedules):
    sched = spiral_schedules["clamp"]
    start = S.replay(sched.image, sched.path.pose0, lead="start")
    dev = S.replay_deviation_mm(start, sched.plan)
    # reading kappa at the tick's start lags half a tick: millimetres on the spiral
    assert np.max(dev) > 10 * sched.report()["max_deviation_mm"]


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
    sched = S.schedule_for(robot, _smooth_curve(seed), planner_name, tolerance_mm=tolerance)
    assert sched.report()["max_deviation_mm"] <= tolerance
    assert S.decode(sched.image) == list(sched.segments)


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
    assert "Archimedean spiral" in h and sched.robot.sha256 in h


# ---- the command --------------------------------------------------------------------------------------
CONTRACT = {"planner": str, "segments": int, "bytes": int, "length_mm": float, "duration_s": float,
            "max_deviation_mm": float, "rms_deviation_mm": float, "infeasible_mm": float, "departure_mm": float}


def test_done_when_spiral_json_with_either_planner():
    reports = {}
    for name in ("track", "clamp"):
        proc = run_omnigen("schedule", "--spiral", "--turns", "5", "--planner", name, "--json", check=True)
        r = json.loads(proc.stdout)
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
    assert S.check_image((out / "schedule.bin").read_bytes()) == S.STATUS_OK
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    assert width >= 600 and height >= 800
