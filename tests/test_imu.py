"""The TWI master and the gyro (firmware/twi.c, firmware/imu.c, built with [imu]) against the
harness's MPU-6050 (harness/mpu6050.c, `--imu`), in simavr.

The firmware reports its gyro state on the version line (` imu=WHO,FLAGS,GZ,OK,FAILED,RESETS`); the
harness's `imu` trace events are the register writes the part received. The build without
[imu] is the default one (its hex is byte-identical to a build without these files: see
docs/sensors.md), so the rest of the suite covers it.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from conftest import DEFAULT_ROBOT, REPO, part_robots

from omnigen.gen import generate
from omnigen.model import robot as robot_mod
from omnigen.run import harness
from omnigen.run import toolchain as build

pytestmark = pytest.mark.simavr

F_CPU = 16_000_000
FS_SEL = 1                      # the firmware's default full scale: ±500 °/s
LSB_PER_DPS = 65.5              # MPU-6050 register map, FS_SEL 1
IMU_READY, IMU_FAULT = 1, 2
TWI_VECTOR = 33                  # the ATmega128's TWI interrupt vector
def raw_lsb(rate_dps: float) -> int:
    """The harness part's register value: rounded half away from zero (C's round), saturated."""
    v = math.copysign(math.floor(abs(rate_dps) * LSB_PER_DPS + 0.5), rate_dps)
    return int(max(-32768, min(32767, v)))


# the last three fields (bias known, bias in LSB/256, heading) are tests/test_imu_gyro.py's
VERSION_IMU = re.compile(r" imu=([0-9A-F]{2}),([0-9A-F]{2}),(-?\d+),(\d+),(\d+),(\d+),[01],-?\d+,-?\d+$")


# A gyro at imu.h's defaults (the part's ±500 °/s, 100 Hz, address 0x68, z up): a robot file
# without [imu] gains this table, so its config.h states the gyro and the heading hold's
# constants for it as the generator computes them.
IMU_TABLE = """
[imu]
address = 0x68
sample_rate_hz = 100
full_scale_deg_s = 500
yaw_axis = "z"
yaw_sign = 1
"""


def imu_robot(robot_path: Path = DEFAULT_ROBOT):
    """The robot of `robot_path` with a gyro: its own [imu], else IMU_TABLE's."""
    robot = robot_mod.load(robot_path)
    if robot.imu is not None:
        return robot
    return robot_mod.parse(robot_path.read_text(encoding="utf-8") + IMU_TABLE, str(robot_path))


def build_imu(out: Path, robot_path: Path) -> Path:
    """The firmware of imu_robot(robot_path), as `omnigen generate` and `make firmware` build it."""
    robot = imu_robot(robot_path)
    generate.write_generated(generate.generated_files(robot, robot_path.name, None), out / "gen",
                             generate.inputs_record(robot, robot_path.name))
    return build.compile_firmware(out / "gen", out)


@pytest.fixture(scope="module")
def fw_imu(tmp_path_factory):
    """The default robot (ATmega128) with IMU_TABLE's gyro."""
    return build_imu(tmp_path_factory.mktemp("fw_imu"), DEFAULT_ROBOT)


def run(elf: Path, tmp_path: Path, time_s: float, *imu_args: str, version_at=(), uart=()):
    """The trace of a run, its version lines' imu fields and the PD7 tick widths (cycles).
    uart: [(t_s, line)] besides the `version` lines at version_at."""
    script = tmp_path / "u.txt"
    lines = sorted([(t, "version") for t in version_at] + list(uart))
    script.write_text("".join(f"{t!r}\t{line}\\n\n" for t, line in lines))
    trace = tmp_path / "t.jsonl"
    proc = subprocess.run([str(harness.harness_binary(REPO / "build")), "--elf", str(elf), *harness.part_args(elf),
                           "--time-s", repr(time_s), "--trace", str(trace), "--probe", "PD7",
                           "--uart-script", str(script), *imu_args], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    events = [json.loads(line) for line in trace.read_text().splitlines()]
    assert events[-1]["ev"] == "end" and events[-1]["state"] in ("running", "sleeping"), events[-1]
    assert not [e for e in events if e["ev"] == "reset"]
    versions = []
    for e in events:
        if e["ev"] == "uart_tx" and e["line"].startswith("version "):
            m = VERSION_IMU.search(e["line"])
            assert m, e["line"]
            who, fl, gz, ok, failed, resets = m.groups()
            versions.append((e["t"] / F_CPU, int(who, 16), int(fl, 16), int(gz), int(ok), int(failed), int(resets)))
    rise = [e["t"] for e in events if e["ev"] == "probe" and e["level"] == 1]
    fall = [e["t"] for e in events if e["ev"] == "probe" and e["level"] == 0]
    n = min(len(rise), len(fall))
    ticks = np.array(fall[:n]) - np.array(rise[:n])
    return events, versions, np.array(rise[:n]), ticks


def test_reads_who_am_i_and_the_gyro_rate_the_harness_sets(fw_imu, tmp_path):
    rate_dps = -37.25
    events, versions, _, ticks = run(fw_imu, tmp_path, 0.5, "--imu", "0x68", "--gyro-dps", f"1.5,2.5,{rate_dps}",
                                     version_at=(0.45,))
    # the configuration reached the part, in the firmware's order: awake, DLPF, rate, full scale
    writes = [(e["reg"], e["value"]) for e in events if e["ev"] == "imu"]
    assert writes[:4] == [(0x6B, 0x01), (0x1A, 0x03), (0x19, 9), (0x1B, FS_SEL << 3)]
    (_, who, fl, gz, ok, failed, resets), = versions
    assert who == 0x68 and fl == IMU_READY and failed == 0 and resets == 0
    assert gz == raw_lsb(rate_dps) == -2440        # Z, not X or Y
    assert ok >= 15                                # one read a tick from the ~3rd tick on
    print(f"\ntick cycles with the IMU on: median {int(np.median(ticks))}, max {int(ticks.max())}")


@pytest.mark.parametrize("rate_dps", [0.0, 499.9, -500.0, 0.01, -3.0, 600.0])
def test_the_rate_in_full_scale_and_sign(fw_imu, tmp_path, rate_dps):
    _, versions, _, _ = run(fw_imu, tmp_path, 0.3, "--imu", "0x68", "--gyro-dps", repr(rate_dps), version_at=(0.25,))
    (_, who, fl, gz, _, _, _), = versions
    assert (who, fl) == (0x68, IMU_READY)
    assert gz == raw_lsb(rate_dps)


@pytest.mark.parametrize("fault", [(), ("--imu", "0x69"), ("--imu-stuck",)],
                         ids=["absent", "other-address", "stuck-bus"])
def test_a_missing_or_stuck_device_sets_the_fault_and_the_tick_keeps_its_rate(fw_imu, tmp_path, fault):
    _, versions, rise, ticks = run(fw_imu, tmp_path, 1.5, *fault, version_at=(0.5, 1.4))
    for _, who, fl, gz, ok, failed, resets in versions:
        assert fl & IMU_FAULT and not fl & IMU_READY and ok == 0 and gz == 0
        assert failed >= 1
        # a NACK ends a transaction at once; only a stuck bus waits for the timeout and a reset
        assert (resets >= 1) == (fault == ("--imu-stuck",))
    assert versions[1][5] > versions[0][5]          # retried (every second) and failed again
    assert versions[1][6] >= versions[0][6]
    # every tick after the first (boot's) ran 20 ms after the last, and none took long
    period = np.diff(rise[1:]) / F_CPU
    assert len(rise) >= 70 and np.all(np.abs(period - 0.02) < 1e-4), (period.min(), period.max())
    assert ticks.max() <= 10_000


def test_tick_cycles_with_the_imu_on(fw_imu, tmp_path):
    """The tick, timed by the PD7 probe as tests/test_firmware.py times it, idle, driving and
    running the spiral, with a gyro read taken and the next asked for every tick: within the
    1,000-cycle budget. The TWI interrupts run after the tick (imu_start) and are counted apart."""
    uart = [(0.1, "drive 500 100"), (0.8, "run"), (5.9, "version")]
    events, versions, rise, ticks = run(fw_imu, tmp_path, 6.0, "--imu", "0x68", "--gyro-dps", "10",
                                        "--isr-trace", uart=uart)
    s = rise / F_CPU
    # the interrupts taken inside a tick's window are taken out of it, as the bench does
    isrs = [(e["t"], e["end"] - e["t"], e["v"]) for e in events if e["ev"] == "isr"]
    inside = [[(t, d, v) for t, d, v in isrs if r <= t < r + w] for r, w in zip(rise, ticks)]
    ticks = np.array([w - sum(d for _, d, _ in i) for w, i in zip(ticks, inside)])
    idle, drive, spiral = ticks[(s > 0.02) & (s < 0.1)], ticks[(s > 0.7) & (s < 0.8)], ticks[s > 0.9]
    twi = [d for _, d, v in isrs if v == TWI_VECTOR]
    twi_in_tick = sum(1 for i in inside for _, _, v in i if v == TWI_VECTOR)
    print(f"\nimu tick cycles: idle median {int(np.median(idle))}, drive {int(np.median(drive))}, "
          f"run median {int(np.median(spiral))} max {int(spiral.max())}; "
          f"TWI interrupt {min(twi)}..{max(twi)} cycles, {len(twi)} of them, {twi_in_tick} inside a tick")
    assert len(idle) >= 3 and len(drive) >= 4 and len(spiral) >= 200
    assert versions[-1][2] == IMU_READY and versions[-1][4] >= 280     # read every tick meanwhile
    assert ticks[s > 0.02].max() <= 1000
    assert twi and max(twi) <= 250 and twi_in_tick == 0     # the bus works between ticks


def test_the_retries_of_a_missing_gyro_keep_the_tick_in_budget(fw_imu, tmp_path):
    """No device answers: the bring-up is retried every second, during a run's ticks too, and
    the tick stays within its 1,000 cycles (the retry's transactions are set up after it)."""
    events, versions, rise, ticks = run(fw_imu, tmp_path, 2.6, "--isr-trace", uart=[(0.1, "run")],
                                        version_at=(2.5,))
    isrs = [(e["t"], e["end"] - e["t"]) for e in events if e["ev"] == "isr"]
    ticks = np.array([w - sum(d for t, d in isrs if r <= t < r + w) for r, w in zip(rise, ticks)])
    (_, _, fl, _, _, failed, _), = versions
    assert fl & IMU_FAULT and failed >= 2                  # retried during the run, and failed again
    s = rise / F_CPU
    print(f"\nticks with a missing gyro, running: max {int(ticks[s > 0.02].max())} cycles")
    assert ticks[s > 0.02].max() <= 1000


@pytest.mark.parametrize("args, fragment", [
    (("--imu", "0x80"), "bad value '0x80' for --imu"),
    (("--imu", "sixty"), "bad value 'sixty' for --imu"),
    (("--gyro-dps", "1,2"), "bad value '1,2' for --gyro-dps"),
    (("--gyro-dps", "nan"), "bad value 'nan' for --gyro-dps"),
    (("--gyro-dps", "1,2,3,4"), "bad value '1,2,3,4' for --gyro-dps"),
])
def test_bad_imu_options_are_one_error_line(fw_imu, args, fragment):
    proc = subprocess.run([str(harness.harness_binary(REPO / "build")), "--elf", str(fw_imu), "--time-s", "0.01",
                           *args], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("omnigen-sim: error: ") and fragment in lines[0], proc.stderr


def _imu_fields(lines):
    return [tuple(VERSION_IMU.search(l).groups()) for l in lines if l.startswith("version ")]


def test_the_control_channel_changes_the_rate_mid_run(fw_imu):
    """`gyro Z` / `gyro X Y Z` set the rate from that cycle on; the firmware's next reads see it."""
    with harness.Control(fw_imu, args=["--imu", "0x68"]) as c:
        c.run_for(0.2)
        assert c.command("gyro 20")["cycle"] == c.cycle
        c.run_for(0.1)
        c.uart(b"version\n")
        c.run_for(0.1)
        c.command("gyro 5 6 -250.5")
        c.run_for(0.1)
        c.uart(b"version\n")
        c.run_for(0.1)
        fields = _imu_fields(c.lines())
        rates = [e["dps"] for e in c.events() if e["ev"] == "gyro"]
    assert [(w, f, int(gz)) for w, f, gz, _, _, _ in fields] == [("68", "01", 1310), ("68", "01", raw_lsb(-250.5))]
    assert rates == [[0, 0, 20], [5, 6, -250.5]]


@pytest.mark.parametrize("line, fragment", [
    ("gyro", "expected 'gyro Z' or 'gyro X Y Z'"),
    ("gyro 1 2", "expected 'gyro Z' or 'gyro X Y Z'"),
    ("gyro fast", "expected 'gyro Z' or 'gyro X Y Z'"),
    ("gyro inf", "expected 'gyro Z' or 'gyro X Y Z'"),
])
def test_bad_gyro_commands_are_refused(fw_imu, line, fragment):
    with harness.Control(fw_imu, args=["--imu", "0x68"]) as c:
        reply = json.loads(c.raw(line))
        assert reply["ok"] is False and fragment in reply["error"]
    with harness.Control(fw_imu) as c:            # no part on the bus: nothing to set
        reply = json.loads(c.raw("gyro 1"))
        assert reply["ok"] is False and "--imu ADDR" in reply["error"]


def test_every_part_reads_the_gyro(tmp_path_factory, tmp_path):
    """The same driver on the other MCU parts (their TWI registers have the same names)."""
    for name, robot_path in part_robots().items():
        if robot_path == DEFAULT_ROBOT:
            continue                                # the tests above
        elf = build_imu(tmp_path_factory.mktemp(f"fw_imu_{name}"), robot_path)
        _, versions, _, ticks = run(elf, tmp_path, 0.3, "--imu", "0x68", "--gyro-dps", "-3", version_at=(0.25,))
        (_, who, fl, gz, _, failed, _), = versions
        assert (who, fl, gz, failed) == (0x68, IMU_READY, raw_lsb(-3), 0), name   # -196.5 -> -197


@example(rate_dps=-196.5 / LSB_PER_DPS)            # a half LSB: away from zero, as C rounds
@example(rate_dps=32767.5 / LSB_PER_DPS)           # just past full scale: saturated
@example(rate_dps=-1e9)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rate_dps=st.floats(min_value=-1e9, max_value=1e9, allow_nan=False))
def test_any_rate_reads_back_as_the_part_reports_it(fw_imu, rate_dps):
    """Whatever rate the harness is given, the firmware's next reads hold the part's register
    value: rounded, saturated, big-endian two's complement through the driver."""
    with harness.Control(fw_imu, args=["--imu", "0x68"]) as c:
        c.run_for(0.1)
        c.command(f"gyro {rate_dps!r}")
        c.run_for(0.05)
        c.uart(b"version\n")
        c.run_for(0.06)
        (who, fl, gz, _, failed, _), = _imu_fields(c.lines())
    assert (who, fl, failed) == ("68", "01", "0") and int(gz) == raw_lsb(rate_dps)


def _sim_exit(elf, *args):
    proc = subprocess.run([str(harness.harness_binary(REPO / "build")), "--elf", str(elf), "--time-s", "0.001",
                           "--trace", "/dev/null", *args], capture_output=True, text=True, timeout=30)
    return proc.returncode, proc.stderr


C_INTEGER = re.compile(r"[+-]?(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)")   # strtol's base 0


@example(text="\r")                              # found: a control character split the error line
@example(text="\n")
@example(text=" 0x68")                           # strtol would skip the space: refused
@example(text="010")                             # C octal: 8, taken
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.one_of(st.text(max_size=8), st.integers(-300, 300).map(hex), st.integers(-300, 300).map(str)))
def test_any_imu_address_is_taken_or_refused_in_one_line(fw_imu, text):
    """--imu takes a 7-bit address outside the reserved ones (0x08..0x77) written as a C integer
    (decimal, 0x hex, 0 octal) and refuses anything else in one line, exit 2."""
    if "\x00" in text:
        return                                    # cannot be an argv word
    value = int(text, 16) if re.fullmatch(r"[+-]?0[xX][0-9a-fA-F]+", text) else \
        int(text, 8) if re.fullmatch(r"[+-]?0[0-7]*", text) else int(text) if C_INTEGER.fullmatch(text) else None
    code, err = _sim_exit(fw_imu, "--imu", text)
    if value is not None and 0x08 <= value <= 0x77:
        assert code == 0, (text, err)
    else:
        assert code == 2 and err.count("\n") == 1 and err.startswith("omnigen-sim: error: bad value"), (text, err)
        assert "for --imu" in err


def test_reset_and_power_cut_with_the_imu(fw_imu):
    """A reset or a power cut restarts the firmware's bring-up (the part is configured again, a
    transfer the reset cut short leaves nothing behind in the model) and the reads resume."""
    with harness.Control(fw_imu, args=["--imu", "0x68", "--gyro-dps", "4"]) as c:
        for how in ("reset", "power"):
            c.run_for(0.2)
            getattr(c, how)()
            c.run_for(0.2)
            c.uart(b"version\n")
            c.run_for(0.06)
        fields = _imu_fields(c.lines())
        events = c.events()
    writes = [(e["reg"], e["value"]) for e in events if e["ev"] == "imu"]
    assert writes.count((0x6B, 0x01)) == 3             # woken at boot, after the reset, after the cut
    assert [(w, f, int(gz), int(failed)) for w, f, gz, _, failed, _ in fields] == [("68", "01", raw_lsb(4), 0)] * 2


@pytest.mark.parametrize("edits", [(), (('yaw_axis = "z"', 'yaw_axis = "x"'), ("address = 0x68", "address = 0x69"),
                                          ("full_scale_deg_s = 250", "full_scale_deg_s = 1000"),
                                          ("sample_rate_hz = 200", "sample_rate_hz = 50"),
                                          ("yaw_sign = 1", "yaw_sign = -1"))],
                         ids=["as_shipped", "x_axis_0x69_1000dps_50hz"])
def test_a_robot_file_with_imu_builds_the_gyro_as_its_table_says(tmp_path_factory, tmp_path, edits):
    """No -DOMNIGEN_IMU: the generated config.h turns the driver on from [imu] (address, full
    scale, sample rate, yaw axis), and the firmware reads the axis the file names."""
    text = (REPO / "robots" / "zheng2013_sensors.toml").read_text()
    for old, new in edits:
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "zheng2013_sensors.toml"
    path.write_text(text)
    robot = robot_mod.load(path)
    imu = robot.imu
    out = tmp_path_factory.mktemp("fw_sensors")
    generate.write_generated(generate.generated_files(robot, path.name, None), out / "gen",
                             generate.inputs_record(robot, path.name))
    elf = build.compile_firmware(out / "gen", out)
    assert "imu_tick" in build.linked_symbols(elf)
    assert f"#define IMU_YAW_SIGN {imu.yaw_sign} /* imu.yaw_sign" in (out / "gen" / "config.h").read_text()
    rates = {"x": 1.5, "y": 2.5, "z": -3.0}
    events, versions, _, _ = run(elf, tmp_path, 0.4, "--imu", f"0x{imu.address:02x}", "--gyro-dps",
                                 ",".join(str(rates[a]) for a in "xyz"), version_at=(0.35,))
    writes = [(e["reg"], e["value"]) for e in events if e["ev"] == "imu"]
    assert writes[:4] == [(0x6B, 0x01), (0x1A, 0x03), (0x19, imu.smplrt_div), (0x1B, imu.fs_sel << 3)]
    (_, who, fl, gz, _, failed, _), = versions
    lsb = imu.lsb_per_deg_s
    want = int(math.copysign(math.floor(abs(rates[imu.yaw_axis]) * lsb + 0.5), rates[imu.yaw_axis]))
    assert (who, fl, gz, failed) == (0x68, IMU_READY, want, 0)
