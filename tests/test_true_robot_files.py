"""True-robot files (omnigen.model.true_robot, docs/sim.md) of any shape: every section and key,
unknown ones, any TOML value (integers beyond any float, NaN, dates, arrays, tables) in any of
them. parse() returns what the file states or raises one UserError line naming the file and the
key as the file spells it; nothing else. Found failures stay below as @examples."""
from __future__ import annotations

import datetime
import math
import re
from pathlib import Path

import pytest
import tomlkit
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from omnigen.errors import UserError
from omnigen.model import true_robot
from omnigen.model.chassis import MODULES, SIDES

PATH = "true.toml"
# every section and its keys, and keys nobody defined
KEYS = {"servo_offset_deg": MODULES, "servo_reversed": MODULES, "motor_gain": SIDES, "motor_reversed": MODULES,
        "battery": ("voltage_v",), **{s: tuple(k) for s, k in true_robot._DISTURBANCE_KEYS.items()}}
BIG = 10 ** 400                     # TOML's integers are unbounded in Python: beyond any float
VALUES = st.one_of(
    st.floats(0.001, 0.5), st.integers(1, 40),                    # within most keys' ranges
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**7, 10**7), st.sampled_from([BIG, -BIG, 2**64]),
    st.booleans(), st.text(max_size=8), st.sampled_from(["kinematic", "dynamic", "Dynamic"]),
    st.just(datetime.date(2026, 1, 1)), st.lists(st.integers(-2, 2), max_size=3),
    st.dictionaries(st.sampled_from(["a", "FL"]), st.integers(0, 2), max_size=2))


def _voltage(draw):
    """battery.voltage_v: a list of [t, V] pairs, often well formed, with any values in them."""
    n = draw(st.integers(0, 4))
    good = st.tuples(st.floats(0, 2e6), st.floats(-1, 70)).map(list)
    return draw(st.lists(good | st.lists(VALUES, max_size=3), min_size=n, max_size=n) | VALUES)


@st.composite
def true_robot_texts(draw) -> str:
    doc = tomlkit.document()
    if draw(st.booleans()):
        doc["seed"] = draw(st.integers(-1, 2**32) | VALUES)
    sections = st.sampled_from(list(KEYS))
    if draw(st.booleans()):
        sections |= st.sampled_from(["floor", "Gyro"])                  # sections nobody defined
    for name in draw(st.lists(sections, max_size=5, unique=True)):
        if draw(st.integers(0, 19)) == 0:
            doc[name] = draw(VALUES)                                    # a section that is no table
            continue
        table = tomlkit.table()
        keys = list(KEYS.get(name, ())) + (["x", "fl"] if draw(st.booleans()) else [])
        for key in draw(st.lists(st.sampled_from(keys or ["x"]), max_size=4, unique=True)):
            table[key] = _voltage(draw) if key == "voltage_v" else draw(VALUES)
        doc[name] = table
    return tomlkit.dumps(doc)


def _toml_key(msg: str) -> str:
    """The key an error line names: `true.toml: KEY: ...`."""
    return msg[len(PATH) + 2:].split(": ", 1)[0]


@settings(max_examples=400, deadline=None, database=None, suppress_health_check=list(HealthCheck))
@given(text=true_robot_texts())
# an integer too large for a float: an OverflowError (math.isfinite) instead of the range's line
@example(text=f"[gyro]\nbias_deg_s = {BIG}\n")
@example(text=f"[battery]\nvoltage_v = [[{BIG}, 12.0]]\n")
@example(text=f"[servo_offset_deg]\nFL = {-BIG}\n")
@example(text=f"seed = {BIG}\n[encoders]\ncounts_per_rev = {BIG}\n")
def test_any_true_robot_file_parses_or_names_its_key(text):
    try:
        true = true_robot.parse(text, PATH)
    except UserError as e:
        msg = str(e)
        assert "\n" not in msg and msg.startswith(f"{PATH}: ") and "(got " in msg and "expected " in msg, msg
        key = _toml_key(msg)
        section, _, rest = key.partition(".")
        event(f"error: {section}")
        if key == "(file)":
            return
        # the section (or seed) the file has, and the key within it as the file spells it
        data = tomlkit.parse(text).unwrap()
        assert section in data, (key, text)
        if rest:
            name = re.match(r"[^.\[]+", rest).group(0)
            assert isinstance(data[section], dict), (key, text)
            assert (name in data[section]) != msg.startswith(f"{PATH}: {key}: missing key"), (key, text)
        assert len(msg) < 600, msg                                       # a huge value is shortened
        return
    event("parsed")
    d = true.disturbance
    for v in (d.rolling_weight, d.side_slip_weight, d.mass_kg, d.inertia_kg_m2, d.stiffness_n, d.yaw_deg_s,
              d.gyro_bias_deg_s, d.gyro_noise_deg_s, d.gyro_scale_error, d.slip_fraction, d.slip_correlation_s):
        assert isinstance(v, float) and math.isfinite(v)
    assert d.tyre in true_robot.TYRES and 0 <= d.seed <= true_robot.SEED_MAX
    for m in MODULES:
        off = true.servo_offset_deg[m]
        assert off is None or abs(off) <= true_robot.OFFSET_MAX_DEG
    if true.battery is not None:
        assert list(true.battery.t_s) == sorted(set(true.battery.t_s))
        assert all(0 < v <= true_robot.BATTERY_MAX_V for v in true.battery.voltage_v)
    assert true_robot.describe(true)                                     # the report's line never fails


@pytest.mark.parametrize("text, fragments", [
    (f"[gyro]\nbias_deg_s = {BIG}\n", ("gyro.bias_deg_s: out of range", "(401 digits)", "<= 250")),
    (f"[yaw]\nrate_deg_s = {-BIG}\n", ("yaw.rate_deg_s: out of range", ">= -90")),
    (f"seed = {BIG}\n", ("seed: out of range", "<= 4294967295")),
])
def test_an_integer_beyond_a_float_is_out_of_range(text, fragments):
    with pytest.raises(UserError) as e:
        true_robot.parse(text, PATH)
    for f in fragments:
        assert f in str(e.value), str(e.value)


def test_a_byte_order_mark_first_is_not_content(tmp_path):
    """A file an editor saved with a UTF-8 byte-order mark was 'not valid TOML (Invalid statement
    at line 1, column 1)': the robot file and the true-robot file alike. It loads as without."""
    from omnigen.model import robot as robot_mod
    from omnigen.resources import default_robot
    true = tmp_path / "true.toml"
    true.write_bytes(b"\xef\xbb\xbf[yaw]\nrate_deg_s = 1.5\n")
    assert true_robot.load(true).disturbance.yaw_deg_s == 1.5
    plain = Path(default_robot()).read_bytes()
    robot = tmp_path / "robot.toml"
    robot.write_bytes(b"\xef\xbb\xbf" + plain)
    loaded, reference = robot_mod.load(robot), robot_mod.load(default_robot())
    assert loaded.sha256 == reference.sha256 and loaded.geometry == reference.geometry
