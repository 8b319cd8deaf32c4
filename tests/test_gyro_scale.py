"""The gyro's scale correction, the setting imu.gyro_scale_ppm (firmware/core/gyro_scale.h, used
where firmware/imu.c reads the heading): bit-exact with its twin omnigen/twin/gyro_scale.py on the
host over every ppm the setting accepts and any heading; the setting exists only in a build with
[imu] (a robot without it keeps its ids, table and EEPROM record)."""
from __future__ import annotations

import pytest
from hypothesis import example, given, settings as hsettings
from hypothesis import strategies as st

import ctest
from conftest import DEFAULT_ROBOT, REPO

from omnigen.gen.codegen import render
from omnigen.model import robot as robot_mod
from omnigen.model.robot import GYRO_SCALE_PPM_MAX
from omnigen.twin import gyro_scale, settings

SENSORS = REPO / "robots" / "zheng2013_sensors.toml"
ppm_st = st.integers(-GYRO_SCALE_PPM_MAX, GYRO_SCALE_PPM_MAX)
int32 = st.integers(-2**31, 2**31 - 1)


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    return ctest.build_host("gyro_scale_driver", tmp_path_factory.mktemp("gyro_scale"))


@hsettings(max_examples=60, deadline=None)
@given(rows=st.lists(st.tuples(ppm_st, int32), min_size=1, max_size=200))
@example(rows=[(0, 123456), (1, -1), (-1, -1), (-1, 1), (GYRO_SCALE_PPM_MAX, 2**31 - 1),
               (-GYRO_SCALE_PPM_MAX, -2**31), (GYRO_SCALE_PPM_MAX, -2**31), (-30000, 2**31 - 1)])
@example(rows=[(p, 1 << 20) for p in (-32768, 32767, 15625, -15625, 1, -1, 2, 3)])   # int16 ends, ties
@example(rows=[(30000, 2**31 - 2**28 * k) for k in range(0, 40)])       # turning through the wrap
def test_the_c_and_its_twin_agree_bit_for_bit(driver, rows):
    out = ctest.run(driver, commands=[f"{p} {h}" for p, h in rows])
    twin, last, unwrapped = [], 0, 0
    for p, h in rows:           # successive reads: the correction is of the heading unwrapped
        d = (h - last) & 0xFFFFFFFF
        unwrapped += d - (1 << 32) if d & 0x80000000 else d
        last = h
        twin.append((gyro_scale.scale_q20(p), gyro_scale.scaled(unwrapped, gyro_scale.scale_q20(p))))
    assert [tuple(map(int, line.split())) for line in out] == twin


@given(ppm=ppm_st, heading=st.integers(-2**30, 2**30))
@hsettings(max_examples=300)
def test_the_read_heading_is_the_scaled_one_to_a_step_of_the_factor(ppm, heading):
    k = gyro_scale.scale_q20(ppm)
    assert abs(k * 10**6 / 2**20 - ppm) <= 0.5 * 10**6 / 2**20 + 1e-9        # k rounds ppm·2^20/10^6
    got = gyro_scale.scaled(heading, k)
    exact = heading * (1 + ppm / 1e6)
    # the factor's rounding (< 0.48 ppm) and the floor of the correction (< 1 unit)
    assert abs(got - exact) <= abs(heading) * 0.48e-6 + 1


def test_the_scaled_heading_does_not_jump_where_the_raw_one_wraps(driver):
    """A robot turning one way for turns on end: the raw heading wraps at ±2^31; the scaled one
    moves on by the scaled step, wrapping with it, never by the correction of a whole 2^31."""
    step = 3 << 26
    raws = [((i * step + 2**31) % 2**32) - 2**31 for i in range(1, 200)]
    out = [int(line.split()[1]) for line in ctest.run(driver, commands=[f"30000 {h}" for h in raws])]
    k = gyro_scale.scale_q20(30000)
    for a, b in zip(out, out[1:]):
        d = (b - a) % 2**32
        assert abs(d - step * (1 + k / 2**20)) <= 1


def test_ppm_for_undoes_the_scale_in_force():
    # a gyro reading 1 % low: a 360° turn reads 356.4°; with +10101 ppm in force it reads 360°
    assert gyro_scale.ppm_for(360.0, 356.4, 0) == pytest.approx(10101.01, abs=0.01)
    assert gyro_scale.ppm_for(360.0, 360.0, 10101) == pytest.approx(10101, abs=1e-6)
    assert gyro_scale.ppm_for(360.0, 363.6, 0) < 0


def test_the_setting_is_in_a_build_with_imu_only():
    plain, sensors = robot_mod.load(DEFAULT_ROBOT), robot_mod.load(SENSORS)
    keys = [s.key for s in settings.schema(plain)]
    assert "imu.gyro_scale_ppm" not in keys
    # the ids of every other setting are the same in both builds; the gyro's comes after them
    by_id = {sp.setting.key: sp.id for sp in settings.specs(sensors)}
    assert {k: by_id[k] for k in keys} == {sp.setting.key: sp.id for sp in settings.specs(plain)}
    spec = next(sp for sp in settings.specs(sensors) if sp.setting.key == "imu.gyro_scale_ppm")
    assert spec.id == len(keys) and (spec.lo, spec.hi, spec.default) == (-30000, 30000, 0)
    assert settings.parse_value(spec, "+12000") == 12000
    for bad in ("30001", "-3e4.5", "nan", "x"):
        with pytest.raises(Exception, match="imu.gyro_scale_ppm"):
            settings.parse_value(spec, bad)
    # the generated table: the call only with [imu]
    src = render("settings_table.c.j2", **settings.settings_context(sensors, "r.toml"))
    assert "imu_set_scale_ppm(v[SETTING_IMU_GYRO_SCALE_PPM]);" in src and '#include "imu.h"' in src
    src = render("settings_table.c.j2", **settings.settings_context(plain, "r.toml"))
    assert "imu_set_scale_ppm" not in src and "imu.h" not in src
    # a record of the sensors robot holds one value more, and reads back
    values = [sp.default for sp in settings.specs(sensors)]
    values[spec.id] = -777
    assert settings.read_record(sensors, settings.record(sensors, values, seq=3)) == (3, values)
    assert settings.in_force(sensors, settings.record(sensors, values, 3) * 2)["imu.gyro_scale_ppm"] == -777


def test_the_robot_file_key_is_checked(tmp_path):
    text = SENSORS.read_text().replace("yaw_sign = 1", "yaw_sign = 1\ngyro_scale_ppm = 40000")
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(Exception, match="imu.gyro_scale_ppm"):
        robot_mod.load(bad)
    bad.write_text(text.replace("40000", "-1250"))
    assert robot_mod.load(bad).imu.gyro_scale_ppm == -1250


def test_the_version_line_of_a_sensors_build_parses():
    """A build with [imu] and [encoders] adds ` enc=` and ` imu=` to the version line: the host
    takes them (as numbers) and still wants every other field."""
    from omnigen.link import protocol
    line = ("version fw=0.1.0 tables=2 sched=3 config=2 ee=2 set=1 robot=zheng2013_sensors "
            "sha=69ad670937c9e865 id=F0CC8DA3C6697DFE enc=-12,7 imu=68,01,-655,574,0,0,1,-3,8216320")
    got = protocol.parse_fields(line, "version")
    assert got["enc"] == (-12, 7) and got["imu"] == (0x68, 0x01, -655, 574, 0, 0, 1, -3, 8216320)
    assert "imu" not in protocol.parse_fields(line.split(" enc=")[0], "version")
    for bad in (line.replace("id=F0CC8DA3C6697DFE ", ""), line + " imu=1", line.replace("enc=-12,7", "enc=a b")):
        with pytest.raises(ValueError):
            protocol.parse_fields(bad, "version")
    with pytest.raises(ValueError):               # a status line has no such field
        protocol.parse_fields("status enc=1,2", "status")


@given(read_deg=st.floats(45, 1080), sign=st.sampled_from((1, -1)), err=st.floats(-0.029, 0.029),
       ppm_now=ppm_st)
@hsettings(max_examples=300)
@example(read_deg=1080.0, sign=-1, err=0.029, ppm_now=-30000)
@example(read_deg=45.0, sign=1, err=-0.029, ppm_now=30000)
def test_the_ppm_calibrate_sets_makes_the_firmware_read_the_angle(read_deg, sign, err, ppm_now):
    """`calibrate gyro`'s arithmetic end to end: the firmware read a turn as `read_deg` with
    ppm_now in force, the true angle is err off it; the ppm it sets (relative to the one in force)
    makes the firmware's own read of the same integrated sum the true angle, to the ppm's rounding."""
    units = 256 * 50 * 131                         # LSB·tick/256 per degree at ±250 °/s
    k_now = gyro_scale.scale_q20(ppm_now)
    raw = round(sign * read_deg * units / (1 + k_now / 2**20))
    read = gyro_scale.scaled(raw, k_now) / units
    angle = read * (1 + err)
    new = round(gyro_scale.ppm_for(angle, read, ppm_now))
    if abs(new) > GYRO_SCALE_PPM_MAX:            # the command refuses it (tests/test_calibrate_gyro.py)
        return
    got = gyro_scale.scaled(raw, gyro_scale.scale_q20(new)) / units
    # the ppm's rounding (0.5 ppm), k's (0.48 ppm) and k_now's in the raw sum (0.48 ppm), plus a unit
    assert got == pytest.approx(angle, abs=abs(angle) * 1.5e-6 + 2 / units)


def test_config_save_robot_writes_the_scale_into_the_imu_table():
    from omnigen.model import robot_edit
    sensors = robot_mod.load(SENSORS)
    specs = settings.specs(sensors)
    values = {sp.id: sp.default for sp in specs if sp.available}
    spec = next(sp for sp in specs if sp.setting.key == "imu.gyro_scale_ppm")
    values[spec.id] = 20119
    text, written = robot_edit.save_settings(SENSORS.read_text(), str(SENSORS), values)
    assert written == {"imu.gyro_scale_ppm": 20119}
    imu = text[text.index("[imu]"):text.index("[encoders]")]
    assert "gyro_scale_ppm = 20119" in imu and "yaw_sign = 1" in imu
    assert robot_mod.parse(text, "r.toml").imu.gyro_scale_ppm == 20119


# ---- what a person types: every input refused with one line or taken ------------------------------
@given(text=st.text(max_size=12) | st.floats(allow_nan=True, allow_infinity=True).map(repr))
@hsettings(max_examples=150)
@example(text="")                 # Enter alone: the full turn offered
@example(text="-90")
@example(text="1e3")
@example(text="inf")
def test_the_angle_typed_is_taken_in_range_or_asked_again(text):
    from omnigen.commands import calibrate
    answers = iter([text, "360"])
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("builtins.input", lambda prompt="": next(answers))
        got = calibrate._ask_angle()
    try:
        value = float(text.strip()) if text.strip() else calibrate.GYRO_TURN_DEG
    except ValueError:
        value = None
    ok = value is not None and calibrate.GYRO_ANGLE_MIN_DEG <= abs(value) <= calibrate.GYRO_ANGLE_MAX_DEG
    assert got == (value if ok else 360.0)


@given(steps=st.lists(st.sampled_from(("servos", "directions", "motors", "ir", "gyro", "encoders", "x", "", " ir")),
                      max_size=4),
       robot=st.sampled_from(("zheng2013.toml", "zheng2013_sensors.toml")))
@hsettings(max_examples=40, deadline=None)
@example(steps=["gyro"], robot="zheng2013.toml")
@example(steps=[""], robot="zheng2013_sensors.toml")
def test_check_only_takes_the_steps_the_robot_file_has(steps, robot):
    """--only is checked before the port opens: a step that is not one, or a sensor step the robot
    file has no table for, is one error line; anything else gets as far as the port."""
    from conftest import assert_one_error_line, run_omnigen
    proc = run_omnigen("check", "--port", "/nonexistent", "--robot", REPO / "robots" / robot, "--only", ",".join(steps))
    names = [s.strip() for s in steps if s.strip()]
    sensors = robot == "zheng2013_sensors.toml"
    if not ",".join(steps).strip():                  # an empty value, as on every option
        assert_one_error_line(proc, "--only: empty")
    elif not names or any(n == "x" for n in names):
        assert_one_error_line(proc, "--only: not a step")
    elif not sensors and any(n in ("gyro", "encoders") for n in names):
        assert_one_error_line(proc, "--only:", "has no [")
    else:
        assert_one_error_line(proc, "/nonexistent", "no such port")
