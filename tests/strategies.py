"""Hypothesis strategies over the whole input space of `schedule`/`generate`: robot files drawn
from omnigen.model.robot.SCHEMA (every key within the range the loader accepts, often at its ends)
and paths of every kind the CLI takes, as the argv a user types.

The ranges come from the schema itself (Key.lo/hi/lo_open/choices): a key added there is drawn
here without an edit. Only what the loader checks across keys (straight ahead within
servo.max_deg, the pulse limits around the centre, trims within the trim range, a battery's
cut-off below its nominal voltage) is composed so most drawn robots load; the rest of the
time a drawn robot is refused, which is an outcome the properties check too.
"""
from __future__ import annotations

import math

from hypothesis import strategies as st

from omnigen.model.chassis import MODULES
from omnigen.model.robot import SCHEMA, Key, Optional

# ---- numbers within a key's range ---------------------------------------------------------------------


def _bounds(spec: Key):
    lo = -1e9 if spec.lo is None else spec.lo
    hi = 1e9 if spec.hi is None else spec.hi
    return lo, hi


def _near(x: float, lo: float, hi: float, up: bool) -> float:
    """A value just inside an end of the range."""
    step = max(abs(x) * 1e-6, 1e-9)
    return min(hi, max(lo, x + step if up else x - step))


def number(spec: Key, lo: float | None = None, hi: float | None = None):
    """A value of the key: anywhere in [lo, hi] (the schema's, or a narrower one), log-uniform
    over wide positive ranges, and now and then at an end, just inside one, or the default."""
    if spec.choices is not None:
        return st.sampled_from(spec.choices)
    s_lo, s_hi = _bounds(spec)
    lo = s_lo if lo is None else max(lo, s_lo)
    hi = s_hi if hi is None else min(hi, s_hi)
    open_lo = spec.lo_open and lo == s_lo
    if spec.type is int:
        ilo, ihi = math.ceil(lo + (1 if open_lo else 0)), math.floor(hi)
        return st.one_of(st.integers(ilo, ihi), st.sampled_from([ilo, ihi]))
    ends = [_near(lo, lo, hi, True) if open_lo else lo, _near(lo, lo, hi, True), _near(hi, lo, hi, False), hi]
    if spec.default is not None and isinstance(spec.default, float) and lo <= spec.default <= hi:
        ends.append(spec.default)
    options = [st.floats(lo, hi, exclude_min=open_lo, allow_nan=False, allow_infinity=False),
               st.sampled_from([e for e in ends if not (open_lo and e <= lo)] or [hi])]
    if lo >= 0 and hi > 100 * max(lo, 1e-3):
        a = math.log(max(lo, 1e-3))
        options.append(st.floats(a, math.log(hi)).map(lambda e: min(hi, max(lo, math.exp(e))))
                       .filter(lambda v: not (open_lo and v <= lo)))
    return st.one_of(*options)


def _key(table: str, key: str) -> Key:
    return SCHEMA[table][key]


# ---- robots -------------------------------------------------------------------------------------------
def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float):
        return repr(value)
    return str(value)


# Real robots' required values: a plausible robot is one of them, every key moved by up to a
# factor of PLAUSIBLE either way (within the schema's range)
BASES = ({"pivot_distance_mm": 92.0, "pivot_angle_deg": 49.0, "link_mm": 75.0, "max_deg": 36.0},
         {"pivot_distance_mm": 250.0, "pivot_angle_deg": 53.13, "link_mm": 40.0, "max_deg": 45.0},
         {"pivot_distance_mm": 120.0, "pivot_angle_deg": 40.0, "link_mm": 55.0, "max_deg": 40.0})
PLAUSIBLE = 1.6


@st.composite
def robot_tables(draw, plausible: bool = False) -> dict:
    """{table: {key: value}} of a robot file: every numeric, boolean and choice key of the
    schema drawn (or left to its default), the geometry and servo composed to load. plausible:
    near a real robot (BASES, the schema's defaults), else anywhere in the schema's ranges."""
    keep_default = lambda: draw(st.integers(0, 3)) == 0           # noqa: E731
    base = draw(st.sampled_from(BASES))

    def value(spec, key=None, lo=None, hi=None):
        x = base.get(key, spec.default) if plausible else None
        if isinstance(x, (int, float)) and not isinstance(x, bool) and spec.choices is None and x > 0:
            lo = x / PLAUSIBLE if lo is None else max(lo, x / PLAUSIBLE)
            hi = x * PLAUSIBLE if hi is None else min(hi, x * PLAUSIBLE)
            if lo >= hi:
                lo, hi = None, None
        return draw(number(spec, lo, hi))

    out: dict = {"name": draw(st.from_regex(r"[A-Za-z0-9_.-]{1,32}", fullmatch=True))}
    # geometry: straight ahead (servo = ∠CDF - (90° - ∠BAC)) within ±max_deg, ∠CDF in its range
    geo = {k: value(_key("geometry", k), k) for k in ("pivot_distance_mm", "pivot_angle_deg", "link_mm")}
    max_deg = value(_key("servo", "max_deg"), "max_deg")
    lw = _key("geometry", "link_wheel_angle_deg")
    lo = max(lw.lo, 90.0 - geo["pivot_angle_deg"] - 0.98 * max_deg)
    hi = min(lw.hi, 90.0 - geo["pivot_angle_deg"] + 0.98 * max_deg)
    geo["link_wheel_angle_deg"] = value(lw, None, lo, hi) if lo < hi else value(lw)
    for k in ("wheel_radius_mm", "wheel_width_mm"):
        if not keep_default():
            geo[k] = value(_key("geometry", k))
    out["geometry"] = geo
    # servo: the centre, then the clamps either side of it, the slope
    servo = {"max_deg": max_deg}
    centre = value(_key("servo", "center_pulse_us"))
    servo["center_pulse_us"] = centre
    servo["pulse_min_us"] = value(_key("servo", "pulse_min_us"), hi=centre - 1)
    servo["pulse_max_us"] = value(_key("servo", "pulse_max_us"), lo=centre + 1, hi=19000)
    for k, spec in SCHEMA["servo"].items():
        if k not in servo and not keep_default():
            servo[k] = value(spec)
    out["servo"] = servo
    trim_range = servo.get("trim_range_us", SCHEMA["servo"]["trim_range_us"].default)
    modules = {}
    for m in MODULES:
        mod = {}
        for k, spec in SCHEMA["modules"][m].items():
            if keep_default():
                continue
            if k == "trim_us":
                mod[k] = draw(number(spec, -trim_range, trim_range))
            else:
                mod[k] = draw(st.booleans())
        modules[m] = mod
    out["modules"] = modules
    for table in ("motor", "drive", "ir", "mcu"):
        t = {}
        for k, spec in SCHEMA[table].items():
            if (table, k) == ("mcu", "part"):
                continue        # not drawn: a random robot is an ATmega128 (the other parts' cases are explicit)
            if keep_default():
                continue
            t[k] = draw(st.booleans()) if spec.type is bool else value(spec)
        if table == "motor":
            # composed to load: a wheel's limit (drawn or its default) within what full duty drives it at
            full = t.get("full_duty_speed_mm_s", SCHEMA["motor"]["full_duty_speed_mm_s"].default)
            spec = SCHEMA["motor"]["max_wheel_speed_mm_s"]
            if t.get("max_wheel_speed_mm_s", spec.default) > full and (spec.lo is None or spec.lo < full):
                t["max_wheel_speed_mm_s"] = value(spec, "max_wheel_speed_mm_s", hi=full)
        out[table] = t
    if draw(st.booleans()):
        b = SCHEMA["battery"]
        assert isinstance(b, Optional)
        nominal = draw(number(b["nominal_v"]))
        out["battery"] = {"pin": draw(st.sampled_from([f"PF{i}" for i in range(8)])),
                          "divider": draw(number(b["divider"])), "nominal_v": nominal,
                          "cutoff_v": draw(number(b["cutoff_v"], hi=nominal * 0.99)),
                          "compensate": draw(st.booleans())}
    return out


def robot_text(tables: dict) -> str:
    lines = [f"name = {_toml(tables['name'])}"]
    for table, keys in tables.items():
        if table == "name":
            continue
        if table == "modules":
            for m, mod in keys.items():
                if mod:
                    lines.append(f"[modules.{m}]")
                    lines += [f"{k} = {_toml(v)}" for k, v in mod.items()]
            continue
        lines.append(f"[{table}]")
        lines += [f"{k} = {_toml(v)}" for k, v in keys.items()]
    return "\n".join(lines) + "\n"


robots = st.one_of(robot_tables(plausible=True), robot_tables()).map(robot_text)


# ---- paths --------------------------------------------------------------------------------------------
def _f(x: float) -> str:
    return repr(float(x))


scales = st.one_of(st.floats(0.002, 0.05), st.floats(0.05, 3.0), st.floats(3.0, 30.0))


@st.composite
def waypoints(draw, scale: float) -> list[tuple[float, float]]:
    """2..60 CSV waypoints: a random walk, a polyline with sharp corners, a hairpin, a zig-zag."""
    kind = draw(st.sampled_from(("walk", "corners", "hairpin", "zigzag")))
    n = draw(st.integers(2, 60))
    pts = [(0.0, 0.0)]
    if kind == "hairpin":
        length = draw(st.floats(100, 5000)) * scale
        width = draw(st.floats(20, 1500)) * scale
        k = max(1, n // 2 - 1)
        xs = [length * i / k for i in range(k + 1)]
        pts = [(x, 0.0) for x in xs] + [(length + 0.4 * width, 0.5 * width)] + [(x, width) for x in xs[::-1]]
    else:
        heading = 0.0
        for _ in range(n - 1):
            step = draw(st.floats(20, 800)) * scale
            if kind == "walk":
                heading += draw(st.floats(-1.2, 1.2))
            elif kind == "corners":
                heading += draw(st.sampled_from([0.0, math.pi / 2, -math.pi / 2, 2.4, -2.4]))
            else:
                heading = (1 if len(pts) % 2 else -1) * draw(st.floats(0.3, 1.4))
            x, y = pts[-1]
            pts.append((x + step * math.cos(heading), y + step * math.sin(heading)))
    out = []
    for x, y in pts:
        p = (round(x, 3), round(y, 3))
        if not out or p != out[-1]:
            out.append(p)
    return out


@st.composite
def path_args(draw) -> tuple[list[str], list | None]:
    """(argv of the path options, CSV waypoints or None): the argv names the CSV as {csv};
    any of them driven the other way now and then (--reverse)."""
    argv, pts = draw(_path_args())
    return (argv + ["--reverse"] if draw(st.integers(0, 4)) == 0 else argv), pts


@st.composite
def _path_args(draw) -> tuple[list[str], list | None]:
    scale = draw(scales)
    kind = draw(st.sampled_from(("spiral", "circle", "line", "figure8", "lane", "y", "parametric", "polar",
                                 "ellipse", "csv")))
    if kind == "spiral":
        return ["--spiral", "--spacing-mm", _f(draw(st.floats(50, 600)) * scale),
                "--turns", _f(draw(st.floats(0.3, 4)))], None
    if kind == "circle":
        return ["--circle-mm", _f(draw(st.sampled_from([1, -1])) * draw(st.floats(30, 3000)) * scale)], None
    if kind == "line":
        return ["--line-mm", _f(draw(st.floats(10, 5000)) * scale)], None
    if kind == "figure8":
        return ["--figure8-mm", _f(draw(st.floats(30, 2000)) * scale)], None
    if kind == "lane":
        return ["--lane-change-mm", _f(draw(st.floats(-800, 800)) * scale),
                "--length-mm", _f(draw(st.floats(50, 5000)) * scale)], None
    if kind == "y":
        a, b = draw(st.floats(-500, 500)) * scale, draw(st.floats(30, 1000)) * scale
        span = draw(st.floats(50, 4000)) * scale
        return ["--y", f"{a!r}*sin(x/{b!r})", "--x-range", f"0:{span!r}"], None
    if kind == "parametric":
        a, b = draw(st.floats(50, 2000)) * scale, draw(st.floats(50, 2000)) * scale
        return ["--x", f"{a!r}*t", "--y", f"{b!r}*t*t", "--t-range", f"0:{draw(st.floats(0.2, 3))!r}"], None
    if kind == "polar":
        a, k = draw(st.floats(50, 1500)) * scale, draw(st.integers(2, 5))
        return ["--r", f"{a!r}*cos({k}*theta)", "--theta-range", "0:pi"], None
    if kind == "ellipse":
        a, b = draw(st.floats(30, 2000)) * scale, draw(st.floats(30, 2000)) * scale
        return ["--x", f"{a!r}*cos(t)", "--y", f"{b!r}*sin(t)", "--t-range", "0:2*pi"], None
    pts = draw(waypoints(scale))
    args = ["--csv", "{csv}"]
    corners = draw(st.sampled_from(("default", "spline", "fillet", "clothoid")))
    if corners != "default":
        args += ["--corners", corners]
    if corners in ("fillet", "clothoid"):
        if draw(st.booleans()):
            args += ["--corner-radius-mm", _f(draw(st.floats(50, 3000)) * max(scale, 0.1))]
    elif draw(st.integers(0, 3)) == 0:
        args += ["--smoothing-mm", _f(draw(st.floats(0, 20)) * scale)]
    return args, pts
