"""`omnigen teleop` (omnigen/commands/teleop.py) in a real terminal (tests/tmux.py) against the
compiled firmware in simavr on a pty: the arrows drive within the robot's limits, space stops,
and every way out — q, Ctrl-C, the terminal closing — stops the robot. The deadman is set to
30 s first, so a robot found stopped right after was stopped by teleop, not by its deadman."""
from __future__ import annotations

import math
import re
import time

import pytest
from conftest import REPO, run_omnigen
from test_link import harness_pty
from tmux import Terminal

from omnigen.model import calibration
from omnigen.link import session as link
from omnigen.plan import paths, schedule, tables
from omnigen.run import sim
from omnigen.commands.teleop import crab_ladder, radius_ladder
from omnigen.model.robot import load

ROBOT_FILE = REPO / "robots" / "zheng2013.toml"
ROBOT = load(ROBOT_FILE)


def test_the_curvature_ladder_stays_within_the_tables():
    table = tables.tables_for(ROBOT)
    radii = radius_ladder(table, 5)
    assert len(radii) == 11 and math.isinf(radii[5])
    kappas = [calibration.kappa_q32(r) for r in radii]
    assert kappas == sorted(kappas) and kappas[5] == 0
    assert all(abs(k) <= table.kappa_max_q32 for k in kappas)
    assert kappas[-1] > 0.99 * table.kappa_max_q32 and kappas[0] == -kappas[-1]
    assert radii[6] == math.ceil(5 * 2**32 / table.kappa_max_q32)


@pytest.fixture(scope="module")
def elf():
    return sim.firmware_for(ROBOT, schedule.schedule_for(ROBOT, paths.line(150.0)), str(ROBOT_FILE))


@pytest.fixture
def port(elf, tmp_path):
    s = harness_pty(elf, tmp_path / "eeprom.bin")
    proc = run_omnigen("config", "--port", s.port, "drive.drive_timeout_ms=30000")
    assert proc.returncode == 0, proc.stderr
    yield s.port
    s.close()


def status(port: str) -> dict:
    """The robot's status once teleop has let the port go (it is opened exclusively)."""
    end = time.monotonic() + 5
    while True:
        try:
            with link.Link(port) as ln:
                return ln.status()
        except link.LinkError:
            if time.monotonic() > end:
                raise
            time.sleep(0.1)


def driving(term: Terminal, line: str) -> str:
    term.wait_for(f"sent   {line}", history=False)
    return term.wait_for("mode        drive", history=False)


@pytest.mark.simavr
def test_arrows_drive_space_stops_q_quits(port):
    with Terminal("teleop", "--port", port, width=100, height=30) as term:
        term.wait_for("space: stop   q: stop and quit")
        term.keys("Up", "Up")
        screen = driving(term, "drive inf 40")
        assert "speed    +40 mm/s" in screen
        term.keys("Left")
        screen = driving(term, "drive 1637 40")
        assert re.search(r"steering\s+R = 1637 mm", term.wait_for("R = 1637 mm (", history=False))
        for _ in range(6):                       # past the end of the ladder: it stays at the tightest
            term.keys("Left")
        term.wait_for("sent   drive 328 40", history=False)
        for _ in range(8):                       # past drive.max_speed_mm_s: held at 120
            term.keys("Up")
        screen = term.wait_for("sent   drive 328 120", history=False)
        assert "speed   +120 mm/s" in screen
        term.wait_for("speed       119 mm/s", history=False)     # the status line: the ramp reached it
        term.keys("Space")
        term.wait_for("sent   (stopped)", history=False)
        term.wait_for("mode        idle", history=False)
        term.keys("Down")                        # through zero into reverse
        driving(term, "drive 328 -20")
        term.keys("q")
        assert term.exit_status() == 0
        assert "stopped the robot (q)" in term.screen()
    st = status(port)
    assert st["mode"] == "idle" and st["v"] == 0


@pytest.mark.simavr
def test_ctrl_c_stops_the_robot(port):
    with Terminal("teleop", "--port", port, width=100, height=30) as term:
        term.wait_for("space: stop   q: stop and quit")
        term.keys("Up", "Up", "Up")
        driving(term, "drive inf 60")
        term.keys("C-c")
        assert term.exit_status() == 130
        assert "stopped the robot (Ctrl-C)" in term.screen()
    st = status(port)
    assert st["mode"] == "idle" and st["v"] == 0


@pytest.mark.simavr
def test_closing_the_terminal_stops_the_robot(port):
    term = Terminal("teleop", "--port", port, width=100, height=30)
    try:
        term.wait_for("space: stop   q: stop and quit")
        term.keys("Up", "Up", "Right")
        driving(term, "drive -1637 40")
    finally:
        term.close()                             # SIGHUP, as a closed terminal window sends
    t0 = time.monotonic()
    st = status(port)
    assert st["mode"] == "idle" and st["v"] == 0
    assert time.monotonic() - t0 < 5             # the deadman (30 s) did not do it


def test_the_crab_ladder_stays_within_the_crab_range():
    table = tables.tables_for(ROBOT)
    crabs = crab_ladder(table, 5)
    assert len(crabs) == 11 and crabs[5] == 0 and crabs == sorted(crabs)
    assert crabs[-1] == table.crab.max_cdeg and crabs[0] == -crabs[-1]


def _pose(screen: str) -> tuple[float, float, float]:
    m = re.search(r"pose\s+x\s+([-+]?[\d.]+) mm\s+y\s+([-+]?[\d.]+) mm\s+heading\s+([-+]?[\d.]+)°", screen)
    assert m, screen
    return tuple(float(g) for g in m.groups())


@pytest.mark.simavr
def test_the_pose_follows_the_drive_and_a_d_crab(port):
    with Terminal("teleop", "--port", port, width=110, height=30) as term:
        term.wait_for("space: stop   q: stop and quit")
        assert _pose(term.screen()) == (0.0, 0.0, 0.0)
        term.keys("Up", "Up", "Up")
        driving(term, "drive inf 60")
        time.sleep(1.5)
        x, y, heading = _pose(term.screen())
        assert x > 40 and y == 0.0 and heading == 0.0                 # straight ahead: along +x
        term.keys("a")                                                 # crab to the left
        term.wait_for("sent   crab 480 60", history=False)
        term.wait_for("steering    crab 4.80°", history=False)
        term.wait_for("crab   4.80° left", history=False)
        end = time.monotonic() + 15
        while _pose(term.screen())[1] < 5.0:                           # y grows: translating left
            assert time.monotonic() < end, term.screen()
            time.sleep(0.2)
        x2, y2, heading2 = _pose(term.screen())
        assert x2 > x and heading2 == 0.0                              # a crab does not turn the chassis
        assert math.degrees(math.atan2(y2 - 0.0, x2 - x)) < 4.8 + 0.5  # no steeper than the crab angle
        term.keys("d", "d")                                            # through no crab to the right
        term.wait_for("sent   crab -480 60", history=False)
        term.keys("Left")                                              # an arrow leaves the crab
        term.wait_for("sent   drive inf 60", history=False)
        term.keys("q")
        assert term.exit_status() == 0
    st = status(port)
    assert st["mode"] == "idle" and st["v"] == 0


@pytest.mark.simavr
def test_a_drive_nobody_steers_stops_after_idle_stop_s(port):
    with Terminal("teleop", "--port", port, "--idle-stop-s", "1.5", width=100, height=30) as term:
        term.wait_for("space: stop   q: stop and quit")
        term.keys("Up", "Up")
        driving(term, "drive inf 40")
        term.wait_for("stopped: no key for 1.5 s (--idle-stop-s)", history=False)
        term.wait_for("mode        idle", history=False)
        term.keys("Up")                          # a key drives again, from standstill
        driving(term, "drive inf 20")
        term.keys("q")
        assert term.exit_status() == 0
    st = status(port)
    assert st["mode"] == "idle" and st["v"] == 0
