"""The robot's outline over its wheels, and the area it sweeps along a trajectory.

The footprint in a steering state is the convex hull of the four wheels' rectangles (length
2·wheel_radius along the wheel's heading, width wheel_width across it) centred on their
contact points D, which the servo angles place (kinematics.contact_xy_mm). The chassis
itself is assumed to lie inside that hull. Along a trajectory (legs.Trajectory: poses and
servo angles per sample, the cusps' swings included) the swept area is the union of the hulls
of consecutive footprints: exact for a translation, within a sagitta of the rotation per
sample otherwise (2° per sample: < 0.05 mm for this robot).
"""
from __future__ import annotations

import math

import numpy as np
import shapely

from . import kinematics
from ..errors import UserError

_CORNERS = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=float)


def wheel_corners_mm(robot, servo_deg) -> np.ndarray:
    """Robot-frame corners of the four wheel rectangles for servo angles (4, N): (N, 16, 2)."""
    g = robot.geometry
    servo = np.atleast_2d(np.asarray(servo_deg, dtype=float).T).T
    out = np.empty((servo.shape[1], 16, 2))
    for i, m in enumerate(kinematics.MODULES):
        cx, cy = kinematics.pivot_xy_mm(g, m)
        link = math.atan2(cy, cx) + np.radians(servo[i])
        dx, dy = cx + g.link_mm * np.cos(link), cy + g.link_mm * np.sin(link)
        psi = link - kinematics.SIDE_X[m] * kinematics.SIDE_Y[m] * math.radians(g.link_wheel_angle_deg)
        ux, uy = np.cos(psi), np.sin(psi)
        a, b = g.wheel_radius_mm, g.wheel_width_mm / 2
        for j, (p, q) in enumerate(_CORNERS):
            out[:, 4 * i + j, 0] = dx + p * a * ux - q * b * uy
            out[:, 4 * i + j, 1] = dy + p * a * uy + q * b * ux
    return out


def footprint(robot, servo_deg, pose=(0.0, 0.0, 0.0)) -> shapely.Polygon:
    """The footprint polygon for one steering state (4,) at a pose (x, y, theta)."""
    pts = wheel_corners_mm(robot, np.reshape(servo_deg, (4, 1)))[0]
    return shapely.convex_hull(shapely.multipoints(_to_world(pts[None], *[np.array([v]) for v in pose])[0]))


# The narrowest cleaning stripe planned: rows are spaced 10 mm under its width, so at 10 mm or
# less they did not advance (one row was planned, 0.03 % of a 3 x 2 m room cleaned), and a 20 mm
# stripe took over five minutes for that room; at 50 mm it takes 7 s of CPU.
MIN_STRIPE_MM = 50.0


def straight_hull_mm(robot) -> tuple[float, float]:
    """(half length, width) of the wheels' hull straight ahead, about point A: what a
    [cleaning] stripe must lie within."""
    box = footprint(robot, kinematics.inverse(robot.geometry, [0.0]).servo_deg[:, 0]).bounds
    return box[2], 2 * box[3]


def check_stripe(robot) -> None:
    """A [cleaning] stripe the planners take: at least MIN_STRIPE_MM wide and within the hull
    straight ahead. UserError naming the robot file and the key; the loader calls it, so a file
    is refused before anything is planned (omnigen generate, angles, sim without a room too)."""
    c = robot.cleaning
    if c is None:
        return
    half_length, width = straight_hull_mm(robot)
    if c.width_mm < MIN_STRIPE_MM:
        raise UserError(f"{robot.path}: cleaning.width_mm: narrower than the planners take (got {c.width_mm:g}; "
                        f"expected at least {MIN_STRIPE_MM:g} mm, up to the wheels' hull {width:.1f} mm)")
    if c.width_mm > width + 1e-9:
        raise UserError(f"{robot.path}: cleaning.width_mm: wider than the wheels' hull (got {c.width_mm:g}; "
                        f"expected at most {width:.1f} mm)")
    if abs(c.offset_mm) > half_length:
        raise UserError(f"{robot.path}: cleaning.offset_mm: outside the wheels' hull (got {c.offset_mm:g}; "
                        f"expected within ±{half_length:.1f} mm)")


def extent_mm(robot, servo_deg) -> tuple[float, float]:
    """Length (robot x) and width (robot y) of the footprint's box in the robot frame."""
    pts = wheel_corners_mm(robot, np.reshape(servo_deg, (4, 1)))[0]
    return float(np.ptp(pts[:, 0])), float(np.ptp(pts[:, 1]))


def _to_world(pts, x, y, th):
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    out = np.empty_like(pts)
    out[..., 0] = x[:, None] + c * pts[..., 0] - s * pts[..., 1]
    out[..., 1] = y[:, None] + s * pts[..., 0] + c * pts[..., 1]
    return out


def footprints(robot, x, y, theta, servo_deg) -> np.ndarray:
    """World footprint polygons at each sample (array of shapely Polygons)."""
    pts = _to_world(wheel_corners_mm(robot, servo_deg), np.asarray(x), np.asarray(y), np.asarray(theta))
    n = pts.shape[0]
    mp = shapely.multipoints(pts.reshape(-1, 2), indices=np.repeat(np.arange(n), 16))
    return shapely.convex_hull(mp)


def sweep_pieces(robot, x, y, theta, servo_deg) -> np.ndarray:
    """Hulls of each pair of consecutive footprints (one per step; one footprint if a single
    sample): the pieces whose union is the swept area."""
    pts = _to_world(wheel_corners_mm(robot, servo_deg), np.asarray(x, float), np.asarray(y, float),
                    np.asarray(theta, float))
    n = pts.shape[0]
    if n == 1:
        return shapely.convex_hull(shapely.multipoints(pts.reshape(-1, 2), indices=np.zeros(16, int)))
    pair = np.concatenate([pts[:-1], pts[1:]], axis=1)            # (n-1, 32, 2)
    mp = shapely.multipoints(pair.reshape(-1, 2), indices=np.repeat(np.arange(n - 1), 32))
    return shapely.convex_hull(mp)


def swept_area(robot, x, y, theta, servo_deg, grid_size: float | None = None):
    """The area the footprint sweeps along samples of pose and servo angles (shapely geometry)."""
    pieces = sweep_pieces(robot, x, y, theta, servo_deg)
    return shapely.union_all(np.atleast_1d(pieces), grid_size=grid_size)


def trajectory_sweep(robot, traj, grid_size: float | None = None):
    """The swept area of a legs.Trajectory."""
    return swept_area(robot, traj.x_mm, traj.y_mm, traj.theta_rad, traj.servo_deg, grid_size)


def stripe_sweep(robot, x, y, theta):
    """The floor the cleaning stripe (robot.cleaning: a segment of width_mm across the chassis at
    offset_mm along it) sweeps along pose samples: the union of the hulls of its consecutive
    positions (None without [cleaning])."""
    c = robot.cleaning
    if c is None:
        return None
    seg = np.array([[[c.offset_mm, -c.width_mm / 2], [c.offset_mm, c.width_mm / 2]]])
    x, y, th = (np.atleast_1d(np.asarray(v, float)) for v in (x, y, theta))
    pts = _to_world(np.repeat(seg, len(x), axis=0), x, y, th)          # (n, 2, 2)
    if len(x) == 1:
        return shapely.LineString(pts[0])
    quad = np.concatenate([pts[:-1], pts[1:]], axis=1)                  # (n-1, 4, 2)
    hulls = shapely.convex_hull(shapely.multipoints(quad))
    return shapely.union_all(hulls)
