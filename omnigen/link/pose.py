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
