"""The cross-track term in the compiled firmware (robots/zheng2013_sensors.toml: [imu] and
[encoders]), co-simulated (omnigen.run.cosim): a 2 m straight at 100 mm/s under a steady
0.5 °/s yaw, a noiseless gyro. The heading hold alone leaves the offset its steady error
integrates (w·L/v over the distance); with the cross-track term the firmware's robot ends near
its line, as the twin loop (omnigen.run.twin_loop, the control twin with the same term) does."""

from __future__ import annotations

import pytest

from conftest import REPO

from omnigen.model import drive_model, true_robot
from omnigen.model import robot as robot_mod
from omnigen.plan import paths
from omnigen.plan.schedule import schedule_for
from omnigen.run import cosim, sim, twin_loop

SENSORS_ROBOT = REPO / "robots" / "zheng2013_sensors.toml"
YAW = "[yaw]\nrate_deg_s = 0.5\nat_rest = false\n"


def test_the_firmware_steers_the_offset_of_a_steady_yaw_back_to_its_line():
    robot = robot_mod.load(SENSORS_ROBOT)
    sched = schedule_for(robot, paths.line(2000.0), speed_mm_s=100.0)
    true = true_robot.parse(YAW, "yaw.toml")
    model = drive_model.ServoModel.from_robot(robot)
    elf = sim.firmware_for(robot, sched, SENSORS_ROBOT.name)
    co = cosim.run_firmware(robot, sched, elf, model, true=true)
    end_fw = float(co.path.y_mm[-1])
    end_track = twin_loop.run(robot, sched.image, true, model).poses[-1].y_mm
    end_hold = twin_loop.run(robot, sched.image, true, model, track=False).poses[-1].y_mm
    print(f"\n2 m under 0.5 °/s: heading hold alone {end_hold:+.2f} mm (twin loop), with the cross-track term "
          f"{end_track:+.2f} mm (twin loop), {end_fw:+.2f} mm (the firmware co-simulated)")
    assert float(co.path.x_mm[-1]) == pytest.approx(2000.0, abs=30)
    assert end_hold > 5.0                                   # 0.25° of steady error over ~2 m
    assert abs(end_track) < 0.3 * end_hold
    assert abs(end_fw) < 0.3 * end_hold
    assert end_fw == pytest.approx(end_track, abs=1.0)       # the firmware's term is the twin's
