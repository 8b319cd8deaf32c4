"""The tables' screened node search (omnigen.plan.tables): it chooses what measuring every candidate
chooses, its screen is a lower bound of the full measurement, and when no table meets the bound
the error names the best full measurement."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import REPO

from omnigen.plan import tables
from omnigen.model.robot import load

OTHER = REPO / "tests" / "robots" / "other.toml"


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
