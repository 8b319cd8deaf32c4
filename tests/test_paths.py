"""Path sources: curvature and arc length against closed forms, the sign convention, the
smoothing spline, and every bad-input path of the path options (one `error:` line, exit 2,
nothing written)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import assert_one_error_line, run_omnigen
from hypothesis import given, settings
from hypothesis import strategies as st

from omnigen.plan import paths
from omnigen.errors import ParamError, UserError


# ---- closed forms -------------------------------------------------------------------------------
def test_spiral_curvature_and_length_match_closed_form():
    spacing = 260.51
    p = paths.spiral(spacing, 5)
    b = spacing / (2 * math.pi)
    r = np.hypot(p.x_mm, p.y_mm)
    theta = r / b                                   # r = b*theta on the spiral
    closed = (r**2 + 2 * b**2) / (r**2 + b**2) ** 1.5
    assert np.max(np.abs(p.kappa_per_mm - closed) / closed) < 1e-9
    assert np.all(p.kappa_per_mm > 0)               # counter-clockwise: turns left
    # arc length along the samples vs b/2 (theta sqrt(1 + theta^2) + asinh theta)
    np.testing.assert_allclose(p.s_mm, paths.spiral_arc_length_mm(spacing, theta), rtol=0, atol=1e-6)
    assert p.kappa_per_mm[0] == pytest.approx(2 / b, rel=1e-12)   # (r^2+2b^2)/(r^2+b^2)^1.5 at r = 0
    assert p.pose0 == (0.0, 0.0, 0.0)
    assert p.spacing_mm <= paths.MAX_SPACING_MM


@pytest.mark.parametrize("radius", [500.0, -350.0, 2000.0])
def test_circle_is_exact(radius):
    p = paths.circle(radius)
    assert p.length_mm == pytest.approx(2 * math.pi * abs(radius), rel=1e-12)
    assert np.all(p.kappa_per_mm == 1.0 / radius)
    # centre at (0, R): every sample at distance |R|, ending where it started
    np.testing.assert_allclose(np.hypot(p.x_mm, p.y_mm - radius), abs(radius), rtol=1e-12)
    assert abs(p.x_mm[-1]) < 1e-6 and abs(p.y_mm[-1]) < 1e-6
    assert np.sign(p.y_mm[len(p.y_mm) // 4]) == np.sign(radius)   # R > 0 turns left (y > 0)


def test_explicit_y_second_derivative_positive_bends_left():
    # y = 0.001 x^2 + 0.3 x: y'' > 0, so the robot (driving towards +x) turns left: kappa > 0
    p = paths.explicit("0.001*x^2 + 0.3*x", "-400:600")
    x = p.x_mm
    y1, y2 = 0.002 * x + 0.3, 0.002
    paper = abs(y2) / (1 + y1**2) ** 1.5            # the paper's |y''|/(1+y'^2)^(3/2)
    np.testing.assert_allclose(p.kappa_per_mm, paper, rtol=1e-10)
    assert np.all(p.kappa_per_mm > 0)
    assert p.x_mm[0] == pytest.approx(-400) and p.x_mm[-1] == pytest.approx(600)
    # and y'' < 0 bends right
    q = paths.explicit("-0.001*x^2", "0:500")
    assert np.all(q.kappa_per_mm < 0)


def test_parametric_ellipse_and_polar_circle():
    a, b = 400.0, 250.0
    p = paths.parametric(f"{a}*cos(t)", f"{b}*sin(t)", "0:2*pi")
    t = np.arctan2(p.y_mm / b, p.x_mm / a)
    closed = a * b / (a**2 * np.sin(t) ** 2 + b**2 * np.cos(t) ** 2) ** 1.5
    np.testing.assert_allclose(p.kappa_per_mm, closed, rtol=1e-9)
    q = paths.polar("300", "0:pi")
    np.testing.assert_allclose(q.kappa_per_mm, 1 / 300, rtol=1e-12)
    assert q.length_mm == pytest.approx(300 * math.pi, rel=1e-9)


def test_lane_change_and_figure8():
    p = paths.lane_change(300, 2000)
    assert (p.x_mm[-1], p.y_mm[-1]) == (pytest.approx(2000), pytest.approx(300))
    assert abs(p.kappa_per_mm[0]) < 1e-15 and abs(p.kappa_per_mm[-1]) < 1e-12
    assert abs(p.heading_rad[0]) < 1e-15 and abs(p.heading_rad[-1]) < 1e-12
    f = paths.figure8(500)
    half = len(f.s_mm) // 2
    assert np.all(f.kappa_per_mm[:half + 1] == 1 / 500) and np.all(f.kappa_per_mm[half + 1:] == -1 / 500)
    assert abs(f.x_mm[-1]) < 1e-6 and abs(f.y_mm[-1]) < 1e-6 and abs(f.heading_rad[-1]) < 1e-9


def test_waypoints_spline_passes_through_and_is_curvature_continuous(tmp_path):
    pts = [(0, 0), (400, 50), (700, 300), (800, 700), (500, 1000), (100, 900)]
    csv = tmp_path / "w.csv"
    csv.write_text("x_mm,y_mm\n" + "\n".join(f"{x},{y}" for x, y in pts) + "\n")
    p = paths.waypoints(str(csv))
    d = paths.distance_to_polyline([x for x, _ in pts], [y for _, y in pts], p.x_mm, p.y_mm)
    assert np.max(d) < 1e-3                         # through every waypoint (sampled at <= 1 mm)
    # C2: no curvature step between neighbouring samples beyond what the slope explains
    dk = np.abs(np.diff(p.kappa_per_mm))
    assert np.max(dk) < 50 * np.median(dk) + 1e-9
    smooth = paths.waypoints(str(csv), smoothing_mm=30)
    ds = paths.distance_to_polyline([x for x, _ in pts], [y for _, y in pts], smooth.x_mm, smooth.y_mm)
    assert 1.0 < np.sqrt(np.mean(ds**2)) <= 30.0 * 1.01


def test_integrate_arcs_constant_curvature_is_a_circle():
    h = np.full(1000, 0.7)
    x, y, th = paths.integrate_arcs(h, np.full(1001, 1 / 250), (0.0, 0.0, 0.0))
    np.testing.assert_allclose(np.hypot(x, y - 250), 250, rtol=0, atol=1e-9)
    assert th[-1] == pytest.approx(700 / 250, rel=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.floats(-500, 500), st.floats(-500, 500)), min_size=1, max_size=20),
       st.integers(2, 30), st.integers(0, 2**31))
def test_distance_to_polyline_matches_brute_force(points, n, seed):
    rng = np.random.default_rng(seed)
    vx, vy = np.cumsum(rng.normal(0, 50, n)), np.cumsum(rng.normal(0, 50, n))
    px, py = np.array(points).T
    got = paths.distance_to_polyline(px, py, vx, vy)
    ax, ay, bx, by = vx[:-1], vy[:-1], vx[1:], vy[1:]
    for k in range(len(px)):
        dx, dy = bx - ax, by - ay
        ll = np.where(dx * dx + dy * dy > 0, dx * dx + dy * dy, 1)
        u = np.clip(((px[k] - ax) * dx + (py[k] - ay) * dy) / ll, 0, 1)
        want = np.min(np.hypot(px[k] - ax - u * dx, py[k] - ay - u * dy))
        # the k-d tree checks the segments at the two nearest vertices: exact when the nearest
        # segment touches one of them, which random polylines almost always do
        assert got[k] >= want - 1e-9
        assert got[k] <= want + 1e-9 or got[k] <= np.min(np.hypot(vx - px[k], vy - py[k])) + 1e-9


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 1500), st.integers(1, 3000), st.sampled_from([0.05, 0.5, 2.0]),
       st.sampled_from([1e-7, 0.01, 1.0, 30.0, 300.0]), st.sampled_from([1.0, 20.0, 50.0]),
       st.integers(0, 2**31))
def test_distance_along_pruned_equals_exhaustive(n, m, wiggle, noise, window, seed):
    """The pruned search gives the exhaustive search's bits: sparse and dense sampling, long
    segments among short ones, paths that come back over themselves, points near and far."""
    rng = np.random.default_rng(seed)
    th = np.cumsum(rng.normal(0, wiggle, n))
    step = rng.exponential(1.0, n) * (rng.random(n) < 0.9) + (rng.random(n) < 0.02) * 40
    x = np.concatenate([[0], np.cumsum(step[1:] * np.cos(th[1:]))])
    y = np.concatenate([[0], np.cumsum(step[1:] * np.sin(th[1:]))])
    s = np.concatenate([[0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    ps = rng.uniform(-10, s[-1] + 10, m)
    px = np.interp(ps, s, x) + rng.normal(0, noise, m)
    py = np.interp(ps, s, y) + rng.normal(0, noise, m)
    lo = np.clip(np.searchsorted(s, ps - window, side="left") - 1, 0, n - 2)
    hi = np.clip(np.searchsorted(s, ps + window, side="right"), 1, n - 1)
    want = paths._distance_along_all(px, py, x, y, lo, hi, 4096)
    assert np.array_equal(paths.distance_along(px, py, ps, x, y, s, window), want)


# ---- bad input: library level ---------------------------------------------------------------------
@pytest.mark.parametrize("call, fragment", [
    (lambda: paths.explicit("x +", "0:100"), "cannot parse"),
    (lambda: paths.explicit("x + z", "0:100"), "unknown symbol 'z'"),
    (lambda: paths.explicit("foo(x)", "0:100"), "unknown function 'foo'"),
    (lambda: paths.explicit("x.__class__", "0:100"), "cannot parse"),
    (lambda: paths.explicit("x > 1", "0:100"), "cannot parse"),
    (lambda: paths.explicit("x, 2", "0:100"), "not an expression"),
    (lambda: paths.explicit("x", "5:5"), "empty range"),
    (lambda: paths.explicit("x", "9:1"), "reversed range"),
    (lambda: paths.explicit("x", "0:oo"), "unknown symbol 'oo'"),
    (lambda: paths.explicit("sqrt(x)", "-100:100"), "not a finite number"),
    (lambda: paths.explicit("1/(x-50)", "0:100"), "not a finite number"),
    (lambda: paths.parametric("t^3", "t^2", "-1:1"), "cusp"),
    (lambda: paths.parametric("0*t", "5", "0:1"), "no length"),
    (lambda: paths.polar("0*theta", "0:1"), "no length"),
    (lambda: paths.line(70000), "beyond the schedule format's range"),
    (lambda: paths.spiral(260, 10), "beyond the schedule format's range"),
    (lambda: paths.circle(0), "not a signed radius"),
    (lambda: paths.lane_change(100, -5), "not a positive length"),
])
def test_bad_paths_raise_user_error(call, fragment):
    with pytest.raises(UserError, match=None) as exc:
        call()
    assert fragment in str(exc.value)


@pytest.mark.parametrize("rows, fragment", [
    ("x_mm,y_mm\n0,0\n", "fewer than two waypoints"),
    ("0,0\n1,2,3\n", "not two columns"),
    ("0,0\n10,abc\n", "not numbers"),
    ("0,0\n10,nan\n", "not finite"),
    ("0,0\n10,5\n10,5\n", "repeats the previous waypoint"),
])
def test_bad_csv(tmp_path, rows, fragment):
    f = tmp_path / "w.csv"
    f.write_text(rows)
    with pytest.raises(ParamError) as exc:
        paths.waypoints(str(f))
    # the library names its parameter, never a command-line option
    assert fragment in str(exc.value) and exc.value.params == ("csv_file",) and "--" not in str(exc.value)


# ---- bad input: the command line ----------------------------------------------------------------------
@pytest.mark.parametrize("args, fragments", [
    (["--y", "x+", "--x-range", "0:100"], ["--y", "cannot parse"]),
    (["--y", "x+z", "--x-range", "0:100"], ["--y", "unknown symbol 'z'"]),
    (["--y", "x", "--x-range", "100:0"], ["--x-range", "reversed"]),
    (["--y", "x", "--x-range", "5:5"], ["--x-range", "empty"]),
    (["--x", "t^3", "--y", "t^2", "--t-range=-1:1"], ["--x/--y", "cusp"]),
    (["--x", "1+0*t", "--y", "2", "--t-range", "0:1"], ["--x/--y", "no length"]),
    (["--r", "100*theta", "--theta-range", "0"], ["--theta-range", "not a range"]),
    (["--circle", "nan"], ["--circle", "not finite"]),
    (["--line", "inf"], ["--line", "not finite"]),
    (["--circle", "0"], ["--circle", "not a signed radius"]),
    (["--line", "70000"], ["--line", "beyond the schedule format's range"]),
    (["--spiral", "--turns", "12"], ["--turns", "beyond the schedule format's range"]),
    (["--turns", "0"], ["--turns", "not a positive number"]),
    (["--circle", "500", "--line", "20"], ["--line", "conflicts with --circle"]),
    (["--length", "20"], ["--length", "only applies to --lane-change"]),
    (["--lane-change", "300"], ["--length", "missing"]),
    (["--x", "t", "--t-range", "0:1"], ["--y", "missing"]),
    (["--y", "x"], ["--x-range", "missing"]),
    (["--csv", "/nonexistent/w.csv"], ["--csv", "not found"]),
    (["--smoothing-mm", "3"], ["--smoothing-mm", "only applies to --csv"]),
    (["--speed-mm-s", "500"], ["--speed-mm-s", "drive.max_speed_mm_s"]),
    (["--speed-mm-s", "0"], ["--speed-mm-s", "not a positive speed"]),
    (["--tolerance-mm", "0"], ["--tolerance-mm", "out of range"]),
    (["--planner", "best"], ["--planner", "invalid choice"]),
    (["--plot", "out.jpg"], ["--plot", "not a PNG"]),
])
def test_cli_bad_input_one_error_line_nothing_written(tmp_path, args, fragments):
    out = tmp_path / "gen"
    plot = tmp_path / "p.png"
    extra = [] if "--plot" in args else ["--plot", str(plot)]
    proc = run_omnigen("schedule", *args, "--out", out, *extra)
    assert_one_error_line(proc, *fragments)
    assert not out.exists() and not plot.exists()


def test_distance_along_on_a_coiled_path_keeps_to_the_exhaustive_search():
    """A path coiled within a point's ball (a 0.06 mm circle sampled 3000 times, all of it within
    the window of every point): the pruned search's lists of hits would hold every sample for
    every point (the explore run found 24 GB), so those points take the exhaustive search."""
    n, m = 3000, 5000
    s = np.linspace(0.0, 0.4, n)
    x, y = 0.06 * np.sin(s / 0.06), 0.06 * (1 - np.cos(s / 0.06))
    ps = np.linspace(0.0, 0.4, m)
    px, py = np.interp(ps, s, x) + 1e-4, np.interp(ps, s, y)
    lo = np.clip(np.searchsorted(s, ps - 50.0, side="left") - 1, 0, n - 2)
    hi = np.clip(np.searchsorted(s, ps + 50.0, side="right"), 1, n - 1)
    assert np.array_equal(paths.distance_along(px, py, ps, x, y, s, 50.0),
                          paths._distance_along_all(px, py, x, y, lo, hi, 4096))
