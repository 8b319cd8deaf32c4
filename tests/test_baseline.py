"""The benchmark's float baseline: generated from the model's sympy expressions, it computes
what the float model computes (to float32 precision) and builds for the AVR."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest

from omnigen import baseline, kinematics as k
from omnigen.codegen import write_files
from omnigen.robot import load

REPO_CORE = "firmware/core"
ROBOT = load("robots/zheng2013.toml")

HOST_MAIN = r"""
#include <stdio.h>
#include <stdlib.h>
#include "kin.h"
void float_kin_lookup(int32_t kappa_q32, kin_cmd_t *out);
int main(int argc, char **argv) {
    for (int i = 1; i < argc; i++) {
        kin_cmd_t c;
        float_kin_lookup((int32_t)strtol(argv[i], NULL, 10), &c);
        printf("%u %u %u %u %u %u\n", c.servo_ocr[0], c.servo_ocr[1], c.servo_ocr[2],
               c.servo_ocr[3], c.ratio_q14[0], c.ratio_q14[1]);
    }
    return 0;
}
"""


def test_baseline_matches_float_model_on_host(tmp_path):
    write_files(tmp_path, baseline.render_baseline(ROBOT, "zheng2013.toml"))
    (tmp_path / "main.c").write_text(HOST_MAIN)
    exe = tmp_path / "fk"
    subprocess.run(["gcc", "-std=c11", "-O1", "-Wall", "-Wextra", "-Werror", f"-I{REPO_CORE}",
                    str(tmp_path / "float_kin.c"), str(tmp_path / "main.c"), "-lm", "-o", str(exe)],
                   check=True)
    rmin = k.radius_min_mm(ROBOT)
    kappa = np.concatenate([[0.0], np.linspace(-1 / rmin, 1 / rmin, 41)])
    q32 = np.round(kappa * 2**32).astype(np.int64)
    out = subprocess.run([str(exe), *map(str, q32)], capture_output=True, text=True, check=True).stdout
    got = np.array([list(map(int, line.split())) for line in out.splitlines()])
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
    subprocess.run(["avr-gcc", "-mmcu=atmega128", "-Os", "-std=c11", "-Wall", "-Wextra", "-Werror",
                    f"-I{REPO_CORE}", "-c", str(tmp_path / "float_kin.c"), "-o", str(tmp_path / "fk.o")],
                   check=True)


def test_baseline_is_deterministic():
    a = baseline.render_baseline(ROBOT, "zheng2013.toml")
    b = baseline.render_baseline(ROBOT, "zheng2013.toml")
    assert a == b
    assert "do not edit" in a["float_kin.c"].splitlines()[0]
