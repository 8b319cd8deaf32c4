"""omnigen.run.harness, the Python side of the simulator: script writing and trace parsing, against
the harness's own fixture firmware (whose outputs follow rules the harness tests document)."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest

from omnigen.run import harness

pytestmark = pytest.mark.simavr


@pytest.fixture(scope="module")
def fixture_elf():
    subprocess.run(["make", "-s", "harness"], check=True)
    return "build/harness/fixture.elf"


def test_run_parses_pulses_duties_and_uart(fixture_elf):
    tr = harness.run(fixture_elf, 0.2, uart=[(0.05, b"hello \x01\n")])
    assert tr.freq_hz == 16_000_000 and tr.end["reason"] == "time"
    for ch, (t, width) in enumerate(tr.servo):
        frames = np.arange(len(width))
        # fixture: OCR = 2000 + 250·ch + 37·(frame mod 16); pulse = (OCR + 1) ticks of 8 cycles
        assert len(width) == 10
        assert np.all(width == (2000 + 250 * ch + 37 * (frames % 16) + 1) * 8)
        assert np.all(np.diff(t) == 320000)
    assert tr.motor[0]["pulse_duty"][-1] == pytest.approx(64 / 256)
    assert tr.motor[1]["pulse_duty"][-1] == pytest.approx(192 / 256)
    assert "echo:hello \x01" in tr.lines()
