"""`omnigen check` (omnigen/commands/check.py) in a real terminal (tests/tmux.py) against the
compiled firmware in simavr on a pty, its pins traced: each servo swings alone and its trim is put
back, the motors turn forward then back, the IR polarity is found from the sensors at rest; the
answers a person gives turn into the settings set and the [pins] keys named."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import REPO
from test_link import PtySim
from tmux import Terminal

from omnigen.run import harness, sim
from omnigen.link import session as link
from omnigen.plan import paths, schedule
from omnigen.twin import settings
from omnigen.model.chassis import MODULES
from omnigen.model.robot import load

ROBOT_FILE = REPO / "robots" / "zheng2013.toml"
ROBOT = load(ROBOT_FILE)
SPECS = settings.specs(ROBOT)
ID = {s.setting.key: s.id for s in SPECS}
SWING_TICKS = 40 * 2             # check.SWEEP_US in 0.5 µs servo ticks


@pytest.fixture(scope="module")
def elf():
    return sim.firmware_for(ROBOT, schedule.schedule_for(ROBOT, paths.line(150.0)), str(ROBOT_FILE))


class Robot:
    def __init__(self, elf, tmp_path, ir_idle: int):
        self.trace_path = tmp_path / "trace.jsonl"
        pins = harness.pin_args(ROBOT)
        pins[pins.index("--ir-idle") + 1] = str(ir_idle)
        self.sim = PtySim([str(harness.harness_binary()), "--elf", str(elf), "--pty", "--eeprom",
                           str(tmp_path / "ee.bin"), "--trace", str(self.trace_path), *pins])
        self.port = self.sim.port

    def values(self) -> dict:
        with link.Link(self.port) as ln:
            return {s.setting.key: ln.get_setting(s) for s in SPECS if s.available}

    def trace(self):
        self.sim.close()
        return harness.parse_trace(self.trace_path.read_text())


@pytest.fixture
def wrong_polarity(elf, tmp_path):
    """Sensors that rest low on a robot file that says active-low: all read an obstacle."""
    r = Robot(elf, tmp_path, ir_idle=0)
    yield r
    r.sim.close()


@pytest.fixture
def robot(elf, tmp_path):
    r = Robot(elf, tmp_path, ir_idle=1)
    yield r
    r.sim.close()


def answer(term: Terminal, prompt: str, text: str, n: int = 1) -> None:
    term.wait_count(prompt, n, timeout_s=20)
    term.line(text)


@pytest.mark.simavr
def test_servos_directions_and_the_ir_polarity(wrong_polarity):
    r = wrong_polarity
    with Terminal("check", "--port", r.port, "--only", "servos,directions,ir") as term:
        answer(term, "did the front left wheel swing, and only it?", "y")
        answer(term, "did the front right wheel swing, and only it?", "n")
        answer(term, "which wheels swung", "RL")
        answer(term, "did the rear left wheel swing, and only it?", "y")
        answer(term, "did the rear right wheel swing, and only it?", "y")
        answer(term, "do all four point to the front-left?", "n")
        answer(term, "which point to the front-right instead", "FR")
        answer(term, "set modules.FR.reversed = true now?", "y")
        answer(term, "nothing in front of any sensor now?", "y")
        screen = term.wait_for("set ir.active_low = false now?")
        assert "with nothing in front: FL* FR* RL* RR*" in screen
        term.line("y")
        term.wait_for("cover the front left sensor")
        term.keys("n")                            # nothing lit: no hand over it in the simulator
        for m in ("front right", "rear left", "rear right"):
            term.wait_for(f"cover the {m} sensor")
            term.keys("y")
        assert term.exit_status(timeout_s=20) == 0
        screen = term.screen(history=True)
    assert "Set (stored in the robot): modules.FR.reversed = true; ir.active_low = false" in screen
    assert ('pins.servo_FR (PB6) drives the rear left servo: swap the servo plugs of FR and RL, or set '
            'pins.servo_FR = "PE3" and pins.servo_RL = "PB6" (a changed [pins] key: regenerate and reflash, '
            'omnigen flash)') in screen
    assert "sensor FL never showed an obstacle: check its power and its output wire to pins.ir_FL = PA0" in screen
    assert "cover the front right sensor: y when FR alone shows *, n if not: FL- FR- RL- RR- y" in screen
    values = r.values()
    assert values["modules.FR.reversed"] == 1 and values["ir.active_low"] == 0
    assert all(values[f"modules.{m}.trim_us"] == 0 for m in MODULES)           # every trim put back
    # the pins: one servo at a time swung by the sweep's width, in module order, before the crab
    _, cmds = sim.frames_from_trace(r.trace())
    widths = cmds.servo_ocr
    base = widths[:, 0]
    moved = widths != base[:, None]
    crab = np.flatnonzero(moved.all(axis=0))[0]
    alone = moved[:, :crab]
    assert alone.sum(axis=0).max() == 1                        # never two at once
    order = [int(np.flatnonzero(alone[:, j])[0]) for j in range(crab) if alone[:, j].any()]
    assert list(dict.fromkeys(order)) == [0, 1, 2, 3]
    for ch in range(4):
        swing = np.unique(widths[ch, :crab][alone[ch]] - base[ch])
        assert set(swing) == {SWING_TICKS, -SWING_TICKS}, (ch, swing)


@pytest.mark.simavr
def test_motors_forward_then_back_and_what_the_answers_change(robot):
    with Terminal("check", "--port", robot.port, "--only", "motors") as term:
        answer(term, "ready?", "y")
        answer(term, "did FL (front left) turn forward first, then back?", "y")
        answer(term, "did RL (rear left) turn forward first, then back?", "n")
        answer(term, "RL: b = back first", "b")
        answer(term, "set modules.RL.motor_reversed = true now?", "y")
        answer(term, "did FR (front right) turn forward first, then back?", "y")
        answer(term, "did RR (rear right) turn forward first, then back?", "n")
        answer(term, "RR: b = back first", "s")
        assert term.exit_status(timeout_s=20) == 0
        screen = term.screen(history=True)
    assert "Set (stored in the robot): modules.RL.motor_reversed = true" in screen
    assert "RR's motor ignores its direction pin pins.dir_RR = PC3" in screen
    assert robot.values()["modules.RL.motor_reversed"] == 1
    tr = robot.trace()
    _, cmds = sim.frames_from_trace(tr)
    on = cmds.counts[0] > 0
    fl, rl = cmds.forward[0][on], cmds.forward[2][on]
    # both sides turn forward, then back, twice (one sequence per side)
    changes = np.flatnonzero(np.diff(fl.astype(int)))
    assert fl[0] and len(changes) == 3
    # RL's direction pin follows FL's until motor_reversed is set, then the opposite
    assert (rl[:changes[1] + 1] == fl[:changes[1] + 1]).all() and (rl[changes[1] + 1:] != fl[changes[1] + 1:]).all()
