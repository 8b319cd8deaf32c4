"""Where the robot is, dead-reckoned from what its firmware reports: the chassis centre A's x, y
and heading, integrated from the status samples' commanded speed `v` (mm/s at A), curvature `k`
(κ·2³², 1/mm) and crab angle `phi` (0.01°) over their tick counter `t` (50 Hz).

It is the commanded motion, not a measured one: wheel slip, a wrong gain or the modules' swing
into a crab (a small yaw) are not in it, and between two samples the steering is taken as the
earlier one's, the speed as the mean of both. A sensor's pose can replace it behind the same
`update(status) -> Pose`. Start: the origin, heading along +x; a reset of the firmware (its tick
counter going back) keeps the pose and starts integrating again.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

TICK_HZ = 50.0


@dataclass(frozen=True)
class Pose:
    x_mm: float = 0.0
    y_mm: float = 0.0
    heading_rad: float = 0.0

    @property
    def heading_deg(self) -> float:
        """Heading in (-180°, 180°]."""
        h = math.degrees(self.heading_rad) % 360.0
        return h - 360.0 if h > 180.0 else h

    def text(self) -> str:
        return f"x {self.x_mm:+8.1f} mm  y {self.y_mm:+8.1f} mm  heading {self.heading_deg:+6.1f}°"


def step(pose: Pose, ds_mm: float, kappa_per_mm: float, crab_rad: float) -> Pose:
    """The pose after ds_mm along an arc of curvature kappa, or a crab at crab_rad (no yaw)."""
    th = pose.heading_rad
    if crab_rad:
        return Pose(pose.x_mm + ds_mm * math.cos(th + crab_rad), pose.y_mm + ds_mm * math.sin(th + crab_rad), th)
    if abs(kappa_per_mm * ds_mm) < 1e-9:
        return Pose(pose.x_mm + ds_mm * math.cos(th), pose.y_mm + ds_mm * math.sin(th), th + kappa_per_mm * ds_mm)
    th1 = th + kappa_per_mm * ds_mm
    return Pose(pose.x_mm + (math.sin(th1) - math.sin(th)) / kappa_per_mm,
                pose.y_mm - (math.cos(th1) - math.cos(th)) / kappa_per_mm, th1)


class DeadReckoning:
    """Feed it every status sample as it comes (`update`); `pose` is the latest."""

    def __init__(self, pose: Pose | None = None):
        self.pose = pose or Pose()
        self._last: dict | None = None

    def update(self, st: dict) -> Pose:
        last, self._last = self._last, st
        if last is None or st["t"] <= last["t"]:
            return self.pose
        dt_s = (st["t"] - last["t"]) / TICK_HZ
        ds = 0.5 * (last["v"] + st["v"]) * dt_s
        self.pose = step(self.pose, ds, last["k"] / 2.0**32, math.radians(last["phi"] / 100.0))
        return self.pose


# ---- a small live plot of the pose, in the terminal -------------------------------------------------
# A terminal cell is about twice as tall as it is wide: a row spans CELL_ASPECT columns' worth of
# floor, so that a circle driven looks round.
CELL_ASPECT = 2.0
ARROWS = "→↗↑↖←↙↓↘"          # the robot, by its heading to the nearest 45°


def arrow(heading_rad: float) -> str:
    return ARROWS[round(math.degrees(heading_rad) / 45.0) % 8]


def plot_lines(trail, pose: Pose, width: int, height: int) -> list[str]:
    """The dead-reckoned path as `height` lines of `width` characters: the trail `·` (x, y
    points in mm, joined by lines from the start), the start `o`, the robot as an arrow along its heading, +x to the right and
    +y up, one scale for both axes (the whole trail and the start in view), then a line with
    the scale. A plot too small to draw (under 10 x 4) is that line alone."""
    pts = [(0.0, 0.0), *((float(x), float(y)) for x, y in trail), (pose.x_mm, pose.y_mm)]
    rows, cols = height - 1, width
    if cols < 10 or rows < 3:
        return [f"x {pose.x_mm:+.0f} y {pose.y_mm:+.0f} mm"[:width]]
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    span_x, span_y = max(xs) - min(xs), max(ys) - min(ys)
    # mm per column: the whole span in view, with a cell's margin; at least 10 mm a column
    mm_col = max(10.0, span_x / (cols - 2), span_y / ((rows - 2) * CELL_ASPECT))
    mm_row = mm_col * CELL_ASPECT
    cx, cy = (max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2
    grid = [[" "] * cols for _ in range(rows)]

    def put(x: float, y: float, ch: str) -> None:
        c = int(round((x - cx) / mm_col + (cols - 1) / 2))
        r = int(round((rows - 1) / 2 - (y - cy) / mm_row))
        if 0 <= r < rows and 0 <= c < cols:
            grid[r][c] = ch
    # the trail as lines between its points (a sample every 100 ms can be cells apart), half a
    # column a step, at most a plot's width of steps a segment
    for (x0, y0), (x1, y1) in zip(pts[:-1], pts[1:]):
        n = min(2 * cols, math.ceil(math.hypot(x1 - x0, (y1 - y0) / CELL_ASPECT) / (mm_col / 2)))
        for i in range(n + 1):
            put(x0 + (x1 - x0) * i / max(n, 1), y0 + (y1 - y0) * i / max(n, 1), "·")
    put(0.0, 0.0, "o")
    put(pose.x_mm, pose.y_mm, arrow(pose.heading_rad))
    scale = f"1 column = {mm_col:.0f} mm, 1 row = {mm_row:.0f} mm; o: start, arrow: the robot"
    return ["".join(r) for r in grid] + [scale[:width]]
