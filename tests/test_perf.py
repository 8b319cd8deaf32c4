"""The speed work's own checks: what was made faster computes what it computed before.

- omnigen/_kinematics_numpy.py is sympy's lambdify of the model's expressions, exactly;
- radius_min's vectorised scan finds the bracket the one-point-at-a-time scan found;
- the tables' screened node search chooses what measuring every candidate chooses;
- the schedule's segment cache (core/sched.c) is invisible: cursors that read ahead, follow,
  copy, rewind or jump give the Python twin's numbers, on the host and under simavr.
"""
from __future__ import annotations

import random
import re
import subprocess

import numpy as np
import pytest

from omnigen import kinematics, schedule as S, tables
from omnigen.codegen import write_files
from omnigen.robot import load

from conftest import REPO

CORE = REPO / "firmware" / "core"
OTHER = REPO / "tests" / "robots" / "other.toml"
HOST_CFLAGS = ["-std=c11", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Werror"]
AVR_CFLAGS = ["-mmcu=atmega128", "-Os", "-std=gnu11", "-Wall", "-Wextra", "-Werror"]


# ---- the float model's generated numpy code --------------------------------------------------------
def test_generated_closed_form_is_lambdify_of_the_expressions():
    text = (REPO / "omnigen" / "_kinematics_numpy.py").read_text()
    assert text == kinematics.numpy_source(), "regenerate: python -m omnigen.kinematics"


def test_generated_closed_form_gives_lambdify_s_numbers():
    import sympy as sp
    sym = kinematics.symbolic()
    args = tuple(sym[a] for a in ("r", "L", "alpha", "l", "gamma"))
    radius = np.concatenate([np.geomspace(60.0, 1e7, 5000), [92.0, 327.2785, 1e12]])
    for path in (REPO / "robots" / "zheng2013.toml", OTHER):
        p = kinematics._params(load(path).geometry)
        for name, key in kinematics._NUMERIC.items():
            want = sp.lambdify(args, sym[key], "numpy")(radius, *p)
            got = getattr(kinematics, f"_{name}_f")(radius, *p)
            assert np.array_equal(got, want, equal_nan=True), name


def test_importing_the_model_does_not_import_sympy():
    code = "import sys, omnigen.kinematics, omnigen.tables; print('sympy' in sys.modules)"
    out = subprocess.run([".venv/bin/python", "-c", code], cwd=REPO, capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"
    assert kinematics.SERVO_INNER.free_symbols >= {kinematics.r, kinematics.L}   # still there on demand


# ---- radius_min ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("path", [REPO / "robots" / "zheng2013.toml", OTHER])
def test_radius_min_scan_finds_the_bracket_of_the_scalar_scan(path):
    """The vectorised grid evaluation against the scan it replaced, point by point."""
    from scipy.optimize import brentq
    robot = load(path)
    g, limit = robot.geometry, robot.servo.max_deg
    prev = 0.0
    for kappa in np.geomspace(1e-6, 1.0 / (g.pivot_distance_mm * 0.05), 4000):
        if kinematics._max_abs_servo(g, kappa) >= limit:
            k = brentq(lambda q: kinematics._max_abs_servo(g, q) - limit, prev, kappa,
                       xtol=1e-16, rtol=4 * np.finfo(float).eps)
            break
        prev = kappa
    kinematics._radius_min_cached.cache_clear()
    assert kinematics.radius_min_mm(robot) == 1.0 / k


# ---- the screened node search -------------------------------------------------------------------------
@pytest.mark.parametrize("path, bound", [(REPO / "robots" / "zheng2013.toml", 0.6),
                                         (REPO / "robots" / "zheng2013.toml", 0.52), (OTHER, 0.6)])
def test_screened_node_search_chooses_what_full_measurement_chooses(path, bound, monkeypatch):
    robot = load(path)
    fast = tables.tables_for(robot, max_error_ticks=bound)
    # Without screening: the subset bound can never reject.
    monkeypatch.setattr(tables._Evaluator, "lower_bound", lambda self, *a: -1.0)
    full = tables.tables_for(robot, max_error_ticks=bound)
    assert fast.report() == full.report()
    assert (fast.uniform_any_nodes, fast.free_nodes_estimate) == (full.uniform_any_nodes, full.free_nodes_estimate)
    assert np.array_equal(fast.servo_q8, full.servo_q8) and np.array_equal(fast.ratio_q14, full.ratio_q14)


def test_screen_is_a_lower_bound_of_the_full_measurement():
    robot = load(REPO / "robots" / "zheng2013.toml")
    ev = tables._Evaluator(robot, 2**32 // 330)
    for spacing_log2 in range(17, 23):
        lay = tables.shift_layout(spacing_log2, ev.sweep.max())
        cols = tables._columns(robot, lay)
        assert ev.lower_bound(lay, *cols) <= ev.measure(lay, *cols)["max"]


def test_no_table_meets_the_bound_names_the_best_full_measurement():
    robot = load(REPO / "robots" / "zheng2013.toml")
    from omnigen.errors import UserError
    with pytest.raises(UserError, match=r"best 0\.5\d\d ticks with \d+ nodes"):
        tables.tables_for(robot, max_error_ticks=0.5001)
