"""`omnigen calibrate gyro` (omnigen/commands/calibrate.py) against the compiled firmware of the
robot with sensors in simavr on a pty, as a person at the bench does it: the harness's MPU-6050
stands in for the gyro and its control channel for the person's hands (`gyro Z`: the robot turned
at Z °/s from then on; tests/test_check_sensors.py does the same for `omnigen check`).

The harness runs at 4 x real time, so the firmware's bias at boot (512 reads, 10.24 s) takes 2.6 s."""
from __future__ import annotations

import re
import subprocess
import sys
import time

import pytest
from conftest import REPO, assert_one_error_line
from tmux import Terminal

from omnigen.link import session as link
from omnigen.model.robot import load
from omnigen.plan import paths, schedule
from omnigen.run import harness, sim
from omnigen.twin import gyro_scale, settings

pytestmark = pytest.mark.simavr

ROBOT_FILE = REPO / "robots" / "zheng2013_sensors.toml"
ROBOT = load(ROBOT_FILE)
SPEC = {sp.setting.key: sp for sp in settings.specs(ROBOT)}["imu.gyro_scale_ppm"]
LSB = ROBOT.imu.lsb_per_deg_s       # 131 at the robot file's ±250 °/s
PACE = 4
REST_DPS = 0.3                      # the gyro's bias: what it reads at rest
VERSION_IMU = re.compile(r" imu=([0-9A-F]{2}),([0-9A-F]{2}),(-?\d+),(\d+),(\d+),(\d+),([01]),(-?\d+),(-?\d+)")


@pytest.fixture(scope="module")
def elf():
    return sim.firmware_for(ROBOT, schedule.schedule_for(ROBOT, paths.line(150.0)), str(ROBOT_FILE))


def bench(elf, tmp_path, *imu: str) -> harness.Control:
    """The robot on a pty, paced, its gyro (default: present, at rest) on the control channel."""
    imu = imu or ("--imu", "0x68", "--gyro-dps", repr(REST_DPS))
    return harness.Control(elf, robot=ROBOT, pty=True, eeprom=tmp_path / "ee.bin", args=[*imu, "--pace", str(PACE)])


def imu_fields(port: str) -> tuple[int, ...]:
    with link.Link(port, ROBOT.mcu.baud) as ln:
        line = next(x for x in ln.request("version").lines if x.startswith("version "))
    who, flags, *rest = VERSION_IMU.search(line).groups()
    return (int(who, 16), int(flags, 16), *map(int, rest))


def wait_bias(port: str) -> tuple[int, ...]:
    end = time.monotonic() + 30
    while (f := imu_fields(port))[6] != 1:
        assert time.monotonic() < end, f
        time.sleep(0.3)
    return f


def omnigen(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "omnigen.cli", *map(str, args)], cwd=REPO, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})


def until(p: subprocess.Popen, text: str, seen: list) -> None:
    """Read the command's output until `text` (a prompt: no newline after it)."""
    buf = ""
    while text not in buf:
        ch = p.stdout.read(1)
        assert ch, f"{text!r} never came: {buf!r}"
        buf += ch
    seen.append(buf)


def turn(c: harness.Control, dps: float, seconds_sim: float) -> float:
    """The hand: the robot turned at `dps` for about `seconds_sim` simulated seconds, then at rest
    again; the angle it turned, from the control channel's cycles (to a tick)."""
    a = c.command(f"gyro {REST_DPS + dps!r}")["cycle"]
    time.sleep(seconds_sim / PACE)
    b = c.command(f"gyro {REST_DPS!r}")["cycle"]
    time.sleep(0.1)
    return dps * (b - a) / c.freq_hz


def test_a_turn_by_hand_sets_the_scale_and_the_firmware_reads_the_heading_with_it(elf, tmp_path):
    """The gyro reads the turn; the person measured 2 % more on the floor (a gyro reading 2 % low):
    the ppm that makes the gyro read the measure is set, stored, and the firmware's heading is the
    twin's scaled heading bit for bit."""
    with bench(elf, tmp_path) as c, \
            Terminal("calibrate", "gyro", "--port", c.pty, "--robot", ROBOT_FILE, "--still-s", "1") as term:
        term.wait_for("at the mark and still? Enter: start", timeout_s=40)
        screen = term.screen(history=True)
        assert f"bias {round(REST_DPS * LSB) / LSB:+.4f} °/s" in screen
        assert "spread 0.0000 °/s (sd)" in screen            # the part model has no noise
        term.line("")
        term.wait_for("back at rest at the mark: Enter")
        true_deg = turn(c, 40.0, 9.0)
        term.line("")
        screen = term.wait_for("the angle it turned, degrees")
        read = float(re.search(r"the gyro read ([+-][\d.]+)°", screen).group(1))
        assert read == pytest.approx(true_deg, abs=40.0 / 50 * 2)      # within a tick at each end
        measured = round(read * 1.02, 1)
        term.line(f"{measured}")
        screen = term.wait_for("? [y/N]")
        want = round(gyro_scale.ppm_for(measured, read, 0))
        assert f"set imu.gyro_scale_ppm = {want}? [y/N]" in screen
        assert want == pytest.approx(20000, abs=60)          # the 0.01° the screen rounds the read to
        term.line("y")
        assert term.exit_status(timeout_s=20) == 0
        screen = term.screen(history=True)
        assert f"imu.gyro_scale_ppm  0 -> {want} ppm" in screen and "stored in the robot's EEPROM" in screen
        with link.Link(c.pty, ROBOT.mcu.baud) as ln:
            assert ln.get_setting(SPEC) == want
        scaled = imu_fields(c.pty)[8]
        ends = {}
        for ppm in (SPEC.hi, SPEC.lo, -1, 0):                 # 0 last: the raw sum
            with link.Link(c.pty, ROBOT.mcu.baud) as ln:
                ln.set_setting(SPEC, ppm)
            ends[ppm] = imu_fields(c.pty)[8]
        raw = ends[0]
    # at rest the heading holds exactly (the bias is the rate's register value): the firmware reads
    # the same sum through the new factor as its twin does, and it reads the measured angle
    assert scaled == gyro_scale.scaled(raw, gyro_scale.scale_q20(want))
    assert all(h == gyro_scale.scaled(raw, gyro_scale.scale_q20(ppm)) for ppm, h in ends.items())
    assert raw / 256 / 50 / LSB == pytest.approx(read, abs=0.005)
    assert scaled / 256 / 50 / LSB == pytest.approx(measured, abs=0.06)


def test_the_script_form_and_what_it_refuses(elf, tmp_path):
    """--angle-deg and --yes for scripts (Enter at the mark and after the turn on stdin); a turn
    the other way, a robot still turning, a robot that moves while at rest: one error line, exit 2,
    nothing set."""
    with bench(elf, tmp_path) as c:
        wait_bias(c.pty)
        base = ("calibrate", "gyro", "--port", c.pty, "--robot", ROBOT_FILE, "--still-s", "0.5")
        # the bias alone
        p = omnigen(*base, "--bias-only")
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
        assert f"bias {round(REST_DPS * LSB) / LSB:+.4f} °/s" in out and "Scale" not in out
        assert "off the bias" not in out
        # the rate at rest is further off the bias than a stop refines it (1 °/s): said, not refused
        c.command(f"gyro {REST_DPS + 1.5!r}")
        p = omnigen(*base, "--bias-only")
        out, err = p.communicate(timeout=60)
        c.command(f"gyro {REST_DPS!r}")
        assert p.returncode == 0, err
        step = (round((REST_DPS + 1.5) * LSB) - round(REST_DPS * LSB)) / LSB      # whole LSB: 197 of 131
        assert f"the rate at rest is {step:+.3f} °/s off the bias: the robot turns slowly" in out
        # a clockwise turn for a counter-clockwise angle: the sign is the other way
        p, seen = omnigen(*base, "--angle-deg", "180", "--yes"), []
        until(p, "Enter: start, q: quit", seen)
        p.stdin.write("\n")
        p.stdin.flush()
        until(p, "back at rest at the mark: Enter", seen)
        turn(c, -30.0, 6.0)
        out, err = p.communicate("\n", timeout=60)
        assert_one_error_line(subprocess.CompletedProcess(p.args, p.returncode, out, err),
                              "the other way", "imu.yaw_sign", "omnigen check")
        # Enter while it still turns
        p, seen = omnigen(*base, "--angle-deg", "360", "--yes"), []
        until(p, "Enter: start, q: quit", seen)
        p.stdin.write("\n")
        p.stdin.flush()
        until(p, "back at rest at the mark: Enter", seen)
        c.command(f"gyro {REST_DPS + 25!r}")
        time.sleep(1.0)
        out, err = p.communicate("\n", timeout=60)
        c.command(f"gyro {REST_DPS!r}")
        assert_one_error_line(subprocess.CompletedProcess(p.args, p.returncode, out, err),
                              "still turning at +25.0 °/s", "nothing set")
        # q at the mark, and n to the proposal: nothing set either way
        p, seen = omnigen(*base, "--angle-deg", "90"), []
        until(p, "Enter: start, q: quit", seen)
        out, err = p.communicate("q\n", timeout=60)
        assert p.returncode == 0 and "quit: nothing changed" in out, err
        p, seen = omnigen(*base, "--angle-deg", "90"), []
        until(p, "Enter: start, q: quit", seen)
        p.stdin.write("\n")
        p.stdin.flush()
        until(p, "back at rest at the mark: Enter", seen)
        turn(c, 45.0, 2.0)
        p.stdin.write("\n")
        p.stdin.flush()
        until(p, "? [y/N]", seen)
        out, err = p.communicate("n\n", timeout=60)
        assert p.returncode == 0 and "not set: nothing changed" in out, err
        read = float(re.search(r"the gyro read \+(\d+\.\d\d)°", "".join(seen)).group(1))
        assert 45.0 * 2.0 - 2 <= read <= 45.0 * 3.0         # 2 s at the rate, and the host's latency
        # a hand on the robot while it is watched at rest
        p = omnigen(*base[:-1], "2", "--bias-only")
        k, end = 0, time.monotonic() + 60
        while p.poll() is None and time.monotonic() < end:  # the hand stays on until it has been watched
            c.command(f"gyro {REST_DPS + (3 if k % 2 else -3)!r}")
            time.sleep(0.1)
            k += 1
        out, err = p.communicate(timeout=60)
        c.command(f"gyro {REST_DPS!r}")
        assert_one_error_line(subprocess.CompletedProcess(p.args, p.returncode, out, err),
                              "the robot is moving", "keep it still")
        with link.Link(c.pty, ROBOT.mcu.baud) as ln:
            assert ln.get_setting(SPEC) == 0                 # nothing set by any of them


@pytest.mark.parametrize("imu, why", [
    (("--imu", "0x69"), "no gyro answers at imu.address = 0x68 (absent)"),
    (("--imu", "0x68", "--imu-stuck"), "the TWI bus is stuck"),
])
def test_a_gyro_that_failed_is_one_error_line(elf, tmp_path, imu, why):
    with bench(elf, tmp_path, *imu) as c:
        p = omnigen("calibrate", "gyro", "--port", c.pty, "--robot", ROBOT_FILE, "--bias-only")
        out, err = p.communicate(timeout=60)
    assert_one_error_line(subprocess.CompletedProcess(p.args, p.returncode, out, err),
                          "calibrate gyro: the gyro failed:", why, "SDA to PD1")


def test_options_checked_before_the_port_opens():
    for args, what in ((("--angle-deg", "45"), "--angle-deg: outside"), (("--still-s", "0"), "--still-s: outside 0..60 s"),
                       (("--bias-only", "--yes"), "--bias-only: sets nothing")):
        p = omnigen("calibrate", "gyro", "--port", "/nonexistent", "--robot", ROBOT_FILE, *args)
        out, err = p.communicate(timeout=60)
        assert_one_error_line(subprocess.CompletedProcess(p.args, p.returncode, out, err), what)
    p = omnigen("calibrate", "gyro", "--port", "/nonexistent", "--robot", REPO / "robots" / "zheng2013.toml")
    out, err = p.communicate(timeout=60)
    assert_one_error_line(subprocess.CompletedProcess(p.args, p.returncode, out, err), "no [imu] table")
