"""The float model's fast paths compute what the slow ones compute: omnigen/model/_kinematics_numpy.py
is sympy's lambdify of the model's expressions, exactly; radius_min's vectorised scan finds the
bracket the one-point-at-a-time scan found; importing the model does not import sympy. The
tables' screened node search: tests/test_tables_search.py."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest
from conftest import REPO

from omnigen.model import kinematics
from omnigen.model.robot import load

OTHER = REPO / "tests" / "robots" / "other.toml"


# ---- the float model's generated numpy code --------------------------------------------------------
def test_generated_closed_form_is_lambdify_of_the_expressions():
    text = (REPO / "omnigen" / "model" / "_kinematics_numpy.py").read_text()
    assert text == kinematics.numpy_source(), "regenerate: omnigen regen kinematics-numpy"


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
    code = "import sys, omnigen.model.kinematics, omnigen.plan.tables; print('sympy' in sys.modules)"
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
