"""The benchmark's float baseline: generated from the model's sympy expressions, it computes
what the float model computes (to float32 precision) and builds for the AVR."""
from __future__ import annotations

import ctest
import numpy as np
import pytest

from omnigen.dev import baseline
from omnigen.model import kinematics as k
from omnigen.gen.codegen import write_files
from omnigen.model.robot import load

ROBOT = load("robots/zheng2013.toml")


def test_baseline_matches_float_model_on_host(tmp_path):
    write_files(tmp_path, baseline.render_baseline(ROBOT, "zheng2013.toml"))
    exe = ctest.build_host("float_kin_driver", tmp_path, gen=tmp_path, gen_sources=("float_kin.c",),
                           libs=("-lm",))
    rmin = k.radius_min_mm(ROBOT)
    kappa = np.concatenate([[0.0], np.linspace(-1 / rmin, 1 / rmin, 41)])
    q32 = np.round(kappa * 2**32).astype(np.int64)
    got = np.array([list(map(int, line.split())) for line in ctest.run(exe, q32)])
    st = k.inverse(ROBOT.geometry, q32 / 2**32)
    for i, m in enumerate(k.MODULES):
        pulse_us = k.servo_pulse_us(ROBOT, m, st.servo_deg[i])
        ocr_model = pulse_us / 0.5 - 1
        # float32 arithmetic, then round to the nearest tick: within half a tick plus a hair
        assert np.max(np.abs(got[:, i] - ocr_model)) <= 0.5 + 0.02, m
    ratio_model = np.stack([st.speed_ratio[0], st.speed_ratio[1]]) * 16384
    assert np.max(np.abs(got[:, 4:].T - ratio_model)) <= 1.0


@pytest.mark.avr
def test_baseline_builds_for_avr(tmp_path):
    write_files(tmp_path, baseline.render_baseline(ROBOT, "zheng2013.toml"))
    ctest.compile_object(tmp_path / "float_kin.c", tmp_path / "fk.o", avr=True)


def test_baseline_is_deterministic():
    a = baseline.render_baseline(ROBOT, "zheng2013.toml")
    b = baseline.render_baseline(ROBOT, "zheng2013.toml")
    assert a == b
    assert "do not edit" in a["float_kin.c"].splitlines()[0]
