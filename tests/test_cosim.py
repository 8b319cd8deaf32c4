"""Co-simulated physics (omnigen.run.cosim, docs/sim.md#co-simulation) and the harness's `quad`
command that feeds the encoders (docs/harness.md#control-channel), in simavr.

The encoders' counts are read from the firmware's own version line (` enc=L,R`), the gyro's
heading from its ` imu=` field (docs/sensors.md), so what is checked is what the firmware saw.
"""
from __future__ import annotations

import re

import pytest
from conftest import REPO

from omnigen.model import robot as robot_mod
from omnigen.run import harness, sim

pytestmark = pytest.mark.simavr

SENSORS_ROBOT = REPO / "robots" / "zheng2013_sensors.toml"
PAIRS = {"left": ("PE5", "PC4"), "right": ("PE6", "PC5")}      # (A, B) in SENSORS_ROBOT
VERSION_ENC = re.compile(r" enc=(-?\d+),(-?\d+)(?: |$)")
FRAME_CYCLES = 320_000


@pytest.fixture(scope="module")
def sensors_robot():
    return robot_mod.load(SENSORS_ROBOT)


@pytest.fixture(scope="module")
def fw_sensors(sensors_robot):
    """The sensors robot's firmware without a path (its built-in schedule does not matter here)."""
    return sim.firmware_for(sensors_robot, None, SENSORS_ROBOT.name)


def enc_counts(c: harness.Control) -> tuple[int, int]:
    """The firmware's counts: `version`, then its line."""
    c.lines()
    c.uart(b"version\n")
    for _ in range(5):
        c.run_for(0.1, until=("tx",))
        for line in c.lines():
            if line.startswith("version "):
                m = VERSION_ENC.search(line)
                assert m, line
                return int(m[1]), int(m[2])
    raise AssertionError("no version line")


def test_quad_edges_are_counted_with_their_sign_on_both_sides(fw_sensors, sensors_robot):
    with harness.Control(fw_sensors, robot=sensors_robot, args=["--imu", "0x68"]) as c:
        c.run_for(0.3)
        assert c.command(f"quad {' '.join(PAIRS['left'])} 37 {FRAME_CYCLES}")["pending"] == 37
        assert c.command(f"quad {' '.join(PAIRS['right'])} -25 {FRAME_CYCLES}")["pending"] == -25
        c.run_for(0.03)                                   # all delivered (20 ms)
        assert enc_counts(c) == (37, -25)
        # the pins' state is kept between commands: a reversal counts from where it is
        c.command(f"quad {' '.join(PAIRS['left'])} -50 {FRAME_CYCLES}")
        c.command(f"quad {' '.join(PAIRS['right'])} 60 {FRAME_CYCLES // 4}")
        c.run_for(0.03)
        assert enc_counts(c) == (-13, 35)
        # a command that finds edges pending adds its own: +40 pending, -15 new, +25 delivered
        c.command(f"quad {' '.join(PAIRS['left'])} 40 {FRAME_CYCLES}")
        c.run_to(c.cycle + 10)
        r = c.command(f"quad {' '.join(PAIRS['left'])} -15 {FRAME_CYCLES}")
        assert r["pending"] == 40 - 15
        c.run_for(0.03)
        assert enc_counts(c) == (12, 35)
        events = [e for e in c.events() if e["ev"] == "quad"]
        assert [(e["a"], e["edges"]) for e in events][:2] == [("PE5", 37), ("PE6", -25)]


def test_quad_edges_survive_a_reset(fw_sensors, sensors_robot):
    """The edges still to come when the MCU resets arrive after it: the firmware counts from 0
    again, and those after its encoders_init are counted."""
    with harness.Control(fw_sensors, robot=sensors_robot, args=["--imu", "0x68"]) as c:
        c.run_for(0.3)
        c.command(f"quad {' '.join(PAIRS['left'])} 100 {2 * FRAME_CYCLES}")
        c.run_to(c.cycle + FRAME_CYCLES)                  # half of them
        c.reset()
        c.run_for(0.3)
        left, right = enc_counts(c)
        assert 0 < left <= 50 and right == 0              # the 50 left, less those before its init
        c.command(f"quad {' '.join(PAIRS['left'])} 8 {FRAME_CYCLES}")
        c.run_for(0.03)
        assert enc_counts(c) == (left + 8, 0)


@pytest.mark.parametrize("line, fragment", [
    ("quad PE5 PC4 3", "expected 'quad PA PB EDGES CYCLES'"),
    ("quad PE5 PE5 3 100", "one pin"),
    ("quad PB5 PC4 3 100", "--servo pin"),
    ("quad PE5 PC4 100 150", "at least 200 cycles"),
    ("quad PE5 PC4 1 0", "CYCLES >= 1"),
    ("quad PZ5 PC4 1 100", "has no pin PZ5"),
    ("quad PE5 PC4 2000000 100000000", "EDGES within"),
])
def test_quad_refusals_name_the_problem(fw_sensors, sensors_robot, line, fragment):
    with harness.Control(fw_sensors, robot=sensors_robot) as c:
        c.run_to(1000)
        with pytest.raises(harness.ControlError, match=re.escape(fragment)):
            c.command(line)
        c.command("quad PE5 PC4 1 100")
        with pytest.raises(harness.ControlError, match="already belongs to the pair PE5 PC4"):
            c.command("quad PE5 PC5 1 100")
