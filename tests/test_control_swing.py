"""The servos' swing (firmware/core/swing.h): the motors stay off after a switch between arc and
crab steering, a large crab change or a reset until the servos had the time their swing needs,
whatever comes between (stop, the stop byte, a new drive or crab). The rule is stated once in
the C and once in its twin (omnigen.twin.control.swing_ticks), checked bit for bit on the host, and
the issue's sequences run on the compiled firmware in simavr."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import DEFAULT_ROBOT
from ctest import build_host, execute
from hypothesis import given, settings
from hypothesis import strategies as st

from omnigen.gen import board
from omnigen.twin import control
from omnigen.run import harness, sim
from omnigen.plan import paths, schedule
from omnigen.link import protocol
from omnigen import target
from omnigen.model.robot import load

ROBOT = load(DEFAULT_ROBOT)
CFG = board.firmware_config(ROBOT)
TICK_S = 0.02


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    return build_host("swing_driver", tmp_path_factory.mktemp("swing"), core=("swing.c",), sanitize=True)


class _Cfg:
    def __init__(self, full, free, dead, per):
        self.settle_ticks, self.swing_free_cdeg, self.swing_dead_q16, self.swing_q16_per_cdeg = full, free, dead, per


_params = st.one_of(
    st.just((CFG.settle_ticks, CFG.swing_free_cdeg, CFG.swing_dead_q16, CFG.swing_q16_per_cdeg)),
    st.tuples(st.integers(1, 255), st.integers(0, 0xFFFF), st.integers(0, (1 << 24) - 1), st.integers(0, 0xFFFF)))
_value = st.one_of(st.integers(-2 ** 31, 2 ** 31 - 1), st.integers(-5000, 5000))


@settings(max_examples=400, deadline=None)
@given(st.lists(st.tuples(_params, st.integers(0, 1), _value, st.integers(0, 1), _value), min_size=1, max_size=50))
def test_the_swing_rule_in_c_and_its_twin_agree(driver, cases):
    text = "".join(f"{f} {fr} {d} {p} {sf} {vf} {s} {vt}\n" for (f, fr, d, p), sf, vf, s, vt in cases)
    got = [int(v) for v in execute(driver, stdin=text.encode()).stdout.split()]
    want = [control.swing_ticks(_Cfg(*prm), sf, vf, s, vt) for prm, sf, vf, s, vt in cases]
    assert got == want


def test_the_swing_rule_on_this_robot():
    full = CFG.settle_ticks
    assert control.swing_ticks(CFG, 0, 0, 1, 0) == control.swing_ticks(CFG, 1, 2400, 0, 0) == full
    assert control.swing_ticks(CFG, 0, 0, 0, 10 ** 9) == 0                       # arc to arc: none
    assert control.swing_ticks(CFG, 1, 0, 1, CFG.swing_free_cdeg) == 0           # within one tick's slew
    # a 24° crab change: dead time + 24° / slew in ticks, rounded up (the fixed point may add one)
    want = int(np.ceil((ROBOT.servo.dead_time_ms / 1000 + 24 / ROBOT.servo.slew_deg_per_s) / TICK_S))
    assert min(full, want) <= control.swing_ticks(CFG, 1, 0, 1, 2400) <= min(full, want + 1)


# ---- in simavr --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def elf():
    sch = schedule.schedule_for(ROBOT, paths.line(600))
    return sim.firmware_for(ROBOT, sch, str(DEFAULT_ROBOT))


def _first_swing(tr, after_s: float) -> int:
    """The cycle of the first servo pulse after `after_s` that differs from the one before."""
    t0 = after_s * target.F_CPU_HZ
    firsts = []
    for t, w in tr.servo:
        t, w = np.asarray(t), np.asarray(w)
        idx = np.nonzero((t[1:] > t0) & (np.abs(np.diff(w)) > 0))[0]
        if len(idx):
            firsts.append(int(t[idx[0] + 1]))
    assert firsts, "no servo moved"
    return min(firsts)


STOPS = {"stop line": b"stop\n", "stop byte": bytes([protocol.STOP_BYTE])}


@pytest.mark.simavr
@pytest.mark.parametrize("first,second", [(b"crab 2400 100\n", b"drive inf 100\n"),
                                          (b"drive inf 100\n", b"crab 2400 100\n")])
@pytest.mark.parametrize("stop", list(STOPS))
def test_a_stop_between_does_not_cut_the_settle_short(elf, first, second, stop):
    """`first` driving, then `second` (the servos swing to the other kind), one tick later a stop,
    then `second` again: the motors stay off until the whole-range settle after the swing began
    (it was 40 ms instead of 260 ms)."""
    t_switch = 1.5
    events = [(0.3, first), (0.9, first), (t_switch, second), (t_switch + 0.025, STOPS[stop]),
              (t_switch + 0.045, second), (t_switch + 0.6, second)]
    tr = harness.run(elf, t_switch + 1.2, robot=ROBOT, uart=events)
    assert not tr.resets
    on = sorted(t for t, _, o in tr.pwm if o)
    before = [o for t, _, o in sorted(tr.pwm) if t < t_switch * target.F_CPU_HZ]
    assert before and before[-1], "not driving before the switch"
    swing = _first_swing(tr, t_switch)
    restart = [t for t in on if t > t_switch * target.F_CPU_HZ]
    assert restart, "the second command never drove"
    waited_s = (restart[0] - swing) / tr.freq_hz
    print(f"\n{first.strip()} -> {second.strip()} with a {stop}: motors on {waited_s * 1e3:.1f} ms after the swing began")
    assert waited_s >= CFG.settle_ticks * TICK_S - 0.001


@pytest.mark.simavr
def test_a_reset_settles_before_the_first_drive(elf):
    """Straight after reset the servos may be anywhere: a drive waits the whole-range settle."""
    tr = harness.run(elf, 1.0, robot=ROBOT, uart=[(0.05, b"drive inf 100\n")])
    on = sorted(t for t, _, o in tr.pwm if o)
    assert on and on[0] / tr.freq_hz >= CFG.settle_ticks * TICK_S


@pytest.mark.simavr
def test_a_large_crab_change_waits_for_its_swing_and_a_small_one_does_not(elf):
    """`crab 0 100` driving, then `crab 2400 100` (24°): the motors go off at the next tick and
    on again after the swing's ticks (dead time + 24° / slew), however a stop and a new crab
    come between; a change within one tick's slew keeps them on."""
    need = control.swing_ticks(CFG, 1, 0, 1, 2400)
    assert 1 < need < CFG.settle_ticks
    t_change = 1.5
    tr = harness.run(elf, 2.4, robot=ROBOT, uart=[(0.3, b"crab 0 100\n"), (0.9, b"crab 0 100\n"),
                                                  (t_change, b"crab 2400 100\n"), (t_change + 0.025, b"stop\n"),
                                                  (t_change + 0.045, b"crab 2400 100\n")])
    on = sorted(t for t, _, o in tr.pwm if o)
    swing = _first_swing(tr, t_change)
    restart = [t for t in on if t > t_change * target.F_CPU_HZ]
    assert restart
    waited_s = (restart[0] - swing) / tr.freq_hz
    print(f"\ncrab 0 -> 2400 with a stop between: motors on {waited_s * 1e3:.1f} ms after the swing began "
          f"({need} ticks needed)")
    assert waited_s >= need * TICK_S - 0.001
    small = CFG.swing_free_cdeg
    tr = harness.run(elf, 2.2, robot=ROBOT, uart=[(0.3, b"crab 0 100\n"), (0.9, b"crab 0 100\n"),
                                                  (t_change, f"crab {small} 100\n".encode())])
    assert not [t for t, _, o in tr.pwm if not o and t > t_change * target.F_CPU_HZ], "a small change stopped"
