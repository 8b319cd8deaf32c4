"""`make bench`'s build with the sensors (omnigen.dev.bench.measure_sensors): the robot with a gyro
and wheel encoders, its control tick with the gyro read every tick and the encoders stepping,
the TWI and encoder interrupts reported apart, its flash against the sensors' budget."""

from __future__ import annotations

import re

import pytest
from conftest import DEFAULT_ROBOT, REPO

from omnigen import target
from omnigen.dev import bench
from omnigen.model import robot as robot_mod

SENSORS_ROBOT = REPO / "robots" / "zheng2013_sensors.toml"


def test_a_robot_without_sensors_gets_the_reference_tables_and_one_with_them_stays():
    plain = robot_mod.load(DEFAULT_ROBOT)
    variant = bench.sensors_variant(plain)
    ref = robot_mod.load(SENSORS_ROBOT)
    assert variant.imu == ref.imu and variant.encoders == ref.encoders and variant.geometry == plain.geometry
    assert bench.sensors_variant(ref) is ref


def test_a_robot_whose_pins_take_the_sensors_pins_is_not_measured(tmp_path):
    text = DEFAULT_ROBOT.read_text().replace('ir_FL = "PA0"', 'ir_FL = "PE5"')
    assert 'ir_FL = "PE5"' in text
    path = tmp_path / "r.toml"
    path.write_text(text)
    assert bench.sensors_variant(robot_mod.load(path)) is None
    assert "not measured" in bench._sensor_lines(None)[0]


def test_the_encoder_script_steps_both_sides_in_gray_code():
    robot = robot_mod.load(SENSORS_ROBOT)
    lines = [line.split() for line in bench.encoder_script(robot, 0.06).splitlines()]
    times = [float(t) for t, _, _ in lines]
    assert times == sorted(times) and times[0] == 0.05
    for side in ("left", "right"):
        enc = getattr(robot.encoders, side)
        levels, a, b, pos = [], 0, 0, 0
        for _, pin, level in lines:
            if pin == enc.a.name:
                a = int(level)
            elif pin == enc.b.name:
                b = int(level)
            else:
                continue
            levels.append((a, b))
        gray = [(1, 0), (1, 1), (0, 1), (0, 0)]
        assert levels == [gray[i % 4] for i in range(len(levels))]          # forward, one pin a step
        assert len(levels) == 19 if side == "left" else len(levels) == 18   # 10 ms of 547.3 µs steps


@pytest.mark.simavr
def test_the_sensors_tick_and_their_interrupts_are_measured_apart(tmp_path):
    (tmp_path / "harness").symlink_to(REPO / "build" / "harness")
    sens = bench.measure_sensors(robot_mod.load(DEFAULT_ROBOT), "robots/zheng2013.toml", 0, tmp_path,
                                 case_names=("drive_telemetry",))
    case = sens["tick_cases"]["drive_telemetry"]
    assert case["ticks"] >= 250 and sens["tick_cycles_max"] == case["max"] <= 1000
    assert case["isr_in_ticks"] >= 5          # edges land in ticks: they are taken out of them
    twi, enc = sens["twi_isr_cycles"], sens["encoder_isr_cycles"]
    # one 2-byte read a tick: 7 TWI interrupts; an encoder interrupt per A edge, every other step
    assert abs(twi["count"] - 7 * case["ticks"]) <= 7 * 6
    steps = case["ticks"] / 50 / bench.ENCODER_STEP_S
    assert abs(enc["count"] - steps) <= 0.02 * steps
    assert 100 <= twi["min"] <= twi["max"] <= 250 and 60 <= enc["min"] <= enc["max"] <= 120
    assert sens["flash_budget_bytes"] == target.flash_budget_bytes(sensors=True) == 40960
    assert target.flash_budget_bytes(sensors=False) == 32768
    assert sens["flash_bytes"] <= sens["flash_budget_bytes"] and sens["ram_bytes"] <= target.RAM_BUDGET_BYTES
    line = bench._sensor_lines(sens)[0]
    assert re.search(r"control tick max \d+ cycles \(drive_telemetry \d+;", line)
    rows = {name: verdict for name, _, _, verdict in bench.target_rows({}, {"sensors": sens})}
    assert rows["sensors.tick_cycles_max"] == rows["sensors.flash_bytes"] == rows["sensors.ram_bytes"] == "met"
