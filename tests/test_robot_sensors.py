"""The robot file's optional sensors: `[imu]` (an MPU-6050-class gyro on TWI) and `[encoders]`
(one quadrature encoder per side, x2 decoding), their pins checked against the part's
external-interrupt edge modes and TWI pins, and the flash budget that follows from them."""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, example, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st
from conftest import assert_one_error_line, robot_file_error as _error, run_omnigen

from omnigen import mcu, target
from omnigen.gen import wiring
from omnigen.dev.bench import target_rows
from omnigen.errors import UserError
from omnigen.gen.board import probe_pin
from omnigen.model import identity
from omnigen.model.boards import MEGA2560
from omnigen.model.robot import SCHEMA, load, parse
from omnigen.run.toolchain import Footprint

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "robots" / "zheng2013.toml"
MEGA = REPO / "robots" / "mega2560.toml"
SENSORS = REPO / "robots" / "zheng2013_sensors.toml"
IMU = '[imu]\naddress = 0x68\n'
ENC = '[encoders]\nleft_a = "{la}"\nleft_b = "{lb}"\nright_a = "{ra}"\nright_b = "{rb}"\ncounts_per_rev = 1410\n'


def _paper_with(*tables: str, text: str | None = None) -> str:
    """The paper robot (or `text`) with TOML tables appended after its last table ([mcu])."""
    return (text if text is not None else PAPER.read_text(encoding="utf-8")) + "\n" + "\n".join(tables)


def _enc(la="PE5", lb="PC4", ra="PE6", rb="PC5") -> str:
    return ENC.format(la=la, lb=lb, ra=ra, rb=rb)


# ---- absent: today's robot ------------------------------------------------------------------------
def test_without_the_tables_the_robot_has_no_sensors_and_keeps_its_plan_id():
    paper, sensors = load(PAPER), load(SENSORS)
    assert paper.imu is None and paper.encoders is None and not paper.has_sensors
    assert paper.sensor_pins() == {}
    assert sensors.has_sensors
    # the sensors are not plan parameters: the same robot with them plans the same schedules
    assert identity.canonical(sensors) == identity.canonical(paper)
    assert identity.plan_id(sensors) == identity.plan_id(paper)


def test_the_example_robot_loads_with_both_tables():
    r = load(SENSORS)
    assert (r.imu.address, r.imu.sample_rate_hz, r.imu.full_scale_deg_s, r.imu.yaw_axis, r.imu.yaw_sign) == \
        (0x68, 200, 250, "z", 1)
    assert (r.imu.smplrt_div, r.imu.fs_sel, r.imu.lsb_per_deg_s) == (4, 0, 131.0)
    e = r.encoders
    assert (e.left.a.name, e.left.b.name, e.left.int_n) == ("PE5", "PC4", 5)
    assert (e.right.a.name, e.right.b.name, e.right.int_n) == ("PE6", "PC5", 6)
    assert e.counts_per_rev == 1410 and not e.left.reversed and not e.right.reversed
    assert r.sensor_pins() == {"PD0": "imu SCL", "PD1": "imu SDA", "PE5": "encoders.left_a",
                               "PC4": "encoders.left_b", "PE6": "encoders.right_a", "PC5": "encoders.right_b"}


def test_imu_defaults_and_register_values():
    r = parse(_paper_with("[imu]\n"), "r.toml")
    assert (r.imu.address, r.imu.sample_rate_hz, r.imu.full_scale_deg_s, r.imu.yaw_axis, r.imu.yaw_sign) == \
        (0x68, 200, 250, "z", 1)
    for fs, sel in ((250, 0), (500, 1), (1000, 2), (2000, 3)):
        imu = parse(_paper_with(f"[imu]\nfull_scale_deg_s = {fs}\nsample_rate_hz = 1000\n"), "r.toml").imu
        assert imu.fs_sel == sel and imu.lsb_per_deg_s == 131.0 / 2 ** sel and imu.smplrt_div == 0
    # every allowed rate is exactly 1 kHz / (1 + SMPLRT_DIV)
    for rate in SCHEMA["imu"]["sample_rate_hz"].choices:
        imu = parse(_paper_with(f"[imu]\nsample_rate_hz = {rate}\n"), "r.toml").imu
        assert 1000 / (1 + imu.smplrt_div) == rate and 0 <= imu.smplrt_div <= 255


# ---- bad values: one line naming key, value, fix --------------------------------------------------
@pytest.mark.parametrize("table, fragments", [
    ("[imu]\naddress = 0x70\n", ("imu.address", "0x70", "0x68", "0x69")),
    ("[imu]\naddress = \"0x68\"\n", ("imu.address", "wrong type", "an integer")),
    ("[imu]\nsample_rate_hz = 300\n", ("imu.sample_rate_hz", "300", "200")),
    ("[imu]\nfull_scale_deg_s = 250.0\n", ("imu.full_scale_deg_s", "wrong type")),
    ("[imu]\nyaw_axis = \"w\"\n", ("imu.yaw_axis", "'w'", "one of x, y, z")),
    ("[imu]\nyaw_sign = 0\n", ("imu.yaw_sign", "got 0", "1, -1")),
    ("[imu]\nyaw_sign = true\n", ("imu.yaw_sign", "wrong type")),
    ("[imu]\nbus = 1\n", ("imu.bus", "unknown key", "address")),
    ("imu = 3\n", ("imu", "wrong type", "[imu]")),
    ('[encoders]\nleft_a = "PE5"\n', ("encoders.left_b", "missing key")),
    (_enc().replace("1410", "1"), ("encoders.counts_per_rev", ">= 2")),
    (_enc().replace("1410", "70000"), ("encoders.counts_per_rev", "<= 65535")),
    (_enc() + "left_reversed = 1\n", ("encoders.left_reversed", "true or false")),
    # loaded and generated, exit 0; only `omnigen sim` refused it, naming no file
    (_enc().replace("1410", "65535"), ("encoders.counts_per_rev: too fine for the firmware to count",
                                       "69535 counts a second", "at most 3769")),
    (_enc().replace("1410", "3770"), ("encoders.counts_per_rev: too fine", "at most 4000")),
])
def test_a_bad_sensor_value_is_one_error_line(table, fragments):
    text = _paper_with(table) if not table.startswith("imu =") else table + PAPER.read_text()
    msg = _error(text)
    for f in fragments:
        assert f in msg, msg


def test_channel_a_needs_an_any_edge_interrupt_on_the_atmega128():
    for pin in ("PD0", "PD1", "PD2", "PD3"):        # INT0..3: one edge only on the ATmega128
        msg = _error(_paper_with(_enc(la=pin)))
        assert f"encoders.left_a: INT{pin[-1]} senses one edge only" in msg and f"got {pin}" in msg
        assert "PE5 = INT5" in msg and "PE7 = INT7" in msg, msg
    msg = _error(_paper_with(_enc(ra="PC6")))
    assert "encoders.right_a: not an external interrupt pin (got PC6" in msg
    for la in ("PE5", "PE6", "PE7"):
        ra = "PE7" if la != "PE7" else "PE5"
        r = parse(_paper_with(_enc(la=la, ra=ra)), "r.toml")
        assert r.encoders.left.int_n == int(la[-1])


def test_channel_a_on_int0_to_3_and_header_names_on_the_mega():
    mega = MEGA.read_text(encoding="utf-8")
    r = parse(_paper_with(_enc(la="D19", lb="D30", ra="D18", rb="D31"), text=mega), "m.toml")
    assert (r.encoders.left.a.name, r.encoders.left.int_n, r.encoders.right.a.name, r.encoders.right.int_n) == \
        ("PD2", 2, "PD3", 3)
    assert (r.encoders.left.b.name, r.encoders.right.b.name) == ("PC7", "PC6")
    # INT0/INT1 are the TWI pins: free for an encoder without [imu], not with it
    r = parse(_paper_with(_enc(la="D21", lb="D30", ra="D20", rb="D31"), text=mega), "m.toml")
    assert (r.encoders.left.int_n, r.encoders.right.int_n) == (0, 1)
    msg = _error(_paper_with(IMU, _enc(la="D21", lb="D30", ra="D3", rb="D31"), text=mega))
    assert "encoders.left_a: reserved for the TWI bus's SCL, which [imu] uses (got PD0 (D21)" in msg
    msg = _error(_paper_with(_enc(la="D2", lb="D30", ra="D3", rb="D31"), text=mega))
    assert "encoders.left_a: already used by pins.servo_RR (got PE4 (D2)" in msg
    msg = _error(_paper_with(_enc(la="D99", lb="D30", ra="D3", rb="D31"), text=mega))
    assert "encoders.left_a: not a pin of the Arduino Mega 2560 (got 'D99'" in msg
    msg = _error(_paper_with(_enc(la="D3", lb="D30", ra="D3", rb="D31"), text=mega))
    assert "encoders.right_a: already used by encoders.left_a (got PE5 (D3)" in msg


def test_twi_pins_are_the_gyros_while_imu_is_there():
    text = PAPER.read_text(encoding="utf-8").replace('dir_FL = "PC0"', 'dir_FL = "PD1"')
    assert parse(text, "r.toml").pins.dir["FL"].name == "PD1"        # free without [imu]
    msg = _error(_paper_with(IMU, text=text))
    assert "pins.dir_FL: reserved for the TWI bus's SDA, which [imu] uses (got PD1" in msg and "or no [imu]" in msg
    msg = _error(_paper_with(IMU, _enc(lb="PD0")))
    assert "encoders.left_b: reserved for the TWI bus's SCL" in msg
    assert parse(_paper_with(_enc(lb="PD0")), "r.toml").encoders.left.b.name == "PD0"
    assert mcu.part("atmega128").twi_pins == mcu.part("atmega2560").twi_pins == ("PD0", "PD1")


def test_no_encoder_pin_twice_or_on_the_serial_link_or_the_battery():
    assert "encoders.left_b: already used by pins.dir_FL (got PC0" in _error(_paper_with(_enc(lb="PC0")))
    assert "encoders.right_b: already used by encoders.left_b (got PC4" in _error(_paper_with(_enc(rb="PC4")))
    assert "encoders.right_b: reserved for USART0" in _error(_paper_with(_enc(rb="PE0")))
    msg = _error(_paper_with('[battery]\npin = "PF2"\n', _enc(rb="PF2")))
    assert "encoders.right_b: already used by battery.pin (got PF2" in msg
    assert "encoders.left_a: not a pin of the ATmega128" in _error(_paper_with(_enc(la="PH1")))


def test_the_tick_probe_and_wiring_leave_the_sensor_pins_alone():
    r = parse(_paper_with(IMU, _enc(lb="PD7", rb="PD6")), "r.toml")
    assert probe_pin(r)["pin"] == "PD5"
    assert probe_pin(load(PAPER))["pin"] == "PD7"
    rows = {row["signal"]: row for row in wiring.rows(load(SENSORS))}
    assert (rows["gyro SCL"]["pin"], rows["gyro SDA"]["pin"]) == ("PD0", "PD1")
    assert rows["encoder left A"]["pin"] == "PE5" and rows["encoder left A"]["drives"] == "INT5, any edge"
    assert rows["encoder right B"]["pin"] == "PC5"
    assert not any(k.startswith(("gyro", "encoder")) for k in (row["signal"] for row in wiring.rows(load(PAPER))))


def test_omnigen_wiring_shows_the_sensor_pins_with_the_megas_names(tmp_path):
    proc = run_omnigen("wiring", "--robot", SENSORS)
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"^gyro SDA +PD1 +TWI SDA \(gyro at 0x68\)$", proc.stdout, re.M), proc.stdout
    assert re.search(r"^encoder right A +PE6 +INT6, any edge$", proc.stdout, re.M), proc.stdout
    mega = tmp_path / "m.toml"
    mega.write_text(_paper_with(IMU, _enc(la="D19", lb="D30", ra="D18", rb="D31"), text=MEGA.read_text()))
    proc = run_omnigen("wiring", "--robot", mega, "--json")
    assert proc.returncode == 0, proc.stderr
    rows = {r["signal"]: r for r in json.loads(proc.stdout)["pins"]}
    assert (rows["gyro SCL"]["pin"], rows["gyro SCL"]["header"]) == ("PD0", "D21")
    assert (rows["encoder left A"]["pin"], rows["encoder left A"]["header"]) == ("PD2", "D19")
    bad = tmp_path / "bad.toml"
    bad.write_text(_paper_with(_enc(la="PD2")))
    assert_one_error_line(run_omnigen("wiring", "--robot", bad), "encoders.left_a", "PD2", "any-edge")


# ---- the flash budget --------------------------------------------------------------------------------
def test_the_flash_budget_is_a_function_of_the_sensors():
    assert target.flash_budget_bytes() == target.flash_budget_bytes(False) == 32 * 1024 == target.FLASH_BUDGET_BYTES
    assert target.flash_budget_bytes(True) == 40 * 1024
    assert target.flash_budget_bytes(load(SENSORS).has_sensors) == 40 * 1024
    assert target.flash_budget_bytes(load(PAPER).has_sensors) == 32 * 1024
    fp = dict(flash=36 * 1024, schedule=0, ram=1000, stack=100)
    assert Footprint(**fp).over_budget() == [f"flash {36 * 1024} B (the built-in schedule apart) is over the "
                                            f"{32 * 1024} B budget"]
    assert Footprint(**fp, flash_budget=target.flash_budget_bytes(True)).over_budget() == []
    assert Footprint(**{**fp, "flash": 41 * 1024}, flash_budget=target.flash_budget_bytes(True)).over_budget()
    bench = {"flash_bytes": 36 * 1024}
    row = next(r for r in target_rows(bench, None) if r[0] == "flash_bytes")
    assert row[2:] == (f"<= {32 * 1024} B", "MISSED")
    row = next(r for r in target_rows(bench, None, target.flash_budget_bytes(True)) if r[0] == "flash_bytes")
    assert row[2:] == (f"<= {40 * 1024} B", "met")


# ---- the whole input space ---------------------------------------------------------------------------
def _pin_names() -> list[str]:
    names = {f"P{p}{b}" for part in mcu.parts() for p, n in part.ports.items() for b in range(n)}
    names |= set(MEGA2560.pins) | {"PH9", "PI0", "D70", "A16", "", "pe5", "INT5"}
    return sorted(names)


_VALUES = st.one_of(st.integers(-2 ** 70, 2 ** 70), st.floats(allow_nan=True), st.booleans(),
                    st.text(max_size=6), st.lists(st.integers(), max_size=2))


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if value != value else ("inf" if value == float("inf") else
                                             "-inf" if value == float("-inf") else repr(value))
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    return json.dumps(value)


def _mostly(draw, good: list, bad=_VALUES):
    """A value from `good` nine times in ten, else anything (most files are nearly right)."""
    return draw(st.sampled_from(good)) if draw(st.integers(0, 9)) else draw(bad)


@st.composite
def _imu(draw) -> dict:
    out = {}
    for key, k in SCHEMA["imu"].items():
        if draw(st.booleans()):
            out[key] = _mostly(draw, list(k.choices) if k.choices else [0x68, 0x69])
    return out


@st.composite
def _encoders(draw, part: str) -> dict:
    out = {}
    pins = _pin_names()
    p = mcu.part(part)
    # the part's any-edge pins, as port or header names, and free pins for B
    edge = [e.pin for e in p.any_edge_ints()] + [n for n, q in MEGA2560.pins.items()
                                                 if part == "atmega2560" and p.ext_int(q) in p.any_edge_ints()]
    free = [f"P{port}{b}" for port in "CDFG" for b in range(4, 8) if p.is_pin(f"P{port}{b}")]
    for key, k in SCHEMA["encoders"].items():
        if draw(st.integers(0, 19)) == 0:
            continue                                     # a key left out: required or defaulted
        if k.pin:
            out[key] = _mostly(draw, edge if key.endswith("_a") else free, st.sampled_from(pins) | _VALUES)
        elif k.type is int:
            out[key] = _mostly(draw, [2, 100, 1410, 65535], st.integers(-5, 70000) | _VALUES)
        else:
            out[key] = _mostly(draw, [True, False])
    return out


def _table(name: str, keys: dict) -> str:
    return f"[{name}]\n" + "".join(f"{k} = {_toml(v)}\n" for k, v in keys.items())


@hsettings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=st.sampled_from(mcu.names()).flatmap(lambda p: st.tuples(st.just(p), st.none() | _encoders(p))),
       imu=st.none() | _imu())
@example(case=("atmega128", {"left_a": "PD2", "left_b": "PC4", "right_a": "PE6", "right_b": "PC5",
                             "counts_per_rev": 100}), imu={})
@example(case=("atmega2560", {"left_a": "D21", "left_b": "D30", "right_a": "D3", "right_b": "D31",
                              "counts_per_rev": 100}), imu={"address": 0x69})
@example(case=("atmega2560", {"left_a": "PE6", "left_b": "PK0", "right_a": "PE7", "right_b": "A9",
                              "counts_per_rev": 2}), imu=None)
def test_any_sensor_tables_load_or_give_one_error_line(case, imu):
    part, enc = case
    base = (PAPER if part == "atmega128" else MEGA).read_text(encoding="utf-8")
    tables = [t for t in (imu is not None and _table("imu", imu), enc is not None and _table("encoders", enc)) if t]
    text = _paper_with(*tables, text=base)
    try:
        r = parse(text, "r.toml")
    except UserError as e:
        msg = str(e)
        assert msg.startswith("r.toml: ") and "\n" not in msg and "(got " in msg and "expected " in msg, msg
        assert re.match(r"r\.toml: ((imu|encoders|pins|battery)(\.\w+)?|\(file\)): ", msg), msg
        event("error")
        return
    event("loaded")
    assert (r.imu is None) == (imu is None) and (r.encoders is None) == (enc is None)
    used = [p.name for p in (*r.pins.servo.values(), *r.pins.dir.values(), *r.pins.ir.values(),
                             r.pins.motor_left, r.pins.motor_right)]
    sensor = list(r.sensor_pins())
    assert len(set(used + sensor)) == len(used) + len(sensor)     # no pin twice
    p = mcu.part(part)
    assert not set(sensor) & set(p.uart0_pins)
    if r.imu is not None:
        assert set(p.twi_pins) <= set(sensor) and r.imu.address in (0x68, 0x69)
    if r.encoders is not None:
        for side in (r.encoders.left, r.encoders.right):
            assert "any" in p.ext_int(side.a.name).modes and p.ext_int(side.a.name).n == side.int_n
        assert 2 <= r.encoders.counts_per_rev <= 65535


@pytest.mark.parametrize("table", [_table("imu", {"address": 0x6A}), _enc(la="PD3"), _enc(rb="PE1"),
                                   _table("encoders", {"left_a": "PE5"})])
def test_through_the_cli_a_bad_sensor_table_exits_2_with_one_line(tmp_path, table):
    bad = tmp_path / "bad.toml"
    bad.write_text(_paper_with(table))
    for cmd in (("wiring",), ("angles", "--radius-mm", "500")):
        assert_one_error_line(run_omnigen(*cmd, "--robot", bad), str(bad))


@hsettings(max_examples=40, deadline=None)
@given(cpr=st.integers(2, 65535), speed=st.floats(1.0, 540.0))
@example(cpr=3769, speed=200.0)
@example(cpr=65535, speed=200.0)
def test_an_encoder_loads_only_as_fine_as_the_firmware_counts(cpr, speed):
    """At the wheel limit the firmware keeps, a file's encoder brings edges no closer than its
    handler counts (target.ENCODER_MIN_EDGE_CYCLES), or the file is refused naming the key."""
    text = _paper_with(_enc().replace("1410", str(cpr))).replace(
        "max_wheel_speed_mm_s = 200.0", f"max_wheel_speed_mm_s = {speed!r}")
    try:
        r = parse(text, "r.toml")
    except UserError as e:
        assert str(e).startswith("r.toml: encoders.counts_per_rev: "), str(e)
        return
    per_s = r.motor.max_wheel_speed_mm_s * cpr / (2 * math.pi * r.geometry.wheel_radius_mm)
    assert per_s * target.ENCODER_MIN_EDGE_CYCLES <= target.F_CPU_HZ
