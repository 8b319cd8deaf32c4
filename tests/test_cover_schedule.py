"""Coverage plans as schedules: legs -> format-2 segments -> the twin and the firmware."""
from __future__ import annotations

import math

import numpy as np
import pytest

from omnigen import cover_schedule as CS, drive_model as dm, legs as L, sched as S, sim
from omnigen.robot import load

ROBOT = load("robots/zheng2013.toml")
SLEW = dm.ServoModel.from_robot(ROBOT)
COUNT_MM = ROBOT.motor.full_duty_speed_mm_s / 256 * sim.FRAME_S     # one duty count for one frame

# Three runs from rest to rest: forwards, backwards, a crab; lengths off the 1/16 mm grid.
RUNS = [L.arc(1000.7), L.arc(300.3, reverse=True), L.crab(400.1, 20.0)]


def _run_lengths(csched):
    """The commanded length of each run (segments between cusps), mm."""
    out, acc = [], 0.0
    for seg in csched.segments:
        acc += seg.length_mm
        if seg.cusp:
            out.append(acc)
            acc = 0.0
    return out + [acc]


def _driven_runs(cmds):
    """Wheel travel of each run between stops, from the frames' duty counts (the left side;
    every run here has both sides at ratio 1)."""
    on = cmds.counts[0] > 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
    return [float(cmds.counts[0, a:b].sum() * COUNT_MM) for a, b in zip(edges[::2], edges[1::2])]


@pytest.fixture(scope="module")
def three_runs():
    cs = CS.legs_schedule_for(ROBOT, RUNS, name="three runs")
    return cs, sim.firmware_for(ROBOT, cs, "robots/zheng2013.toml")


@pytest.mark.simavr
def test_every_run_drives_its_last_step(three_runs):
    # A run ends with a step cut to the segment's end: the frame after that tick must carry it
    # (the settle or the end does not cut it off), so each run's wheel travel is its length
    # within the duty's error diffusion (one count).
    cs, elf = three_runs
    res = sim.run_firmware(ROBOT, cs, elf, SLEW)
    got = _driven_runs(res.commands)
    want = _run_lengths(cs)
    assert len(got) == len(want) == 3
    for g, w in zip(got, want):
        assert abs(g - w) <= COUNT_MM, (got, want)
