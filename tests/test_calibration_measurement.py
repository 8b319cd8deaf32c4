"""The calibration measured end to end (tools/calibration_measurement.py, docs/bringup.md): a
script calibrates a simulated robot that is not calibrated through `omnigen calibrate` against
the firmware on a pty, then the spiral is driven in simavr before, after, and by a firmware
regenerated with the exact true values; and the battery sagging with and without
compensation."""
from __future__ import annotations


import pytest
from conftest import load_tool

from omnigen.gen import plotting

M = load_tool("calibration_measurement")


@pytest.mark.simavr
def test_calibration_brings_the_spiral_to_the_exact_values(tmp_path):
    m, sched = M.measure(tmp_path)
    print(f"\nspiral max deviation, mm: {', '.join(f'{k} {v:.3f}' for k, v in m.dev_mm.items())}; "
          f"after / exact {m.after_over_exact:.2f}; battery removed {100 * m.battery_removed:.1f} %; "
          f"gains {m.gains}; trims {m.trims_us}; {m.seconds:.0f} s")
    # the uncalibrated robot is far off (near half the spiral's spacing, where the nearest-point
    # deviation saturates), the exact values bring it to the plan within a millimetre
    assert m.dev_mm["before"] > 100.0 and m.dev_mm["exact"] < 1.0
    assert m.dev_mm["after"] <= M.TARGETS["after_mm"]
    assert m.after_over_exact <= M.TARGETS["after_over_exact"]
    # the calibration found the true robot: trims to 1/512 µs of the horns' offsets, gains to 1e-3
    for mod, us in m.exact_trims_us.items():
        assert abs(m.trims_us[mod] - us) <= 0.002, (mod, m.trims_us[mod], us)
    assert all(abs(d) <= 0.0225 for d in m.residual_deg.values())     # half a PWM tick at straight
    for side, g in M.GAINS.items():
        assert abs(m.gains[side] - g) <= 1e-3, (side, m.gains[side], g)
    assert m.dev_mm["battery, uncompensated"] > 20.0
    assert m.battery_removed >= M.TARGETS["battery_removed"]
    png = plotting.calibration_png(sched, m.paths, m.dev_mm)
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
