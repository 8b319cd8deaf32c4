"""The dead-reckoned pose (omnigen/link/pose.py) from status samples: exact on arcs at a steady
speed, whatever the sampling; crabs translate without turning; a firmware reset keeps it."""
from __future__ import annotations

import math

import pytest
from hypothesis import example, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from omnigen.link.pose import DeadReckoning, Pose


def _status(t, v, radius_mm=math.inf, phi_cdeg=0):
    k = 0 if math.isinf(radius_mm) else round(2**32 / radius_mm)
    return {"t": t, "v": v, "k": k, "phi": phi_cdeg}


@example(radius_mm=500.0, v=100, period=5)
@example(radius_mm=-327.0, v=-120, period=1)
@given(radius_mm=st.one_of(st.floats(300, 1e6), st.floats(-1e6, -300), st.just(math.inf)),
       v=st.integers(-120, 120).filter(lambda v: v != 0), period=st.integers(1, 50))
@hsettings(max_examples=150, deadline=None)
def test_a_steady_arc_ends_where_the_arc_does(radius_mm, v, period):
    dr = DeadReckoning()
    ticks = 20 * 50
    for t in range(0, ticks + 1, period):
        dr.update(_status(t, v, radius_mm))
    t_end = (ticks // period) * period
    s = v * t_end / 50
    k = 0 if math.isinf(radius_mm) else round(2**32 / radius_mm) / 2**32
    if k == 0:
        want = (s, 0.0, 0.0)
    else:
        want = (math.sin(k * s) / k, (1 - math.cos(k * s)) / k, k * s)
    p = dr.pose
    assert (p.x_mm, p.y_mm, p.heading_rad) == pytest.approx(want, abs=1e-6)


def test_a_full_circle_comes_back_and_a_crab_does_not_turn():
    dr = DeadReckoning()
    radius = 500.0
    k = round(2**32 / radius) / 2**32
    ticks = round(2 * math.pi / k / 100 * 50)
    for t in range(ticks + 1):
        dr.update(_status(t, 100, radius))
    assert math.hypot(dr.pose.x_mm, dr.pose.y_mm) < 100 / 50 * 1.01       # within one tick's travel
    dr = DeadReckoning()
    for t in range(0, 501, 10):
        dr.update(_status(t, 50, phi_cdeg=1000))
    p = dr.pose
    assert p.heading_rad == 0 and math.degrees(math.atan2(p.y_mm, p.x_mm)) == pytest.approx(10.0)
    assert math.hypot(p.x_mm, p.y_mm) == pytest.approx(500.0)


def test_a_reset_keeps_the_pose_and_a_pose_prints():
    dr = DeadReckoning()
    dr.update(_status(100, 100))
    dr.update(_status(150, 100))
    assert dr.pose.x_mm == pytest.approx(100.0)
    dr.update(_status(3, 100))               # the firmware reset: its tick counter went back
    assert dr.pose.x_mm == pytest.approx(100.0)
    dr.update(_status(53, 100))
    assert dr.pose.x_mm == pytest.approx(200.0)
    assert Pose(1.0, -2.0, math.radians(270)).text() == "x     +1.0 mm  y     -2.0 mm  heading  -90.0°"


# ---- monitor --plot: the path in the terminal -------------------------------------------------------
from omnigen.link.pose import ARROWS, CELL_ASPECT, plot_lines  # noqa: E402


def _cell(lines, ch):
    return [(r, c) for r, line in enumerate(lines[:-1]) for c, x in enumerate(line) if x == ch]


def test_the_plot_keeps_a_circle_round_and_the_robot_on_its_heading():
    r = 400.0
    trail = [(r * math.sin(a / 50), r - r * math.cos(a / 50)) for a in range(0, 315)]      # one full turn
    lines = plot_lines(trail, Pose(0.0, 0.0, 0.0), 80, 24)
    assert len(lines) == 24 and all(len(line) == 80 for line in lines[:-1])
    dots = _cell(lines, "·")
    rows = [p[0] for p in dots]
    cols = [p[1] for p in dots]
    # one scale: the circle spans as many millimetres across as up (a row is two columns' worth)
    width_mm = max(cols) - min(cols)
    height_mm = (max(rows) - min(rows)) * CELL_ASPECT
    assert width_mm == pytest.approx(height_mm, rel=0.15), (width_mm, height_mm)
    (robot,) = _cell(lines, "→")                      # back at the start, heading +x
    assert robot[0] >= max(rows) - 1                  # at the bottom of the circle, where it started
    assert "1 column = " in lines[-1]


@pytest.mark.parametrize("heading_deg, arrow", [(0, "→"), (90, "↑"), (180, "←"), (-90, "↓"), (44, "↗"), (-135, "↙")])
def test_the_robot_is_drawn_as_its_heading(heading_deg, arrow):
    lines = plot_lines([(100.0, 0.0)], Pose(200.0, 50.0, math.radians(heading_deg)), 40, 12)
    assert len(_cell(lines, arrow)) == 1 and len(_cell(lines, "o")) == 1
    (o,), (a,) = _cell(lines, "o"), _cell(lines, arrow)
    assert a[1] > o[1] and a[0] < o[0]                # +x to the right, +y up


_coord = st.floats(-1e6, 1e6)


@example(trail=[], x=0.0, y=0.0, heading=0.0, width=10, height=4)
@example(trail=[(1e6, -1e6)], x=-1e6, y=1e6, heading=7.0, width=200, height=60)
@example(trail=[], x=0.0, y=0.0, heading=0.0, width=9, height=30)
@given(trail=st.lists(st.tuples(_coord, _coord), max_size=50), x=_coord, y=_coord,
       heading=st.floats(-100, 100), width=st.integers(1, 250), height=st.integers(1, 80))
@hsettings(max_examples=200, deadline=None)
def test_any_path_fits_the_plot_with_the_robot_in_view(trail, x, y, heading, width, height):
    lines = plot_lines(trail, Pose(x, y, heading), width, height)
    assert all(len(line) <= width for line in lines)
    if width < 10 or height < 4:
        assert len(lines) == 1
        return
    assert len(lines) == height
    body = "".join(lines[:-1])
    assert sum(body.count(a) for a in ARROWS) == 1                      # the robot, always in view
    assert body.count("o") <= 1


def test_monitor_plot_needs_a_terminal():
    from conftest import assert_one_error_line, run_omnigen
    assert_one_error_line(run_omnigen("monitor", "--plot", "--port", "/dev/nonexistent-port"), "--plot", "terminal")


@pytest.mark.simavr
def test_monitor_plot_follows_the_robot_in_a_terminal():
    """`omnigen monitor --plot` in a terminal against `omnigen sim --pty`: the robot runs its
    built-in 300 mm line (started over the simulator's control channel, since monitor holds the
    port); the plot draws the trail from the start `o` to the robot `→` along +x, the pose line
    reads the end of the line, and Ctrl-C stops and quits."""
    import json
    import re
    import subprocess
    import sys
    import time

    from conftest import REPO
    from tmux import Terminal
    sim = subprocess.Popen([sys.executable, "-m", "omnigen.cli", "sim", "--pty", "--control", "--line", "300"],
                           cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, bufsize=1)
    try:
        port = sim.stdout.readline().strip()
        assert port.startswith("/dev/"), sim.stderr.read() if sim.poll() is not None else port
        assert json.loads(sim.stdout.readline())["ok"]
        with Terminal("monitor", "--plot", "--port", port, width=80, height=24) as term:
            term.wait_for("1 column = ", history=False)
            sim.stdin.write("uart " + b"run\n".hex() + "\n")      # the robot's `run`, as if typed
            sim.stdin.flush()
            assert json.loads(sim.stdout.readline())["ok"]
            end = time.monotonic() + 30
            while True:
                screen = term.screen()
                m = re.search(r"x\s+([+-][0-9.]+) mm\s+y\s+([+-][0-9.]+) mm\s+heading\s+([+-][0-9.]+)°", screen)
                if m and float(m.group(1)) > 290 and " done " in screen:
                    break
                assert time.monotonic() < end, screen
                time.sleep(0.2)
            x, y, heading = map(float, m.groups())
            assert x == pytest.approx(300, abs=5) and abs(y) < 1 and abs(heading) < 0.5
            lines = screen.splitlines()
            plot = lines[:[i for i, line in enumerate(lines) if line.startswith("1 column = ")][0]]
            (o_row,) = [r for r, line in enumerate(plot) if "o" in line]
            line = plot[o_row]
            assert line.index("→") > line.index("o") + 5          # the robot right of the start
            assert set(line[line.index("o") + 1:line.index("→")]) == {"·"}       # the trail between
            term.keys("C-c")
            term.wait_for("EXIT=0")
    finally:
        if sim.poll() is None:
            sim.stdin.write("quit\n")
            sim.stdin.flush()
            try:
                sim.wait(timeout=20)
            except subprocess.TimeoutExpired:
                sim.kill()
                sim.wait()
