"""Path options nobody had tried: radii of 1e-20 mm, numbers beyond a double, powers sympy
would compute exactly for minutes, complex constants, expressions of 100,000 characters. Each
is one error line naming the option, or a path; a random expression of the same pieces too."""
from __future__ import annotations

import time

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from conftest import assert_one_error_line, run_omnigen
from omnigen.errors import UserError
from omnigen.plan import paths


@pytest.mark.parametrize("args, fragment", [
    # the track planner's window overflowed (OverflowError) and divided by zero (5e-324)
    (("--circle-mm", "1e-20"), "--circle-mm: the path is too short to schedule"),
    (("--circle-mm", "5e-324"), "--circle-mm: the path is too short to schedule"),
    # "the schedule leaves the format's range (no segments; expected ... a larger --tolerance-mm)"
    (("--line-mm", "0.05"), "--line-mm: the path is too short to schedule (got 0.05 mm"),
    # a RuntimeWarning of numpy's overflow before the error line
    (("--spiral", "--spacing-mm", "1e300"), "--spacing-mm: the path is 7.891e+298 m long"),
    (("--r", "1e300", "--theta-range", "0:1"), "--r: the path is 1e+297 m long"),
    # sympy computed 10^(10^10) exactly: the command hung
    (("--y", "10^10^10", "--x-range", "0:100"), "--y: a number beyond a double's range"),
    (("--y", "10^-10^10", "--x-range", "0:100"), "--y: a number beyond a double's range"),
    (("--y", "x", "--x-range", "0:9^9^9^9"), "--x-range: a number beyond a double's range"),
    # numpy's value was complex: float() raised TypeError (a traceback)
    (("--y", "(-8)^(1/3)*x", "--x-range", "0:1000"), "--y: not a real number at x = 0"),
    # the error line echoed all 100,000 characters
    (("--y", "x" * 100_000, "--x-range", "0:100"), "(got 100000 characters;"),
    # Python's conditional parsed: the curve was x, exit 0
    (("--y", "x if x else 1", "--x-range", "0:10"), "--y: cannot parse 'x if x else 1' (got the Python word 'if'"),
    (("--y", "x or 1", "--x-range", "0:10"), "(got the Python word 'or'"),
    # far longer than the samples resolve: "the curve has a cusp ... near theta = 0" (a spiral of
    # 1e9 turns sampled at one angle each 25,000 turns), "not continuous near theta = 12.5"
    (("--spiral", "--turns", "1e9"), "--turns: the path is 8.184e+17 m long"),
    (("--spiral", "--turns", "1e300"), "--turns: the path is inf m long"),        # was "has no length"
    (("--r", "1000", "--theta-range", "0:1e6"), "--r: the path is 1e+06 m long"),
    (("--x", "1000*cos(t)", "--y", "1000*sin(t)", "--t-range", "0:1e7"), "--x/--y: the path is 1e+07 m long"),
    # a room's crab rows ignored the tolerance: 0 and -5 planned, exit 0
    (("--room-mm", "3000x2000", "--coverage", "crab-rows", "--tolerance-mm", "0"), "--tolerance-mm: out of range"),
    (("--room-mm", "3000x2000", "--tolerance-mm", "-5"), "--tolerance-mm: out of range (got -5.0"),
])
def test_extreme_path_options_are_one_clear_line(args, fragment):
    proc = run_omnigen("schedule", *args, "--json")
    assert_one_error_line(proc, fragment)
    assert len(proc.stderr) < 400, proc.stderr


def test_abs_off_its_kink_plans():
    # abs' second derivative is a DiracDelta numpy has no name for: a NameError traceback
    path = paths.explicit("100*abs(x/1000+1)", "0:1000")
    assert path.length_mm == pytest.approx(1004.99, abs=0.01)
    assert abs(path.kappa_per_mm).max() == 0.0


def test_the_shortest_path_still_plans():
    # 1 mm: the limit's other side, with the scale warning
    proc = run_omnigen("schedule", "--line-mm", "1", "--json", check=True)
    assert "shorter than the robot" in proc.stderr


# ---- random expressions of the pieces that broke: a path or a ParamError, fast --------------------------
NUMBERS = st.sampled_from(["0", "1", "2", "9", "10", "250", "1e300", "1e-300", "0.5", "pi", "e", "-8", "(1/3)"])
FUNCTIONS = st.sampled_from(["sin", "cos", "sqrt", "log", "exp", "abs", "cbrt", "atan"])


def _expressions():
    leaf = st.one_of(NUMBERS, st.just("x"))
    return st.recursive(leaf, lambda inner: st.one_of(
        st.tuples(inner, st.sampled_from(["+", "-", "*", "/", "^"]), inner).map(lambda t: f"({t[0]}{t[1]}{t[2]})"),
        st.tuples(FUNCTIONS, inner).map(lambda t: f"{t[0]}({t[1]})")), max_leaves=8)


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(expr=_expressions(), end=st.sampled_from(["1", "100", "1500", "1e6", "10^10^10"]))
@example(expr="(10^(10^10))", end="100")
@example(expr="(x*(-8)^(1/3))", end="1000")
@example(expr="(10^(-(10^10)))", end="100")
@example(expr="abs(((x/1000)+1))", end="1000")     # DiracDelta in the second derivative: NameError
def test_any_expression_is_a_path_or_one_line(expr, end):
    t0 = time.process_time()
    try:
        path = paths.explicit(expr, f"0:{end}")
    except UserError as e:
        assert "\n" not in str(e) and str(e).startswith(("y_expr: ", "x_range: ")), str(e)
    else:
        assert paths.MIN_LENGTH_MM <= path.length_mm <= paths.MAX_LENGTH_MM
    assert time.process_time() - t0 < 10.0, expr


# a circle of radius r over theta 0..end: a path of its length, or the length's error; never a
# cusp or a jump the samples made up
@settings(max_examples=25, deadline=None)
@given(radius=st.floats(100, 1e6), end=st.floats(0.01, 1e8))
@example(radius=1000.0, end=1e6)
@example(radius=100.0, end=650.0)
def test_a_long_circle_is_its_length_or_the_lengths_error(radius, end):
    try:
        path = paths.polar(repr(radius), f"0:{end!r}")
    except UserError as e:
        assert radius * end > paths.MAX_LENGTH_MM * (1 - 1e-9), str(e)
        assert "beyond the schedule format's range" in str(e), str(e)
    else:
        assert path.length_mm == pytest.approx(radius * end, rel=1e-6)
