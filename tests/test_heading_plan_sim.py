"""A schedule whose crab carries the plan's heading (docs/schedule.md, the HEADING flag) in simavr:
the default robot with a gyro ([imu] at the part's defaults) runs a crab lane change with the loop closed
against a constant measured rate, and its servo pulses, motor duty and direction pins are, frame
for frame, the control twin's with its heading hold (omnigen.twin.control) fed the heading the
firmware integrates. The crab's reference is then the plan's heading from the run's start, not
the heading it settled in: the same image with the flag cleared drives other crab angles."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import DEFAULT_ROBOT
from test_heading_sim import run_at_measured_rate
from test_imu import imu_robot

from omnigen.gen import generate
from omnigen.model.chassis import MODULES
from omnigen.plan import cover_schedule as CS
from omnigen.plan.compiled import compiled
from omnigen.run import sim
from omnigen.run import toolchain as build
from omnigen.twin import control
from omnigen.twin import sched as S

pytestmark = pytest.mark.simavr



def _cleared(image: bytes) -> bytes:
    """The image with every crab's heading taken out (flag clear, b = 0): "unknown"."""
    recs = [S.Segment(g.length_u, g.step_q12, g.a, 0, g.kind, g.reverse, g.coarse, g.cusp, g.settle)
            if g.heading else g for g in S.segments(image)]
    h = S.header(image)
    return S.encode(recs, h.accel_q16, h.ticks, h.max_speed_mm_s, h.max_wheel_mm_s, h.plan_hash, h.name)


@pytest.fixture(scope="module")
def lane(tmp_path_factory):
    robot = imu_robot()
    cs = CS.legs_schedule_for(robot, CS.crab_lane_change(robot, 60.0, 300.0), name="lane", plan_headings=True)
    out = tmp_path_factory.mktemp("fw_lane")
    generate.write_generated(generate.generated_files(robot, DEFAULT_ROBOT.name, cs), out / "gen",
                             generate.inputs_record(robot, DEFAULT_ROBOT.name))
    return robot, cs, build.compile_firmware(out / "gen", out)


def test_a_crab_with_the_plans_heading_runs_as_its_twin_frame_for_frame(lane):
    robot, cs, elf = lane
    rb = compiled(robot)
    crabs = [g for g in S.segments(cs.image) if g.kind == S.KIND_CRAB]
    assert crabs and all(g.heading and g.b < -500 for g in crabs)     # the swing's ~9 deg, clockwise
    tr, heading_by_tick = run_at_measured_rate(elf, 1.5, cs.duration_s + 1.0)
    twin = control.run_frames(rb, cs.image, heading_by_tick=heading_by_tick)
    _, fw = sim.frames_from_trace(tr)
    start = sim._run_start(robot, fw.counts)
    n = min(len(twin.counts[0]), fw.servo_ocr.shape[1] - start) - 1
    assert n >= len(twin.counts[0]) - 2                  # the whole run
    inverted = np.array([robot.modules[m].motor_reversed for m in MODULES])[:, None]
    assert np.array_equal(fw.servo_ocr[:, start:start + n], twin.servo_ocr[:, :n])
    assert np.array_equal(fw.counts[:, start:start + n], twin.counts[:, :n])
    driven = twin.counts[:, :n].sum(axis=0) > 0
    pins = np.repeat(twin.forward[None, :n], 4, axis=0) != inverted
    assert np.array_equal(fw.forward[:, start:start + n][:, driven], pins[:, driven])
    # the plan's heading changed the crab's commands: without it the crab holds the heading it settled in
    unknown = control.run_frames(rb, _cleared(cs.image), heading_by_tick=heading_by_tick)
    crab = twin.steer[:n] == control.CONTROL_STEER_CRAB
    assert crab.any() and not np.array_equal(unknown.value[:n][crab], twin.value[:n][crab])
