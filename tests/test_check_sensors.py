"""`omnigen check`'s sensor steps (omnigen/commands/check.py) in a real terminal (tests/tmux.py)
against the firmware of the robot with sensors in simavr on a pty. The person's hands are the
harness's control channel: `gyro Z` is the robot turned by hand at Z °/s, `pin PXn 0|1` the
encoder channels as a push by hand moves them. One robot (its bias at boot taken once, 2.6 s at 4 x
real time) serves every session."""
from __future__ import annotations

import re
import time

import pytest
from conftest import REPO
from tmux import Terminal

from omnigen.model.robot import load
from omnigen.plan import paths, schedule
from omnigen.run import harness, sim

pytestmark = pytest.mark.simavr

ROBOT_FILE = REPO / "robots" / "zheng2013_sensors.toml"
ROBOT = load(ROBOT_FILE)
PACE = 4
REST_DPS = -0.2


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    elf = sim.firmware_for(ROBOT, schedule.schedule_for(ROBOT, paths.line(150.0)), str(ROBOT_FILE))
    tmp = tmp_path_factory.mktemp("bench")
    with harness.Control(elf, robot=ROBOT, pty=True, eeprom=tmp / "ee.bin",
                         args=["--imu", "0x68", "--gyro-dps", repr(REST_DPS), "--pace", str(PACE)]) as c:
        yield c


def turn(c: harness.Control, dps: float, seconds_sim: float) -> None:
    c.command(f"gyro {REST_DPS + dps!r}")
    time.sleep(seconds_sim / PACE)
    c.command(f"gyro {REST_DPS!r}")


def push(c: harness.Control, left: int, right: int) -> None:
    """Each side's wheel rolled `n` quadrature cycles (2 counts each at x2), + forward: A leads B."""
    enc = ROBOT.encoders
    for k in range(max(abs(left), abs(right))):
        for side, n in ((enc.left, left), (enc.right, right)):
            if k >= abs(n):
                continue
            a, b = side.a.name, side.b.name
            order = ((a, 1), (b, 1), (a, 0), (b, 0)) if n > 0 else ((b, 1), (a, 1), (b, 0), (a, 0))
            for pin, level in order:
                c.command(f"pin {pin} {level}")


def check(c, only: str) -> Terminal:
    return Terminal("check", "--port", c.pty, "--robot", ROBOT_FILE, "--only", only)


@pytest.mark.parametrize("dps, says", [
    (45.0, r"the gyro read \+(\d+)°: its sign and axis are right"),
    (-45.0, r"the gyro read the left turn as -(\d+)°: its sign is the other way: set imu.yaw_sign = -1 in the robot "
            r"file \(a changed \[imu\] key: regenerate and reflash, omnigen flash\)"),
    (2.0, r'the gyro read only \+(\d+\.\d)° for a quarter turn: imu.yaw_axis = "z" does not point up through the '
          r"chassis: set imu.yaw_axis to the one that does \(x or y: how the board is mounted\)"),
])
def test_the_gyro_is_there_knows_its_bias_and_reads_a_left_turn_positive(bench, dps, says):
    with check(bench, "gyro") as term:
        screen = term.wait_for("about a quarter turn, and let go; done?", timeout_s=40)
        assert "present: WHO_AM_I 0x68" in screen
        assert f"bias known: {round(REST_DPS * 131) / 131:+.3f} °/s" in screen
        turn(bench, dps, 2.0)
        term.line("y")
        assert term.exit_status(timeout_s=20) == 0
        screen = term.screen(history=True)
    m = re.search(says, screen)
    assert m, screen
    # the turn's angle: 2 s at the rate, give or take the host's latency between the two commands
    assert abs(dps) * 2.0 <= float(m.group(1)) + 1 <= abs(dps) * 2.6 + 2
    assert ("Nothing to change in the wiring." in screen) == (dps == 45.0)


def test_a_push_forward_counts_up_on_both_sides_else_the_key_to_flip(bench):
    with check(bench, "encoders") as term:
        term.wait_for("ready, the robot at rest?", timeout_s=30)
        term.line("y")
        term.wait_for("push the robot forward by hand about 10 cm; done?")
        push(bench, 20, -20)                         # the right encoder counts the other way
        term.line("y")
        assert term.exit_status(timeout_s=20) == 0
        screen = term.screen(history=True)
    assert "left: +40 counts (" in screen and "forward counts up" in screen
    assert ("the right encoder counted -40 for the push forward: set encoders.right_reversed = true in the robot "
            "file (a changed [encoders] key: regenerate and reflash, omnigen flash)") in screen
    with check(bench, "encoders") as term:
        term.wait_for("ready, the robot at rest?", timeout_s=30)
        term.line("y")
        term.wait_for("push the robot forward by hand about 10 cm; done?")
        push(bench, 0, 20)                           # the left one never counts: its wire
        term.line("y")
        assert term.exit_status(timeout_s=20) == 0
        screen = term.screen(history=True)
    assert ("the left encoder counted +0 for the push forward: check its supply and its channel A wire to "
            "encoders.left_a = PE5 (the one that counts) and B to encoders.left_b = PC4") in screen
    assert "right: +40 counts" in screen


def test_a_robot_file_without_the_sensors_has_no_such_steps():
    from conftest import assert_one_error_line, run_omnigen
    proc = run_omnigen("check", "--port", "/nonexistent", "--robot", REPO / "robots" / "zheng2013.toml",
                       "--only", "ir,encoders")
    assert_one_error_line(proc, "--only: encoders: the robot file", "has no [encoders]")
