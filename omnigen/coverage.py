"""Coverage of a room: metrics of a trajectory, and the strategies that plan one.

Metrics (`evaluate`): the swept area of the footprint along the trajectory (footprint.py, the
cusps' swings included) against the room's free area: coverage_pct = swept ∩ free / free;
collision_mm2 = swept outside the free area (must be 0); the planned clearance: the swept area
buffered by CLEARANCE_MM must stay inside the free area (clearance_violation_mm2 = 0); the
missed area, a polygon.

Strategies, each a `CoveragePlan` (legs and a start pose, or for the spiral an ideal Path for
the track planner):

- `spiral`: the paper's Archimedean spiral (paths.spiral, spacing = the width over the
  wheels) from the point of the free area farthest from walls and obstacles, through the track
  planner, truncated before the footprint would come within the clearance;
- `rows`: boustrophedon rows along the room's long side, joined by U-turns no tighter than
  radius_min (curvature-continuous: clothoid-like ramps of curvature), rows taken in a
  skip-row order so that every U-turn spans at least 2·radius_min, after a headland lap along
  the walls;
- `crab-rows`: rows driven alternately forwards and backwards, shifted sideways by crabbing
  (no turns); after each shift a short re-cover drives back to the wall and closes the triangle
  the diagonal shift leaves. The free area is split into cells (boustrophedon cell
  decomposition), joined by crab zig-zag transits;
- `best`: the highest coverage, ties within BEST_TIE_PCT points going to the shortest time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely

from . import footprint as fp
from . import kinematics, paths, planner, progress
from . import legs as L
from .errors import UserError
from .paths import Path

CLEARANCE_MM = 5.0          # planned distance of the footprint from walls and obstacles
BEST_TIE_PCT = 0.5
STRATEGIES = ("spiral", "rows", "crab-rows")
CRAB_TRAVEL_DEG = 14.0      # the crab shifts' travel angle from the rows (the range is ±14.5°)
MARGIN_MM = 0.5             # kept on top of the clearance where the swing bulges are computed


# ---- metrics -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Coverage:
    coverage_pct: float
    covered_mm2: float
    free_mm2: float
    collision_mm2: float             # swept area outside the free area
    clearance_violation_mm2: float   # swept area buffered by the clearance, outside the free area
    min_clearance_mm: float          # smallest distance of the swept area from walls/obstacles
    swept: shapely.Geometry = field(repr=False)
    missed: shapely.Geometry = field(repr=False)


def evaluate(room, robot, traj, clearance_mm: float = CLEARANCE_MM) -> Coverage:
    """Coverage metrics of a trajectory (legs.Trajectory) in a room."""
    swept = fp.trajectory_sweep(robot, traj)
    return evaluate_swept(room, swept, clearance_mm)


def evaluate_swept(room, swept, clearance_mm: float = CLEARANCE_MM) -> Coverage:
    free = room.free
    covered = swept.intersection(free)
    outside = swept.difference(free)
    collision = float(outside.area)
    buffered = swept.buffer(clearance_mm, quad_segs=4)
    violation = float(buffered.difference(free).area)
    if swept.is_empty:
        min_clear = math.inf
    elif collision > 1e-6:
        min_clear = 0.0
    else:       # inside the free area: from the swept area's boundary to the free area's
        min_clear = float(shapely.distance(swept.boundary, free.boundary))
    return Coverage(100.0 * covered.area / free.area, float(covered.area), float(free.area), collision,
                    violation, min_clear, swept, free.difference(swept))


# ---- plans ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CoveragePlan:
    strategy: str
    pose0: tuple                      # start pose (x_mm, y_mm, theta_rad) of the chassis centre A
    legs: tuple                       # legs.Leg sequence (empty for the spiral)
    trajectory: L.Trajectory
    path: object = None               # spiral: the ideal paths.Path for the track planner
    plan: object = None               # spiral: the planner.Plan of that path
    coverage: Coverage | None = None

    @property
    def length_mm(self) -> float:
        return self.trajectory.length_mm

    @property
    def time_s(self) -> float:
        return self.trajectory.time_s

    @property
    def cusps(self) -> int:
        return self.trajectory.cusps

    def summary(self) -> dict:
        c = self.coverage
        return {"strategy": self.strategy, "coverage_pct": round(c.coverage_pct, 2),
                "collision_mm2": round(c.collision_mm2, 3), "clearance_violation_mm2": round(c.clearance_violation_mm2, 3),
                "min_clearance_mm": round(c.min_clearance_mm, 2), "length_mm": round(self.length_mm, 1),
                "time_s": round(self.time_s, 1), "cusps": self.cusps, "legs": len(self.legs)}


def _rotate_room_geoms(room, angle: float):
    """The room's free area turned by -angle (the plan's frame: rows along x)."""
    from shapely import affinity
    return affinity.rotate(room.free, -angle, origin=(0, 0), use_radians=True)


def _to_world(pose, angle: float):
    c, s = math.cos(angle), math.sin(angle)
    x, y, th = pose
    return (c * x - s * y, s * x + c * y, th + angle)


# ---- geometry of the robot for the planners ----------------------------------------------------------
@dataclass(frozen=True)
class Body:
    """Half-extents of the straight footprint and the bulges of the swings the planners use."""
    half_length_mm: float
    half_width_mm: float
    crab_bulge_x_mm: float      # how far the swing into the shift crab reaches past the straight box
    crab_bulge_y_mm: float
    width_mm: float


def body(robot, crab_travel_deg: float = CRAB_TRAVEL_DEG) -> Body:
    s0 = L.straight_servo_deg(robot)
    box = fp.footprint(robot, s0).bounds
    a, b = box[2], box[3]
    bx = by = 0.0
    for travel in (crab_travel_deg, -crab_travel_deg):
        phi = L.crab_phi_for_travel_deg(robot, travel)
        sw = L.swing(robot, s0, s0 + phi)
        bb = fp.swept_area(robot, sw.x_mm, sw.y_mm, sw.theta_rad, sw.servo_deg).bounds
        bx = max(bx, bb[2] - a, -bb[0] - a)
        by = max(by, bb[3] - b, -bb[1] - b)
    return Body(a, b, bx, by, 2 * b)


# ---- cells --------------------------------------------------------------------------------------------
def _band_intervals(free, y0: float, y1: float):
    """x-intervals where the whole band y0..y1 is free (sorted (lo, hi) pairs)."""
    x0, _, x1, _ = free.bounds
    band = shapely.box(x0 - 1, y0, x1 + 1, y1)
    blocked = band.difference(free)
    out = []
    lo = x0 - 1
    if blocked.is_empty:
        return [(x0 - 1, x1 + 1)]
    parts = sorted((g.bounds[0], g.bounds[2]) for g in getattr(blocked, "geoms", [blocked]) if g.area > 1e-9)
    merged = []
    for a, b in parts:
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    for a, b in merged:
        if a > lo:
            out.append((lo, a))
        lo = max(lo, b)
    if lo < x1 + 1:
        out.append((lo, x1 + 1))
    return [(a, b) for a, b in out if b - a > 1e-6]


def cells(free):
    """Boustrophedon cell decomposition for rows along x: the free area cut by horizontal lines
    through the obstacles' and walls' vertices; slabs whose cross-sections continue one another
    (same interval count, overlapping) merge into one cell. Returns shapely Polygons."""
    ys = sorted({round(y, 6) for ring in _rings(free) for _, y in ring.coords})
    slabs = []
    for y0, y1 in zip(ys[:-1], ys[1:]):
        if y1 - y0 < 1e-6:
            continue
        piece = free.intersection(shapely.box(free.bounds[0] - 1, y0, free.bounds[2] + 1, y1))
        parts = [g for g in getattr(piece, "geoms", [piece]) if g.geom_type == "Polygon" and g.area > 1e-6]
        slabs.append(sorted(parts, key=lambda g: g.bounds[0]))
    out, open_cells = [], []
    for parts in slabs:
        new_open = []
        for p in parts:
            touching = [c for c in open_cells if c.intersection(p).length > 1e-6]
            if len(touching) == 1 and len(parts) == len(open_cells):
                merged = shapely.union(touching[0], p)
                new_open.append(merged)
                open_cells.remove(touching[0])
            else:
                new_open.append(p)
        out.extend(open_cells)
        open_cells = new_open
    out.extend(open_cells)
    return [shapely.normalize(c) for c in out]


def _rings(geom):
    polys = getattr(geom, "geoms", [geom])
    for p in polys:
        yield p.exterior
        yield from p.interiors


@dataclass(frozen=True)
class Row:
    y_mm: float
    x_lo_mm: float      # chassis centre range along the row
    x_hi_mm: float


def cell_rows(free, cell, bd: Body, spacing_max_mm: float, clearance_mm: float = CLEARANCE_MM):
    """Rows covering a cell: the first row's band against the cell's bottom (the wall's or the
    obstacle's clearance, else just below the cell), the last against its top, evenly spaced
    in between at no more than spacing_max_mm. Each row's x range is the free interval of its
    band (with the swing bulges and the clearance) that spans the cell."""
    cx0, cy0, cx1, cy1 = cell.bounds
    half = bd.half_width_mm + clearance_mm + bd.crab_bulge_y_mm + MARGIN_MM

    def interval(y):
        for lo, hi in _band_intervals(free, y - half, y + half):
            if lo <= cx0 + 1e-6 and hi >= cx1 - 1e-6:
                return lo, hi
        return None

    grid = np.arange(cy0 - bd.half_width_mm, cy1 + bd.half_width_mm + 1.0, 1.0)
    ok = [y for y in grid if interval(y) is not None]
    if not ok:
        return []
    # against a neighbouring cell, overlap the band that cell's rows leave (its clearance and
    # the swings' bulge); against a wall or an obstacle the feasibility limit decides
    overlap = clearance_mm + bd.crab_bulge_y_mm + 2 * MARGIN_MM + 2.0
    y_first = max(min(ok), cy0 - overlap + bd.half_width_mm)
    y_last = min(max(ok), cy1 + overlap - bd.half_width_mm)
    if y_last < y_first:
        y_first = y_last = (min(max(ok), y_first) + max(min(ok), y_last)) / 2
    n = max(1, math.ceil((y_last - y_first) / spacing_max_mm - 1e-9) + 1)
    rows = []
    for y in np.linspace(y_first, y_last, n):
        iv = interval(float(y))
        if iv is None:
            continue
        lo = iv[0] + bd.half_length_mm + clearance_mm + MARGIN_MM
        hi = iv[1] - bd.half_length_mm - clearance_mm - MARGIN_MM
        if hi > lo:
            rows.append(Row(float(y), lo, hi))
    return rows


# ---- crab-rows ------------------------------------------------------------------------------------------
class _Builder:
    """Appends legs and tracks the pose they reach (the motion model, closed loop)."""

    def __init__(self, robot, pose0):
        self.robot = robot
        self.legs: list = []
        self.pose = tuple(pose0)
        self.servo = L.straight_servo_deg(robot)

    def add(self, leg):
        if leg.length_mm < 0.05:
            return
        tr = L.simulate(self.robot, [leg], self.pose, self.servo)
        self.legs.append(leg)
        self.pose, self.servo = tr.end_pose, tr.end_servo_deg

    def pose_after_swing(self, servo_target):
        """Where the swing to servo_target leaves the chassis (the crab's yaw returns, ...)."""
        sw = L.swing(self.robot, self.servo, servo_target, self.pose)
        return float(sw.x_mm[-1]), float(sw.y_mm[-1]), float(sw.theta_rad[-1])

    def straight_to_x(self, x_target: float):
        """Straight along the heading (≈ 0 in the plan's frame, once steered straight) to x_target."""
        x, _, th = self.pose_after_swing(L.straight_servo_deg(self.robot))
        dx = x_target - x
        if abs(dx) >= 0.05:
            self.add(L.arc(abs(dx) / max(math.cos(th), 0.5), reverse=dx < 0))

    def crab_to_y(self, y_target: float, reverse: bool, travel_rad: float):
        """A crab shift from straight ahead, moving at travel_rad from the heading (+pi if
        reverse), ending at y_target."""
        phi = L.crab_phi_for_travel_deg(self.robot, math.degrees(travel_rad))
        _, y, th = self.pose_after_swing(L.crab_servo_deg(self.robot, phi))
        direction = th + math.radians(phi) + (math.pi if reverse else 0.0)
        dy = y_target - y
        length = dy / math.sin(direction)
        if length > 0.05:
            self.add(L.crab(length, phi, reverse))


def _cover_cell_crab(b: _Builder, rows, start_hi: bool, bd: Body, travel_rad: float):
    """Rows of one cell from rows[0] (robot at its x_hi if start_hi else its x_lo, heading 0)."""
    at_hi = start_hi
    for i, row in enumerate(rows):
        # drive the row to its other end
        at_hi = not at_hi
        b.straight_to_x(row.x_hi_mm if at_hi else row.x_lo_mm)
        if i + 1 == len(rows):
            break
        nxt = rows[i + 1]
        up = nxt.y_mm > row.y_mm
        # back off so the swing into the crab keeps its clearance, then shift diagonally away
        back = bd.crab_bulge_x_mm + MARGIN_MM
        b.straight_to_x(b.pose[0] - back if at_hi else b.pose[0] + back)
        sign = 1.0 if up else -1.0
        if at_hi:   # moving back (-x): reverse crab, travel pi - sign*travel
            b.crab_to_y(nxt.y_mm, True, -sign * travel_rad)
        else:
            b.crab_to_y(nxt.y_mm, False, sign * travel_rad)
        # re-cover: back to the wall end of the new row (closes the shift's triangle)
        b.straight_to_x(nxt.x_hi_mm if at_hi else nxt.x_lo_mm)
    return at_hi


def _corridor(free, y_from: float, y_to: float, x_at: float, bd: Body, clearance_mm: float = CLEARANCE_MM):
    """The chassis x range (lo, hi) inside the free interval, around x_at, that spans the whole
    band between two rows (with the swings' bulges): where a transit may zig-zag. None if
    x_at is in no such interval."""
    half = bd.half_width_mm + clearance_mm + bd.crab_bulge_y_mm + MARGIN_MM
    ivs = _band_intervals(free, min(y_from, y_to) - half, max(y_from, y_to) + half)
    iv = next(((lo, hi) for lo, hi in ivs if lo <= x_at <= hi), None)
    if iv is None:
        return None
    margin = bd.half_length_mm + clearance_mm + bd.crab_bulge_x_mm + 2 * MARGIN_MM
    lo, hi = iv[0] + margin, iv[1] - margin
    return (lo, hi) if hi > lo else None


def _transit_crab(b: _Builder, corridor, target_y: float, target_x: float, travel_rad: float):
    """From the current pose (heading 0) to (target_x, target_y) by straight legs and crab
    zig-zags inside the corridor (_corridor), which holds both ends."""
    lo, hi = corridor
    if abs(target_y - b.pose[1]) < 0.05:
        b.straight_to_x(target_x)
        return
    # start the zig-zag at the corridor's end nearer to the robot
    b.straight_to_x(min(max(b.pose[0], lo), hi))
    b.straight_to_x(lo if b.pose[0] - lo < hi - b.pose[0] else hi)
    tan = math.tan(travel_rad)
    for _ in range(200):
        dy = target_y - b.pose[1]
        if abs(dy) < 0.05:
            break
        at_hi = b.pose[0] > (lo + hi) / 2
        step = math.copysign(min(abs(dy), (hi - lo) * tan), dy)
        sign = 1.0 if step > 0 else -1.0
        if at_hi:
            b.crab_to_y(b.pose[1] + step, True, -sign * travel_rad)
        else:
            b.crab_to_y(b.pose[1] + step, False, sign * travel_rad)
    b.straight_to_x(target_x)


def plan_crab_rows(room, robot, spacing_mm: float | None = None, angle: float = 0.0,
                   travel_deg: float = CRAB_TRAVEL_DEG) -> CoveragePlan:
    """Crab rows along the x axis turned by `angle` (rad): cells, rows, shifts, transits."""
    bd = body(robot, travel_deg)
    spacing = spacing_mm or (bd.width_mm - 10.0)
    free = _rotate_room_geoms(room, angle)
    cs = cells(free)
    plans = [(c, cell_rows(free, c, bd, spacing)) for c in cs]
    plans = [(c, r) for c, r in plans if r]
    if not plans:
        raise UserError(f"{room.name}: the robot does not fit in the room (footprint {2 * bd.half_length_mm:.0f} x "
                        f"{bd.width_mm:.0f} mm plus {CLEARANCE_MM:g} mm clearance)")
    travel = math.radians(travel_deg)
    # order: cells by their lowest row; each cell upwards; the first starts at its lowest row's x_lo
    plans.sort(key=lambda cr: (cr[1][0].y_mm, cr[1][0].x_lo_mm))
    first = plans[0][1][0]
    b = _Builder(robot, (first.x_lo_mm, first.y_mm, 0.0))
    pose0 = b.pose
    remaining = list(plans)

    while remaining:
        # the next cell: the one whose nearer end row is closest (up or down), either x end,
        # reachable through a corridor that spans both rows
        best = None
        for idx, (c, rows) in enumerate(remaining):
            for order in (rows, rows[::-1]):
                for start_hi in (False, True):
                    r0 = order[0]
                    x = r0.x_hi_mm if start_hi else r0.x_lo_mm
                    d = abs(r0.y_mm - b.pose[1]) * 4 + abs(x - b.pose[0])
                    if best is not None and d >= best[0]:
                        continue
                    corridor = _corridor(free, b.pose[1], r0.y_mm, x, bd)
                    if corridor is None or not corridor[0] - 20 <= b.pose[0] <= corridor[1] + 20:
                        continue
                    best = (d, idx, order, start_hi, corridor)
        if best is None:
            raise UserError(f"{room.name}: crab-rows: no straight corridor to the next cell from "
                            f"({b.pose[0]:.0f}, {b.pose[1]:.0f}) mm (the cells left cannot be reached "
                            "without turning)")
        _, idx, order, start_hi, corridor = best
        remaining.pop(idx)
        r0 = order[0]
        x0 = r0.x_hi_mm if start_hi else r0.x_lo_mm
        if b.legs or abs(b.pose[0] - x0) > 0.05 or abs(b.pose[1] - r0.y_mm) > 0.05:
            _transit_crab(b, corridor, r0.y_mm, x0, travel)
        _cover_cell_crab(b, order, start_hi, bd, travel)
    return _finish_legs("crab-rows", room, robot, b.legs, pose0, angle)


def _finish_legs(name, room, robot, legs, pose0_plan, angle):
    pose0 = _to_world(pose0_plan, angle)
    traj = L.simulate(robot, legs, pose0)
    return CoveragePlan(name, pose0, tuple(legs), traj, coverage=evaluate(room, robot, traj))


# ---- spiral ---------------------------------------------------------------------------------------------
SPIRAL_SAMPLE_MM = 10.0     # the plan's 1 mm nodes, thinned for the sweep (<= 1.8° of heading apart)


def spiral_start(room):
    """The point of the free area farthest from walls and obstacles (pole of inaccessibility)."""
    from shapely.ops import polylabel
    free = room.free
    poly = max(getattr(free, "geoms", [free]), key=lambda g: g.area)
    p = polylabel(poly, tolerance=1.0)
    d = float(poly.boundary.distance(p))
    # a tie (a rectangle's whole mid-line is as far from the walls) goes to the centroid
    centre = poly.centroid
    if poly.contains(centre) and float(poly.boundary.distance(centre)) >= d - 1.0:
        p, d = centre, float(poly.boundary.distance(centre))
    return float(p.x), float(p.y), d


def _plan_trajectory(robot, plan, every: int):
    """A legs.Trajectory for a planner.Plan: the servos swing from straight ahead to the first
    curvature at the start (as `run` does), then follow the planned curvature."""
    idx = np.unique(np.concatenate([np.arange(0, len(plan.s_mm), every), [len(plan.s_mm) - 1]]))
    k = plan.kappa_per_mm[idx]
    servo = kinematics.inverse(robot.geometry, k).servo_deg
    x0, y0, th0 = plan.ideal.pose0
    s0 = L.straight_servo_deg(robot)
    sw = L.swing(robot, s0, servo[:, 0], (x0, y0, th0))
    xs = np.concatenate([sw.x_mm, plan.chassis_x_mm[idx]])
    ys = np.concatenate([sw.y_mm, plan.chassis_y_mm[idx]])
    th = np.concatenate([sw.theta_rad, plan.heading_rad[idx]])
    sv = np.concatenate([sw.servo_deg, servo], axis=1)
    ratio = float(np.max(kinematics.inverse(robot.geometry, k).speed_ratio))
    wheel_max = min(robot.motor.max_wheel_speed_mm_s, robot.motor.full_duty_speed_mm_s)
    v = min(robot.drive.max_speed_mm_s, wheel_max / ratio)
    time_s = L.swing_time_s(robot, s0, servo[:, 0]) + L.run_time_s(plan.length_mm, v, robot.drive.accel_mm_s2)
    return L.Trajectory(xs, ys, th, sv, np.zeros(len(xs), dtype=int), (), (), 0, plan.length_mm, time_s)


def _truncate_path(path, n: int):
    return Path(path.description + f", first {path.s_mm[n - 1]:.0f} mm", path.option, path.s_mm[:n],
                path.x_mm[:n], path.y_mm[:n], path.heading_rad[:n], path.kappa_per_mm[:n])


def plan_spiral(room, robot, spacing_mm: float | None = None, clearance_mm: float = CLEARANCE_MM) -> CoveragePlan:
    """The paper's Archimedean spiral from the free area's most inner point, through the track
    planner, truncated before the footprint (buffered by the clearance) leaves the free area."""
    spacing = spacing_mm or kinematics.width_over_wheels_mm(robot.geometry)
    cx, cy, inradius = spiral_start(room)
    # one turn past the nearest wall is enough: the truncation stops before it
    turns = inradius / spacing + 1.0
    while paths.spiral_arc_length_mm(spacing, 2 * math.pi * turns) > paths.MAX_LENGTH_MM:
        turns *= 0.95
    base = paths.spiral(spacing, turns)
    ideal = paths.Path(f"{base.description}, centred at ({cx:.0f}, {cy:.0f}) mm", base.option, base.s_mm,
                       base.x_mm + cx, base.y_mm + cy, base.heading_rad, base.kappa_per_mm)
    free = room.free
    shapely.prepare(free)
    every = max(1, int(round(SPIRAL_SAMPLE_MM / ideal.spacing_mm)))
    for _ in range(6):
        pl = planner.plan(ideal, robot, "track")
        traj = _plan_trajectory(robot, pl, every)
        pieces = fp.sweep_pieces(robot, traj.x_mm, traj.y_mm, traj.theta_rad, traj.servo_deg)
        ok = shapely.contains(free, shapely.buffer(pieces, clearance_mm, quad_segs=4))
        if ok.all():
            break
        bad = int(np.argmin(ok))
        if bad == 0:
            raise UserError(f"{room.name}: spiral: the robot does not fit at the spiral's start ({cx:.0f}, "
                            f"{cy:.0f}) mm")
        # the plan node of the last good sample, back to the ideal path's s there (less a step)
        n_swing = len(traj.x_mm) - len(np.unique(np.concatenate([np.arange(0, len(pl.s_mm), every),
                                                                 [len(pl.s_mm) - 1]])))
        node = max(0, (bad - n_swing)) * every
        s_cut = float(pl.ideal_s_mm[min(node, len(pl.ideal_s_mm) - 1)]) - 2 * SPIRAL_SAMPLE_MM
        n = int(np.searchsorted(ideal.s_mm, s_cut))
        if n < 3:
            raise UserError(f"{room.name}: spiral: the room is too small for the spiral's first turn")
        ideal = _truncate_path(ideal, n)
    else:
        raise UserError(f"{room.name}: spiral: could not truncate the spiral inside the room")
    return CoveragePlan("spiral", ideal.pose0, (), traj, ideal, pl, evaluate(room, robot, traj))


# ---- rows: boustrophedon with U-turns ---------------------------------------------------------------------
RAMP_MM = 30.0              # curvature ramps into and out of the turns (within the servo slew limit)


def _quarter_legs(robot, sign: float):
    """A curvature-continuous quarter turn (sign +1 left): ramp, arc at radius_min, ramp."""
    k = sign * 0.999 / kinematics.radius_min_mm(robot)
    arc_len = (math.pi / 2 - abs(k) * RAMP_MM) / abs(k)
    return [L.arc(RAMP_MM, 0.0, k), L.arc(arc_len, k), L.arc(RAMP_MM, k, 0.0)]


def _quarter_shift(robot):
    """(along, across) displacement of a left quarter turn from heading 0, and the sweep's
    reach beyond the turn's end line across and its start line along."""
    tr = L.simulate(robot, _quarter_legs(robot, 1.0))
    x, y, _ = tr.end_pose
    bb = fp.trajectory_sweep(robot, tr).bounds
    return x, y, bb


def plan_rows(room, robot, spacing_mm: float | None = None, angle: float = 0.0) -> CoveragePlan:
    """Boustrophedon rows along x (turned by `angle`) in a room that is one cell: a headland
    lap along the walls, then the inner rows in a skip-row order joined by U-turns of
    radius_min (two quarter turns and a straight between them)."""
    bd = body(robot)
    c = CLEARANCE_MM + MARGIN_MM
    free = _rotate_room_geoms(room, angle)
    cs = cells(free)
    if len(cs) != 1 or len(room.obstacles):
        raise UserError(f"{room.name}: rows: only rooms without obstacles and of one cell are planned with "
                        "U-turns (use crab-rows, which splits the room into cells)")
    x0, y0, x1, y1 = cs[0].bounds
    if not cs[0].equals(shapely.box(x0, y0, x1, y1)):
        raise UserError(f"{room.name}: rows: only rectangular rooms are planned with U-turns (use crab-rows)")
    b = bd.half_width_mm
    along, across, qb = _quarter_shift(robot)
    # a turn reaches qb[2] along from its start; it bulges outwards by `out` (steering left
    # slides the chassis right, and the footprint is wider at radius_min), so the lap keeps
    # that much more from the walls
    out = max(0.0, -qb[1] - b)
    turn_reach = qb[2]
    row_lo, row_hi = x0 + c + turn_reach, x1 - c - turn_reach
    ya, yb = y0 + c + b + out, y1 - c - b - out
    spacing = spacing_mm or (bd.width_mm - 10.0)
    n = max(2, math.ceil((yb - ya) / spacing - 1e-9) + 1)
    ys = np.linspace(ya, yb, n)
    step = ys[1] - ys[0]
    skip = math.ceil((2 * across) / step - 1e-9)
    if row_hi <= row_lo or n - 2 < 1:
        raise UserError(f"{room.name}: rows: the room is too small for U-turns of radius_min")
    # the lap: bottom from (row_hi, ya) to the right wall, up, left along the top, down, back
    xl, xr = x0 + c + b + out, x1 - c - b - out        # the lap's sides, heading along y
    lap_start = (row_hi, ya, 0.0)
    bl = _Builder(robot, lap_start)
    # bottom side to the right corner, quarter turn, right side, ...
    sides = [(xr - along, 0), (yb - along, 1), (xl + along, 2), (ya + along, 3)]
    for target, side in sides:
        dist = abs(target - bl.pose[side % 2])
        if dist > 0.05:
            bl.add(L.arc(dist))
        for leg in _quarter_legs(robot, 1.0):
            bl.add(leg)
    # back along the bottom to the lap's start
    dist = lap_start[0] - bl.pose[0]
    if dist > 0.05:
        bl.add(L.arc(dist))
    # inner rows in a skip order: |row change| >= skip, visiting 1 .. n-2 once
    order = _skip_order(n, skip)
    if order is None:
        raise UserError(f"{room.name}: rows: no skip-row order with U-turns of radius_min for {n} rows")
    heading_pos = True      # at row 0's x_hi end, heading +x
    for j in order:
        dy = ys[j] - bl.pose[1]
        sgn = (1.0 if dy > 0 else -1.0) * (1.0 if heading_pos else -1.0)
        for leg in _quarter_legs(robot, sgn):
            bl.add(leg)
        conn = abs(ys[j] - bl.pose[1]) - across
        if conn > 0.05:
            bl.add(L.arc(conn))
        for leg in _quarter_legs(robot, sgn):
            bl.add(leg)
        heading_pos = not heading_pos
        bl.add(L.arc(abs((row_hi if heading_pos else row_lo) - bl.pose[0])))
    return _finish_legs("rows", room, robot, bl.legs, lap_start, angle)


def _skip_order(n: int, skip: int):
    """An order of rows 1..n-2, starting from row 0, each step changing the row by >= skip
    (depth-first, nearest first)."""
    todo = set(range(1, n - 1))
    order: list[int] = []

    def dfs(cur):
        if not todo:
            return True
        for j in sorted(todo, key=lambda r: (abs(r - cur), r)):
            if abs(j - cur) >= skip:
                todo.remove(j)
                order.append(j)
                if dfs(j):
                    return True
                order.pop()
                todo.add(j)
        return False
    return order if dfs(0) else None


# ---- choosing ---------------------------------------------------------------------------------------------
ROW_ANGLES = (0.0, math.pi / 2)     # rows along the room's x axis, or along its y axis


def _valid(p: CoveragePlan) -> bool:
    return p.coverage.collision_mm2 <= 1e-6 and p.coverage.clearance_violation_mm2 <= 1e-6


def plan(room, robot, strategy: str = "best") -> CoveragePlan:
    """One strategy's plan (rows and crab-rows: the better of the two row directions), or for
    `best` the plan with the highest coverage among those without collision, ties within
    BEST_TIE_PCT points going to the shortest time."""
    if strategy == "best":
        candidates, why = [], []
        with progress.bar("planning the room", total=len(STRATEGIES), unit="strategy") as bar:
            for name in STRATEGIES:
                bar.describe(f"planning the room: {name}")
                try:
                    candidates.append(plan(room, robot, name))
                except UserError as e:      # a strategy that cannot plan this room takes no part
                    why.append(str(e).removeprefix(f"{room.name}: ").removeprefix(f"{name}: "))
                    why[-1] = f"{name}: {why[-1]}"
                bar.update()
        valid = [p for p in candidates if _valid(p)]
        if not valid:
            why += [f"{p.strategy}: collides ({p.coverage.collision_mm2:.0f} mm² outside the free area)"
                    for p in candidates]
            raise UserError(f"{room.name}: no strategy plans this room without collision ({'; '.join(why)})")
        return _pick(valid)
    if strategy == "spiral":
        return plan_spiral(room, robot)
    if strategy not in ("rows", "crab-rows"):
        raise UserError(f"--strategy: unknown strategy (got {strategy!r}; expected one of "
                        f"{', '.join(STRATEGIES)}, best)")
    fn = plan_rows if strategy == "rows" else plan_crab_rows
    out, err = [], None
    for angle in ROW_ANGLES:
        try:
            out.append(fn(room, robot, angle=angle))
        except UserError as e:
            err = err or e
    if not out:
        raise err
    valid = [p for p in out if _valid(p)]
    return _pick(valid or out)


def _pick(plans):
    top = max(p.coverage.coverage_pct for p in plans)
    near = [p for p in plans if p.coverage.coverage_pct >= top - BEST_TIE_PCT]
    return min(near, key=lambda p: p.time_s)
