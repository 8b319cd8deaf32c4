"""The wheel encoders (firmware/encoders.c, built when the robot file has [encoders]) against
quadrature edges the harness drives (`--pin-script`), in simavr.

The firmware reports its counts on the version line (` enc=LEFT,RIGHT`). The expected count of a
quadrature walk is computed from the position alone, not from the handler's rule: at x2 decoding
a count is taken on each edge of A, and A changes on every other step of the Gray sequence
00 -> A=1 -> AB=11 -> B=1 -> 00, so a walk that ends p steps forward of its start reads ceil(p/2).
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from conftest import REPO

from omnigen.gen import board, generate
from omnigen.model import robot as robot_mod
from omnigen.run import harness
from omnigen.run import toolchain as build

pytestmark = pytest.mark.simavr

F_CPU = 16_000_000
SENSORS_ROBOT = REPO / "robots" / "zheng2013_sensors.toml"
PINS = {"left": ("PE5", "PC4"), "right": ("PE6", "PC5")}   # (A, B) in SENSORS_ROBOT
INT_VECTOR = {"left": 6, "right": 7}                       # INT5, INT6 on the ATmega128
GRAY = [(0, 0), (1, 0), (1, 1), (0, 1)]                    # (A, B), forward: A leads B
VERSION_ENC = re.compile(r" enc=(-?\d+),(-?\d+)(?: |$)")   # before the gyro's imu= field


def expected_counts(p: int) -> int:
    return -((-p) // 2)


def build_robot(out: Path, text: str) -> Path:
    path = out / "r.toml"
    path.write_text(text)
    robot = robot_mod.load(path)
    generate.write_generated(generate.generated_files(robot, path.name, None), out / "gen",
                             generate.inputs_record(robot, path.name))
    return build.compile_firmware(out / "gen", out)


@pytest.fixture(scope="module")
def fw_enc(tmp_path_factory):
    return build_robot(tmp_path_factory.mktemp("fw_enc"), SENSORS_ROBOT.read_text())


@pytest.fixture(scope="module")
def fw_enc_reversed(tmp_path_factory):
    text = SENSORS_ROBOT.read_text().replace("counts_per_rev = 1410",
                                             "counts_per_rev = 1410\nleft_reversed = true\nright_reversed = true")
    assert "left_reversed = true" in text
    return build_robot(tmp_path_factory.mktemp("fw_enc_rev"), text)


def walk_lines(side: str, steps: list[int], t0_s: float, dt_s: float, pins=PINS) -> list[tuple[float, str, int]]:
    """Pin-script lines for a walk of +1/-1 quadrature steps on `side`, one every dt_s from t0_s."""
    a_pin, b_pin = pins[side]
    pos, out = 0, []
    for i, step in enumerate(steps):
        old, pos = GRAY[pos % 4], pos + step
        new = GRAY[pos % 4]
        pin, level = (a_pin, new[0]) if new[0] != old[0] else (b_pin, new[1])
        out.append((t0_s + i * dt_s, pin, level))
    return out


def run(elf: Path, tmp_path: Path, time_s: float, pin_lines, version_at, *extra: str, uart=()):
    """The trace's events and the version lines' counts; uart: [(t_s, line)] besides the versions."""
    script = tmp_path / "u.txt"
    lines = sorted([(t, "version") for t in version_at] + list(uart))
    script.write_text("".join(f"{t!r}\t{line}\\n\n" for t, line in lines))
    pins = tmp_path / "pins.txt"
    pins.write_text("".join(f"{t!r} {pin} {level}\n" for t, pin, level in pin_lines))
    trace = tmp_path / "t.jsonl"
    proc = subprocess.run([str(harness.harness_binary(REPO / "build")), "--elf", str(elf), *harness.part_args(elf),
                           "--time-s", repr(time_s), "--trace", str(trace), "--probe", "PD7",
                           "--uart-script", str(script), "--pin-script", str(pins), *extra],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    events = [json.loads(line) for line in trace.read_text().splitlines()]
    assert events[-1]["ev"] == "end" and events[-1]["state"] in ("running", "sleeping"), events[-1]
    assert not [e for e in events if e["ev"] == "reset"]
    counts = []
    for e in events:
        if e["ev"] == "uart_tx" and e["line"].startswith("version "):
            m = VERSION_ENC.search(e["line"])
            assert m, e["line"]
            counts.append((int(m[1]), int(m[2])))
    return events, counts


def test_config_h_names_the_pins_and_ints_only_with_encoders():
    robot = robot_mod.load(SENSORS_ROBOT)
    cfg = board.render_board(robot, SENSORS_ROBOT.name)["config.h"]
    for line in ("#define OMNIGEN_ENCODERS 1", "#define ENC_LEFT_INT 5 ", "#define ENC_LEFT_A_PIN PINE",
                 "#define ENC_LEFT_B_PIN PINC ", "#define ENC_LEFT_B_BIT 4", "#define ENC_RIGHT_INT 6 ",
                 "#define ENC_RIGHT_A_BIT 6", "#define ENC_RIGHT_B_BIT 5", "#define ENC_RIGHT_REVERSED 0 "):
        assert line in cfg, line
    plain = board.render_board(robot_mod.load(REPO / "robots" / "zheng2013.toml"), "zheng2013.toml")
    assert "ENC_" not in plain["config.h"] + plain["board.h"]


def test_forward_then_back_on_each_side(fw_enc, tmp_path):
    """40 cycles (160 steps) forward then 25 steps back on the left, 10 back then 7 forward on the
    right, the sides' edges interleaved; counted in the pause between and after."""
    def legs(side, first, second, t1_s, dt_s):
        lines = walk_lines(side, first + second, 0.0, 1.0)   # the edges, then re-timed per leg
        times = [t1_s + i * dt_s for i in range(len(first))] + [0.35 + t1_s - 0.1 + i * dt_s
                                                                 for i in range(len(second))]
        return [(t, pin, level) for t, (_, pin, level) in zip(times, lines)]
    lines = legs("left", [1] * 160, [-1] * 25, 0.1, 0.001) + legs("right", [-1] * 10, [1] * 7, 0.1005, 0.013)
    _, counts = run(fw_enc, tmp_path, 0.7, lines, version_at=(0.05, 0.3, 0.65))
    assert counts == [(0, 0), (expected_counts(160), expected_counts(-10)),
                      (expected_counts(160 - 25), expected_counts(-10 + 7))] == [(0, 0), (80, -5), (68, -1)]


def test_the_reversed_flag_flips_the_sign(fw_enc_reversed, tmp_path):
    lines = walk_lines("left", [1] * 12, 0.1, 0.002) + walk_lines("right", [-1] * 9, 0.1011, 0.002)
    _, counts = run(fw_enc_reversed, tmp_path, 0.3, lines, version_at=(0.25,))
    assert counts == [(-expected_counts(12), -expected_counts(-9))] == [(-6, 4)]


def test_int0_to_int3_count_on_the_atmega2560(tmp_path_factory, tmp_path):
    """The ATmega2560's INT0..3 sense any edge, and the robot model takes them there; the
    firmware's check had refused them (a _Static_assert for the ATmega128's INT4..7): a Mega robot
    with its encoders on D21 (INT0) and D18 (INT3) did not build. It counts as INT4..7 do."""
    text = (REPO / "robots" / "mega2560.toml").read_text() + (
        '\n[encoders]\nleft_a = "D21"\nleft_b = "PC7"\nright_a = "D18"\nright_b = "PC6"\ncounts_per_rev = 1410\n')
    elf = build_robot(tmp_path_factory.mktemp("fw_enc_mega"), text)
    pins = {"left": ("PD0", "PC7"), "right": ("PD3", "PC6")}
    lines = (walk_lines("left", [1] * 12 + [-1] * 3, 0.1, 0.002, pins)
             + walk_lines("right", [-1] * 9, 0.1011, 0.002, pins))
    _, counts = run(elf, tmp_path, 0.3, lines, version_at=(0.05, 0.25))
    assert counts == [(0, 0), (expected_counts(9), expected_counts(-9))] == [(0, 0), (5, -4)]


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(left=st.lists(st.sampled_from([1, -1]), max_size=60), right=st.lists(st.sampled_from([1, -1]), max_size=60),
       dt_us=st.integers(60, 3000))
@example(left=[1, -1] * 20, right=[-1, -1, 1], dt_us=60)    # dithering on one A edge, edges 60 µs apart
def test_any_walk_reads_its_position(fw_enc, tmp_path, left, right, dt_us):
    dt_s = dt_us * 1e-6
    lines = walk_lines("left", left, 0.05, dt_s) + walk_lines("right", right, 0.05 + dt_s / 3, dt_s)
    _, counts = run(fw_enc, tmp_path, 0.3, lines, version_at=(0.25,))
    assert counts == [(expected_counts(sum(left)), expected_counts(sum(right)))]


def test_tick_and_interrupt_cycles_with_edges_every_200_us(fw_enc, tmp_path):
    """Both sides stepping every 200 µs (a wheel at ~1.8 rev/s with 1410 counts a revolution)
    idle, driving and running the built-in schedule: the tick, with the encoder interrupts taken
    inside its window taken out (they are reported apart, as the TWI's are), stays within 1,000
    cycles. The robot's gyro is attached: with it absent, the gyro's retry (every second) lands in
    a schedule tick at 1.06 s and takes it to 1,140 cycles, with or without [encoders]."""
    n = 7000
    lines = walk_lines("left", [1] * n, 0.1, 200e-6) + walk_lines("right", [-1] * n, 0.1001, 200e-6)
    events, counts = run(fw_enc, tmp_path, 1.6, lines, (1.55,), "--isr-trace", "--imu", "0x68",
                         uart=[(0.3, "drive inf 100"), (0.7, "run")])
    assert [e["line"] for e in events if e["ev"] == "uart_tx"][:2] == ["ok", "ok"]
    assert counts == [(expected_counts(n), expected_counts(-n))]
    rise = [e["t"] for e in events if e["ev"] == "probe" and e["level"] == 1]
    fall = [e["t"] for e in events if e["ev"] == "probe" and e["level"] == 0]
    isrs = [(e["t"], e["end"] - e["t"], e["v"]) for e in events if e["ev"] == "isr"]
    enc = [d for _, d, v in isrs if v in INT_VECTOR.values()]
    assert len(enc) == n                       # one interrupt per A edge, both sides
    ticks = np.array([f - r - sum(d for t, d, _ in isrs if r <= t < f) for r, f in zip(rise, fall)])
    s = np.array(rise) / F_CPU
    idle, drive, run_ = ticks[(s > 0.1) & (s < 0.3)], ticks[(s > 0.4) & (s < 0.7)], ticks[s > 0.8]
    print(f"\nencoder interrupt cycles: median {int(np.median(enc))}, max {max(enc)}; tick cycles "
          f"(median/max): idle {int(np.median(idle))}/{idle.max()}, drive {int(np.median(drive))}/{drive.max()}, "
          f"schedule {int(np.median(run_))}/{run_.max()}")
    assert len(idle) >= 5 and len(drive) >= 10 and len(run_) >= 30
    assert max(idle.max(), drive.max(), run_.max()) <= 1000
    assert max(enc) <= 120


@pytest.mark.parametrize("line, fragments", [("0.2 PX9 1", ("bad pin 'PX9'",)), ("0.2 PE5 2", ("bad level '2'",)),
                                             ("-1 PE5 1", ("bad time '-1'",)), ("0.2 PE5", ("expected 't_s pin level'",)),
                                             ("0.2 PC0 1", ("'PC0'", "dir pin")), ("0.2 PA1 0", ("'PA1'", "ir pin"))])
def test_a_bad_pin_script_is_one_error_line(fw_enc, tmp_path, line, fragments):
    bad = tmp_path / "bad.txt"
    bad.write_text(f"0.1 PE5 1\n{line}\n")
    proc = subprocess.run([str(harness.harness_binary(REPO / "build")), "--elf", str(fw_enc),
                           *harness.part_args(fw_enc), "--time-s", "0.1", "--pin-script", str(bad)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "error:" in proc.stderr and "bad.txt:2" in proc.stderr, proc.stderr
    for fragment in fragments:
        assert fragment in proc.stderr, proc.stderr


def test_counts_stay_exact_while_the_firmware_writes_the_b_pins_port(fw_enc, tmp_path):
    """B is on PORTC beside the wheel direction pins: `drive` forward then backward rewrites PORTC
    while B is high or low, and every step still counts (the harness keeps a scripted pin at its
    driven level through PORTx/DDRx writes: docs/harness.md)."""
    left = [1] * 300 + [-1] * 120
    right = [-1] * 200 + [1] * 50
    lines = walk_lines("left", left, 0.02, 0.0013) + walk_lines("right", right, 0.0205, 0.0021)
    events, counts = run(fw_enc, tmp_path, 0.7, lines, (0.65,), uart=[(0.01, "drive inf 60"), (0.3, "drive inf -60")])
    assert [e["line"] for e in events if e["ev"] == "uart_tx"][:2] == ["ok", "ok"]
    levels = {e["level"] for e in events if e["ev"] == "dir"}
    assert levels == {0, 1}, "the direction pins never changed: the run proves nothing"
    assert counts == [(expected_counts(sum(left)), expected_counts(sum(right)))]
