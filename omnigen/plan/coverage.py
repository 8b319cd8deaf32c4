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
  (no turns): a crab away from the wall and one back to it, ending at the next row's end. The
  free area is split into cells (boustrophedon cell decomposition), joined by crab zig-zag
  transits; a narrow cell is one zig-zag across it;
- `best`: the highest coverage, ties within BEST_TIE_PCT points going to the shortest time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import shapely

from ..model import footprint as fp
from . import cspace, paths, planner
from ..model import kinematics
from .. import progress
from . import legs as L
from ..errors import UserError
from ..twin import sched as sched_format
from .paths import Path

CLEARANCE_MM = 5.0          # planned distance of the footprint from walls and obstacles
BEST_TIE_PCT = 0.5
STRATEGIES = ("spiral", "rows", "crab-rows")
CRAB_TRAVEL_DEG = 14.0      # the crab shifts' travel angle from the rows (the range is ±14.5°)
# the crab values the schedule tries either side of a planned crab's (cover_schedule: making good
# the servo ticks' rounding; a pair's search is narrower), so a crab may be commanded this much
# farther out than planned
CRAB_SEARCH_CDEG = 8
ISOTROPIC_WEIGHTS = (1.0, 1.0)  # a wheel sliding across as easily as along: the softest contact there is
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
    # with [cleaning]: coverage_pct, covered_mm2 and missed are the cleaning stripe's, this the hull's
    hull_coverage_pct: float | None = None
    cleaned: shapely.Geometry | None = field(default=None, repr=False)

    @property
    def covering(self):
        """What counts as covered: the stripe's sweep with [cleaning], else the hull's."""
        return self.cleaned if self.cleaned is not None else self.swept


def evaluate(room, robot, traj, clearance_mm: float = CLEARANCE_MM) -> Coverage:
    """Coverage metrics of a trajectory (legs.Trajectory) in a room."""
    swept = fp.trajectory_sweep(robot, traj)
    return evaluate_swept(room, swept, clearance_mm, fp.stripe_sweep(robot, traj.x_mm, traj.y_mm, traj.theta_rad))


def evaluate_swept(room, swept, clearance_mm: float = CLEARANCE_MM, cleaned=None) -> Coverage:
    """Coverage metrics of a swept area (the hull's); `cleaned`: the cleaning stripe's sweep."""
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
    hull_pct = 100.0 * covered.area / free.area
    if cleaned is None:
        return Coverage(hull_pct, float(covered.area), float(free.area), collision, violation, min_clear, swept,
                        free.difference(swept))
    clean = cleaned.intersection(free)
    return Coverage(100.0 * clean.area / free.area, float(clean.area), float(free.area), collision, violation,
                    min_clear, swept, free.difference(cleaned), hull_pct, cleaned)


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
    reach: "Reach | None" = None     # the floor this strategy's footprint can touch, and the rest
    directions: tuple = ()            # crab rows per part of the floor: each part's row direction (deg), in order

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
                "time_s": round(self.time_s, 1), "cusps": self.cusps, "legs": len(self.legs),
                **({"hull_coverage_pct": round(c.hull_coverage_pct, 2)} if c.hull_coverage_pct is not None else {}),
                **(self.reach.summary(c.covering) if self.reach is not None else {}),
                **({"row_directions_deg": list(self.directions)} if self.directions else {})}


def _rotate_room_geoms(room, angle: float):
    """The room's free area turned by -angle (the plan's frame: rows along x)."""
    from shapely import affinity
    return affinity.rotate(room.free, -angle, origin=(0, 0), use_radians=True)


# Walls and furniture of many short, nearly collinear edges (a round table's 128-gon) are planned
# around as rings of fewer vertices within this tolerance: furniture grown by it, walls moved in
# by it, so the planned floor lies within the exact one (evaluate checks the sweep, clearance and
# collision against the exact polygons). Only corners where the outline turns by at most
# SIMPLIFY_TURN_DEG go (a wall's 1 mm notch or a box's corners stay), and a ring that loses no
# corner but collinear ones is kept exactly as it is.
SIMPLIFY_MM = 1.0
SIMPLIFY_TURN_DEG = 15.0


def _thinned(pts: np.ndarray, tol: float, max_turn_rad: float) -> np.ndarray:
    """The corners of a ring (unclosed, n x 2) left when runs of corners that turn by at most
    max_turn_rad, each within tol of the chord that replaces them, are dropped."""
    n = len(pts)
    d_in, d_out = pts - np.roll(pts, 1, axis=0), np.roll(pts, -1, axis=0) - pts
    turn = np.abs(np.arctan2(d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0], np.sum(d_in * d_out, axis=1)))
    sharp = np.flatnonzero(turn > max_turn_rad)
    start = int(sharp[0]) if len(sharp) else 0
    p = np.roll(pts, -start, axis=0)
    t = np.roll(turn, -start)
    p = np.concatenate([p, p[:1]])              # back to the start, which is kept
    keep, i = [0], 0
    while i < n:
        j = i + 1
        while j < n and t[j] <= max_turn_rad:
            a, c = p[i], p[j + 1]
            mid = p[i + 1:j + 1]
            ab = c - a
            length = math.hypot(*ab)
            dist = np.abs(ab[0] * (mid[:, 1] - a[1]) - ab[1] * (mid[:, 0] - a[0])) / length if length > 0 else \
                np.hypot(*(mid - a).T)
            if np.max(dist) > tol:
                break
            j += 1
        keep.append(j)
        i = j
    return p[keep[:-1]]


def _simplified_ring(coords, tol: float, grow: float):
    """A ring's polygon with its nearly collinear corners thinned within tol (_thinned) and moved
    out by `grow` (in: < 0), so that it contains (grow > 0) or lies within (grow < 0) the ring's
    polygon; None when thinning keeps every corner but collinear ones."""
    ring = shapely.LinearRing(coords)
    pts = np.asarray(ring.coords)[:-1, :2]
    thin = _thinned(pts, tol, math.radians(SIMPLIFY_TURN_DEG))
    if len(thin) >= len(shapely.simplify(ring, 0.0).coords) - 1 or len(thin) < 3:
        return None
    poly = shapely.Polygon(thin)
    if not poly.is_valid or poly.area <= 0:
        return None
    return poly.buffer(grow, join_style="mitre", mitre_limit=2.0)


def planning_free(free, tol: float = SIMPLIFY_MM):
    """The free area the crab rows are planned in: `free` with every ring whose vertices thin
    within tol (_simplified_ring) replaced by the thinned ring, moved by tol (plus a hundredth)
    to the side that keeps the result within `free`. `free` itself when no ring thins."""
    parts, changed = [], False
    step = tol * 1.01
    for poly in getattr(free, "geoms", [free]):
        if poly.geom_type != "Polygon" or poly.is_empty:
            continue
        outer = _simplified_ring(poly.exterior.coords, tol, -step)
        holes = [_simplified_ring(r.coords, tol, step) for r in poly.interiors]
        if outer is None and all(h is None for h in holes):
            parts.append(poly)
            continue
        changed = True
        outer_poly = shapely.Polygon(poly.exterior.coords) if outer is None else outer
        hole_polys = [shapely.Polygon(r.coords) if h is None else h for r, h in zip(poly.interiors, holes)]
        keep = shapely.difference(outer_poly, shapely.union_all(hole_polys)) if hole_polys else outer_poly
        parts.append(shapely.intersection(keep, poly))
    if not changed:
        return free
    return shapely.union_all(parts) if parts else free


def _to_world(pose, angle: float):
    c, s = math.cos(angle), math.sin(angle)
    x, y, th = pose
    return (c * x - s * y, s * x + c * y, th + angle)


# ---- the crab angle a plan may use -------------------------------------------------------------------
_MARGINS: dict = {}


def crab_margin_deg(robot) -> float:
    """The crab range a plan keeps free at each end for the heading hold's crab correction: 0
    without a gyro ([imu]); with one, what the correction needs on the softest floor.

    The swing into a crab yaws the chassis; the planner predicts that yaw with its contact
    model, and on a floor whose wheels slide across more easily it is larger (a monotonic
    function of the side-slip weight; isotropic contact, weight 1, is the end: a wheel does not
    slide across more easily than it rolls). A crab carrying the plan's heading turns its wheels
    by the difference to travel in the planned direction, and turning them further yaws the
    chassis further, so a crab planned at hi - M needs the correction M that solves
    M = yaw_plan(hi - M) - yaw_floor(hi) when it reaches the range's end hi exactly (for the
    paper robot 2.11°; the fixed point's iteration contracts by the yaw's slope, 0.4), plus
    the schedule's search either side of a planned crab (CRAB_SEARCH_CDEG): 2.19°. Within the
    correction's own bound (HEADING_DPHI_MAX_CDEG: more margin than it can use is none) and
    half the crab range (a robot with a short range keeps crabs to plan with)."""
    if robot.imu is None:
        return 0.0
    key = L._robot_key(robot)
    if key not in _MARGINS:
        from .firmware_config import HEADING_DPHI_MAX_CDEG
        bound = HEADING_DPHI_MAX_CDEG / 100.0
        lo, hi = L.crab_range_deg(robot)
        need = 0.0
        for end, sgn in ((hi, 1.0), (lo, -1.0)):
            floor_yaw = math.degrees(L.crab_yaw_rad(robot, end, ISOTROPIC_WEIGHTS))

            def short(m):   # the correction a crab planned at end - m needs past m (> 0: too little margin)
                return sgn * (math.degrees(L.crab_yaw_rad(robot, end - sgn * m)) - floor_yaw) - m
            # the fixed point exists where the yaw turns by less than the wheels do (on either
            # floor): otherwise the correction's own yaw outruns it, and it runs to its bound
            at = [end - sgn * bound * k / 5 for k in range(6)]
            steep = any(abs(math.degrees(L.crab_yaw_rad(robot, a, w) - L.crab_yaw_rad(robot, b, w))) >= abs(a - b)
                        for w in (ISOTROPIC_WEIGHTS, (kinematics.ROLLING_WEIGHT, kinematics.SLIDING_WEIGHT))
                        for a, b in zip(at, at[1:]))
            if steep or short(bound) > 0:
                need = bound
                continue
            a, b = 0.0, bound           # short() falls with m (the yaw's slope is below 1): bisect
            if short(a) > 0:
                for _ in range(40):
                    a, b = (a, (a + b) / 2) if short((a + b) / 2) <= 0 else ((a + b) / 2, b)
                need = max(need, b)
        _MARGINS[key] = max(0.0, min(bound, need + CRAB_SEARCH_CDEG / 100.0, hi / 2, -lo / 2))
    return _MARGINS[key]


def crab_travel_deg(robot) -> float:
    """The crab shifts' travel angle from the rows for this robot: CRAB_TRAVEL_DEG, or less where
    that would plan a crab within crab_margin_deg of the crab range's ends (a robot with a
    gyro: 13.20° for the paper robot, its crabs at ±21.81°, not ±23.12°)."""
    m = crab_margin_deg(robot)
    if m == 0.0:
        return CRAB_TRAVEL_DEG
    lo, hi = L.crab_range_deg(robot)
    reach = min(L.crab_travel_for_phi_deg(robot, hi - m), -L.crab_travel_for_phi_deg(robot, lo + m))
    return min(CRAB_TRAVEL_DEG, reach)


# ---- geometry of the robot for the planners ----------------------------------------------------------
@dataclass(frozen=True)
class Body:
    """Half-extents of the straight footprint and the bulges of the swings the planners use."""
    half_length_mm: float
    half_width_mm: float
    crab_bulge_x_mm: float      # how far the swing into the shift crab reaches past the straight box
    crab_bulge_y_mm: float
    width_mm: float


def body(robot, travel_deg: float | None = None) -> Body:
    """travel_deg: the crab shifts' travel angle (None: crab_travel_deg(robot))."""
    travel_deg = crab_travel_deg(robot) if travel_deg is None else travel_deg
    s0 = L.straight_servo_deg(robot)
    a, width = fp.straight_hull_mm(robot)
    b = width / 2
    bx = by = 0.0
    for travel in (travel_deg, -travel_deg):
        phi = L.crab_phi_for_travel_deg(robot, travel)
        sw = L.swing(robot, s0, s0 + phi)
        bb = fp.swept_area(robot, sw.x_mm, sw.y_mm, sw.theta_rad, sw.servo_deg).bounds
        bx = max(bx, bb[2] - a, -bb[0] - a)
        by = max(by, bb[3] - b, -bb[1] - b)
    return Body(a, b, bx, by, 2 * b)


MIN_STRIPE_MM = fp.MIN_STRIPE_MM      # the narrowest cleaning stripe planned (omnigen.model.footprint)


def stripe(robot, bd: Body) -> tuple[float, float]:
    """(width, offset along the chassis) of what is cleaned: [cleaning]'s stripe, else the
    hull (its width, centred). UserError if the stripe does not lie within the hull (a robot
    made in code: a loaded file was checked as it loaded)."""
    c = robot.cleaning
    if c is None:
        return bd.width_mm, 0.0
    fp.check_stripe(robot)
    return c.width_mm, c.offset_mm


# ---- where the robot can be: rows' region, transits' region, the reachable floor ---------------------
@dataclass(frozen=True)
class Space:
    """The plan frame's regions for one row direction (cspace.py): `rows` where the centre may
    drive a row (the straight footprint with the clearance, and across the rows the swings'
    bulge), `transit` where it may also swing into a crab and crab (the bulge along the rows
    too); the component the plan starts in (`rows_main`, `transit_main`); and the floor."""
    rows: shapely.Geometry
    transit: shapely.Geometry
    rows_main: shapely.Geometry
    transit_main: shapely.Geometry
    reachable: shapely.Geometry     # free floor the footprint touches from rows_main
    narrow: shapely.Geometry        # free floor no position of the footprint touches
    cut_off: shapely.Geometry       # touched from other components, not from the start's


GRID_MM = 1e-4
EDGE_MM = 12.0      # the strip along walls and furniture the clearance and the swings' margins keep


def _touch(geom, bd: Body, stripe_wo, bulge: bool):
    """The floor touched from centre positions `geom`: the hull's box (with the swings' bulge if
    `bulge`), or with [cleaning] the stripe (width, offset)."""
    if stripe_wo is not None:
        from shapely import affinity
        return affinity.translate(cspace.dilate_box(geom, 0.0, stripe_wo[0] / 2), stripe_wo[1], 0.0)
    if bulge:
        return cspace.dilate_box(geom, bd.half_length_mm + bd.crab_bulge_x_mm, bd.half_width_mm + bd.crab_bulge_y_mm)
    return cspace.dilate_box(geom, bd.half_length_mm, bd.half_width_mm)


def space(free, bd: Body, clearance_mm: float = CLEARANCE_MM, stripe_wo=None) -> Space:
    hx = bd.half_length_mm + clearance_mm + MARGIN_MM
    hy = bd.half_width_mm + clearance_mm + bd.crab_bulge_y_mm + MARGIN_MM
    # on a 1e-4 mm grid, so that the cells' cuts and the regions' edges agree exactly
    rows = cspace.parts(shapely.set_precision(cspace.erode_box(free, hx, hy), GRID_MM))
    rows = shapely.MultiPolygon(rows)
    transit = cspace.erode_box(rows, bd.crab_bulge_x_mm + MARGIN_MM, 0.0) if not rows.is_empty else rows
    transit = shapely.MultiPolygon(cspace.parts(shapely.set_precision(transit, GRID_MM)))
    comps = []
    for t in cspace.parts(transit):
        r = shapely.union_all([p for p in cspace.parts(rows) if p.intersects(t)])
        comps.append((float(r.area), t, r))
    empty = shapely.Polygon()
    touched_all = _touch(rows, bd, stripe_wo, False).intersection(free)
    if not comps:
        return Space(rows, transit, empty, empty, empty, free.difference(touched_all), touched_all)
    _, t_main, r_main = max(comps, key=lambda c: c[0])
    # what the straight footprint touches along the rows, and the crabs' (inside the box with the
    # swings' bulges) from where they may crab
    reach = shapely.union(_touch(r_main, bd, stripe_wo, False), _touch(t_main, bd, stripe_wo, True)).intersection(free)
    touched_all = shapely.union(touched_all, _touch(transit, bd, stripe_wo, True).intersection(free))
    return Space(rows, transit, r_main, t_main, reach, free.difference(touched_all), touched_all.difference(reach))


@dataclass(frozen=True)
class Reach:
    """The free floor a strategy's footprint can touch at the headings it drives, from its
    start, and the rest with its reason (world frame)."""
    free_mm2: float
    reachable: shapely.Geometry = field(repr=False)
    narrow: shapely.Geometry = field(repr=False)
    cut_off: shapely.Geometry = field(repr=False)
    at_walls: shapely.Geometry = field(repr=False)
    edge_mm: float = EDGE_MM
    # floor the robot could reach that this strategy does not plan in, and why (rows: beyond
    # the one rectangular cell their U-turns cover)
    beyond: shapely.Geometry = field(default_factory=shapely.Polygon, repr=False)
    beyond_reason: str = ""

    @property
    def reachable_pct(self) -> float:
        return 100.0 * self.reachable.area / self.free_mm2

    def of_reachable_pct(self, swept) -> float:
        """How much of the reachable floor a swept area covers."""
        area = self.reachable.area
        return 100.0 * swept.intersection(self.reachable).area / area if area > 0 else 0.0

    def summary(self, swept) -> dict:
        return {"reachable_pct": round(self.reachable_pct, 2),
                "coverage_of_reachable_pct": round(self.of_reachable_pct(swept), 2),
                "unreachable_mm2": round(self.free_mm2 - float(self.reachable.area), 0),
                "unreachable": self.unreachable()}

    def unreachable(self, min_mm2: float = 100.0) -> list[dict]:
        """The unreachable floor, part by part, largest first, with its reason."""
        out = []
        walls = (f"within {self.edge_mm:.0f} mm of a wall or furniture (the clearance and the crab's swing"
                 + (", and where the cleaning stripe sits on the chassis)" if self.edge_mm > EDGE_MM else ")"))
        for geom, reason in ((self.at_walls, walls),
                             (self.narrow.difference(self.at_walls), "narrower than the footprint (with the clearance)"),
                             (self.cut_off, "cut off from the start (the way there is narrower than the footprint)"),
                             (self.beyond, self.beyond_reason)):
            for p in cspace.parts(geom):
                if p.area >= min_mm2:
                    x0, y0, x1, y1 = p.bounds
                    out.append({"reason": reason, "area_mm2": round(float(p.area), 0),
                                "bounds_mm": [round(x0, 1), round(y0, 1), round(x1, 1), round(y1, 1)]})
        return sorted(out, key=lambda d: -d["area_mm2"])


def reach_of(room, robot, angle: float = 0.0, sp: Space | None = None) -> Reach:
    """The reachable floor for rows along the x axis turned by `angle` (rad) (from `sp`, the
    plan frame's Space, when the planner has it)."""
    from shapely import affinity
    bd = body(robot)
    sp = sp or space(_rotate_room_geoms(room, angle), bd, stripe_wo=_stripe_wo(robot, bd))
    back = [affinity.rotate(g, angle, origin=(0, 0), use_radians=True) for g in (sp.reachable, sp.narrow, sp.cut_off)]
    width, offset = stripe(robot, bd)
    # with [cleaning] the stripe stays back from the walls by where it sits on the chassis
    edge = EDGE_MM if robot.cleaning is None else \
        EDGE_MM + max(bd.half_width_mm - width / 2, bd.half_length_mm + abs(offset))
    walls = back[1].intersection(room.free.difference(room.free.buffer(-edge, quad_segs=2)))
    return Reach(float(room.free.area), *back, walls, edge)


def _stripe_wo(robot, bd):
    return stripe(robot, bd) if robot.cleaning is not None else None


# ---- cells --------------------------------------------------------------------------------------------
def _rings(geom):
    polys = getattr(geom, "geoms", [geom])
    for p in polys:
        yield p.exterior
        yield from p.interiors


def _hline(geom, y: float):
    x0, _, x1, _ = geom.bounds
    return shapely.LineString([(x0 - 1, y), (x1 + 1, y)])


def _pieces_1d(geom) -> list[tuple[float, float]]:
    out = []
    for g in getattr(geom, "geoms", [geom]):
        if g.is_empty:
            continue
        x0, _, x1, _ = g.bounds
        out.append((x0, x1))
    merged = []
    for a, b in sorted(out):        # an edge along the line comes in pieces, vertex to vertex
        if merged and a <= merged[-1][1] + 1e-6:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return merged


CUT_BAND_MM = 1e-3


def cells(free):
    """Boustrophedon cell decomposition for rows along x: the area cut by horizontal lines
    through its vertices; a slab's piece joins the cell below it when it is the only piece that
    touches that cell and continues its cross-section whole (same width at the cut: a wall or
    an obstacle edge along the cut starts a new cell). Cells are monotone in y: every
    horizontal line meets a cell in one interval. Returns shapely Polygons."""
    ys = sorted({round(y, 6) for ring in _rings(free) for _, y in ring.coords})
    x0, _, x1, _ = free.bounds
    out, open_cells = [], []        # open: (cell, its pieces' top width at the cut)
    for y0, y1 in zip(ys[:-1], ys[1:]):
        if y1 - y0 < 1e-6:
            continue
        piece = free.intersection(shapely.box(x0 - 1, y0, x1 + 1, y1))
        parts = sorted(cspace.parts(piece), key=lambda g: g.bounds[0])
        touching = {}
        for i, p in enumerate(parts):
            for j, c in enumerate(open_cells):
                if c.intersection(p).length > 1e-6:
                    touching.setdefault(i, []).append(j)
        count = {}
        for js in touching.values():
            for j in js:
                count[j] = count.get(j, 0) + 1
        new_open, used = [], set()
        for i, p in enumerate(parts):
            js = touching.get(i, [])
            if len(js) == 1 and count[js[0]] == 1:
                c = open_cells[js[0]]
                shared = c.intersection(p).length
                # the widths just below and just above the cut (a band, not the line: the cut
                # and an edge along it may differ by rounding)
                w_c = c.intersection(shapely.box(x0 - 1, y0 - CUT_BAND_MM, x1 + 1, y0)).area / CUT_BAND_MM
                w_p = p.intersection(shapely.box(x0 - 1, y0, x1 + 1, y0 + CUT_BAND_MM)).area / CUT_BAND_MM
                if abs(shared - w_c) < 0.05 and abs(shared - w_p) < 0.05:
                    new_open.append(shapely.union(c, p))
                    used.add(js[0])
                    continue
            new_open.append(p)
        out.extend(c for j, c in enumerate(open_cells) if j not in used)
        open_cells = new_open
    out.extend(open_cells)
    return [shapely.normalize(c) for c in out]


@dataclass(frozen=True)
class Row:
    y_mm: float
    x_lo_mm: float      # chassis centre range along the row
    x_hi_mm: float
    t_lo_mm: float      # where the row may be left or entered by a crab (its ends less the swing's bulge)
    t_hi_mm: float


ROW_OVERLAP_MM = 2.0
# A cell no taller than this gets one row, not two: a sliver between two vertices' cuts
# (a wall and a piece of furniture's edge a few mm apart) would else be driven twice over
# its whole length for the few mm beside the shorter edge.
SLIVER_MM = 40.0
MIN_ROW_MM = 100.0          # a cell's end rows where a crab can start (a wedge's tip is left)        # a cell's rows overlap the stripe of the cell beyond a shared cut


def _row_at(cell, transit, y: float):
    ivs = _pieces_1d(cell.intersection(_hline(cell, y)))
    if not ivs:
        return None
    lo, hi = max(ivs, key=lambda iv: iv[1] - iv[0])
    tivs = [(max(a, lo), min(b, hi)) for a, b in _pieces_1d(transit.intersection(_hline(cell, y)))
            if b >= lo - 1e-6 and a <= hi + 1e-6]
    tivs = [(a, b) for a, b in tivs if b >= a]
    if not tivs:
        return None
    tlo, thi = max(tivs, key=lambda iv: iv[1] - iv[0])
    return Row(y, lo, hi, tlo, thi)


def cell_rows(cell, transit, neighbours, half_cover_mm: float, spacing_max_mm: float):
    """Rows covering a cell of the rows' region (centre positions): the first at the cell's
    bottom if a wall or an obstacle bounds it there, else (a cut shared with other cells) a
    stripe's half width less ROW_OVERLAP_MM above it; the last likewise at the top; evenly
    spaced in between at no more than spacing_max_mm."""
    _, cy0, _, cy1 = cell.bounds

    def bounded_mm(y):      # the length of the cell's edge at y that is a wall or an obstacle
        edge = cell.boundary.intersection(_hline(cell, y))
        if edge.length <= 1e-6:
            return 0.0
        return max(0.0, edge.length - sum(edge.intersection(n.boundary).length for n in neighbours))

    def shared(y):
        edge = cell.boundary.intersection(_hline(cell, y))
        return edge.length > 1e-6 and bounded_mm(y) <= 1e-3

    y_first = cy0 + half_cover_mm - ROW_OVERLAP_MM if shared(cy0) else cy0
    y_last = cy1 - half_cover_mm + ROW_OVERLAP_MM if shared(cy1) else cy1
    if y_last < y_first:
        y_first = y_last = (cy0 + cy1) / 2
    # the rows at the ends must have somewhere to crab from: move them inwards until they do
    y_first, y_last = min(max(y_first, cy0), cy1), max(min(y_last, cy1), cy0)
    # (and past a wedge's tip, where rows are too short to crab into or out of)
    def usable(y):
        r = _row_at(cell, transit, y)
        return r is not None and (r.t_hi_mm - r.t_lo_mm >= MIN_ROW_MM or cell.bounds[2] - cell.bounds[0] < MIN_ROW_MM)
    while y_first <= y_last and not usable(y_first):
        y_first += 1.0
    while y_last >= y_first and not usable(y_last):
        y_last -= 1.0
    if y_last < y_first:
        return []
    def walled(y):          # the cell's edge at y is a wall or furniture all along (no cut)
        edge = cell.boundary.intersection(_hline(cell, y)).length
        return edge > 1e-6 and bounded_mm(y) >= edge - 1e-3

    # one row, on the side whose wall is the longer; a strip with walls all along both sides
    # (a passage a little wider than the robot) keeps a row at each
    if y_last - y_first <= SLIVER_MM and not (y_last - y_first >= 1.0 and walled(cy0) and walled(cy1)):
        y_first = y_last = y_first if bounded_mm(cy0) >= bounded_mm(cy1) else y_last
    n = max(1, math.ceil((y_last - y_first) / spacing_max_mm - 1e-9) + 1)
    rows = [_row_at(cell, transit, float(y)) for y in np.linspace(y_first, y_last, n)]
    return [r for r in rows if r is not None]


# ---- crab-rows ------------------------------------------------------------------------------------------
class _NoTransit(Exception):
    pass


class _Builder:
    """Appends legs and tracks the pose they reach (the motion model, closed loop); straights
    in one direction in a row become one leg."""

    def __init__(self, robot, pose0, pairs: bool = False):
        self.robot = robot
        self.pairs = pairs          # steep segments as out-and-back crab pairs (_zig_pairs)
        self.legs: list = []
        self.pose = tuple(pose0)
        self.servo = L.straight_servo_deg(robot)
        self._before: list = []

    def add(self, leg):
        if leg.length_mm < 0.05:
            return
        last = self.legs[-1] if self.legs else None
        if (last is not None and last.kind == "arc" and last.straight and leg.kind == "arc" and leg.straight
                and last.reverse == leg.reverse):
            self.legs.pop()
            self.pose, self.servo = self._before.pop()
            leg = L.arc(last.length_mm + leg.length_mm, reverse=leg.reverse)
        tr = L.simulate(self.robot, [leg], self.pose, self.servo)
        self._before.append((self.pose, self.servo))
        self.legs.append(leg)
        self.pose, self.servo = tr.end_pose, tr.end_servo_deg

    def snapshot(self):
        return list(self.legs), self.pose, self.servo, list(self._before)

    def restore(self, state):
        self.legs, self.pose, self.servo, self._before = list(state[0]), state[1], state[2], list(state[3])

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


ZIG_SAFETY_MM = 1.0         # kept from the transit region's edge by a zig-zag (the crab's rounding)
MAX_ZIGS = 400
# A zig-zag's last zig is kept this long: it dodged simavr dropping an OCR write (a new value
# with the old low byte, since corrected in the harness) before that cause was known; kept so
# that today's plans stay as they were measured.
LAST_ZIG_MM = 250.0
MIN_ZIG_ROOM_MM = 60.0      # less room beside a steep segment: try it in halves
SPLIT_DEPTH = 6
SINGLE_ZIG_MM = 1.0         # a side of a steep segment needing less room beside it: one crab there


def _room_beside(inside, a, q, side: float, w_max: float) -> float:
    """How far (<= w_max) the segment a-q may be shifted along x to `side` with the
    parallelogram it sweeps inside the transit region."""
    def fits(w):
        poly = shapely.Polygon([a, q, (q[0] + side * w, q[1]), (a[0] + side * w, a[1])])
        return bool(inside.covers(poly)) if w > 1e-9 else bool(inside.covers(shapely.LineString([a, q])))
    if w_max <= 0 or not fits(0.0):
        return 0.0
    if fits(w_max):
        return w_max
    lo, hi = 0.0, w_max
    for _ in range(14):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    return lo


def _zig_pairs(b: _Builder, q, a, k: float, sgn: float, tan: float, wr: float, wl: float, travel_rad: float):
    # Out-and-back zig-zags on one side of the segment, each pair ending on it: the crabs'
    # length is |dy| / sin(travel) whatever their number, and ending on the segment leaves no
    # straight to drive back along it (a single zig to the far side needs one as long as it).
    dy = q[1] - a[1]
    r_r, r_l = 1 / tan - k * sgn, 1 / tan + k * sgn         # offset per unit of y, zigging right / left
    reach1 = abs(dy) * r_r * r_l / (r_r + r_l)              # one pair's excursion
    pairs = {side: math.ceil(reach1 / w - 1e-9) for side, w in ((True, wr), (False, wl)) if w >= 1.0}
    if not pairs:           # room beside it on both sides together, but less than 1 mm on either
        raise _NoTransit(f"no room to crab from ({a[0]:.0f}, {a[1]:.0f}) to ({q[0]:.0f}, {q[1]:.0f}) mm")
    right = min(pairs, key=lambda side: (pairs[side], not side))
    w_side = wr if right else wl
    r_out, r_back = (r_r, r_l) if right else (r_l, r_r)
    n_pairs = pairs[right]
    if n_pairs > MAX_ZIGS:
        raise _NoTransit(f"more than {MAX_ZIGS} crab zig-zags from ({a[0]:.0f}, {a[1]:.0f}) to ({q[0]:.0f}, "
                         f"{q[1]:.0f}) mm")
    side = 1.0 if right else -1.0
    for done in range(n_pairs + 2):
        remaining = abs(q[1] - b.pose[1])
        if remaining < 0.05:
            break
        left_pairs = max(1, n_pairs - done)
        span = remaining / left_pairs
        u = side * (b.pose[0] - (a[0] + k * (b.pose[1] - a[1])))      # offset towards the side
        excursion = min(w_side, span * r_out * r_back / (r_out + r_back))
        s_out = min(remaining, max(0.0, (excursion - u) / r_out))
        if s_out >= 0.05:
            b.crab_to_y(b.pose[1] + sgn * s_out, not right, sgn * travel_rad if right else -sgn * travel_rad)
        remaining = abs(q[1] - b.pose[1])
        if remaining < 0.05:
            break
        u = side * (b.pose[0] - (a[0] + k * (b.pose[1] - a[1])))
        s_back = min(remaining, max(0.0, u / r_back))
        if s_back >= 0.05:
            b.crab_to_y(b.pose[1] + sgn * s_back, right, -sgn * travel_rad if right else sgn * travel_rad)
    remaining = abs(q[1] - b.pose[1])
    if remaining >= 0.05:
        # a segment a little steeper than the crab travels: the crab out that would end the pair
        # on it is under 0.05 mm of rise, not driven, and the pairs fell short. One crab out that
        # long (or what the way back needs) and one back to q's y, ending beside the segment
        # within the room there (the straight along to q follows)
        u = side * (b.pose[0] - (a[0] + k * (b.pose[1] - a[1])))
        s_out = min(remaining, max(0.05, (r_back * remaining - u) / (r_out + r_back)))
        if u + r_out * s_out <= w_side:
            b.crab_to_y(b.pose[1] + sgn * s_out, not right, sgn * travel_rad if right else -sgn * travel_rad)
            if abs(q[1] - b.pose[1]) >= 0.05:
                b.crab_to_y(q[1], right, -sgn * travel_rad if right else sgn * travel_rad)


def _drive_segment(b: _Builder, q, inside, travel_rad: float, depth: int = 0,
                   max_side_mm: float = math.inf):
    """From the current pose to q through the transit region, heading unchanged: a straight if
    level, a crab if no steeper than the crab's travel, else crab zig-zags across the segment
    (as wide as the region lets them), then straight along to q. A steep segment with no room
    beside it is driven in halves (the room may be on the other side for each)."""
    x, y = b.pose[0], b.pose[1]
    dx, dy = q[0] - x, q[1] - y
    tan = math.tan(travel_rad)
    if abs(dy) < 0.05 or abs(dy) <= abs(dx) * tan + 1e-9:
        if not inside.covers(shapely.LineString([(x, y), q])):
            raise _NoTransit(f"({x:.0f}, {y:.0f}) to ({q[0]:.0f}, {q[1]:.0f}) mm is not free")
    if abs(dy) < 0.05:
        b.straight_to_x(q[0])
        return
    if abs(dy) <= abs(dx) * tan + 1e-9:
        t = math.copysign(math.atan2(abs(dy), abs(dx)), dy)
        b.crab_to_y(q[1], dx < 0, -t if dx < 0 else t)
        b.straight_to_x(q[0])
        return
    k, sgn = dx / dy, math.copysign(1.0, dy)
    a = (x, y)
    need_r, need_l = abs(dy) * (1 / tan - k * sgn), abs(dy) * (1 / tan + k * sgn)
    wr = max(0.0, _room_beside(inside, a, q, 1.0, min(need_r, max_side_mm) + ZIG_SAFETY_MM) - ZIG_SAFETY_MM)
    wl = max(0.0, _room_beside(inside, a, q, -1.0, min(need_l, max_side_mm) + ZIG_SAFETY_MM) - ZIG_SAFETY_MM)
    # nearly as shallow as the crab travels: one side needs under a millimetre, less than the
    # pairs zig into (their crab out would be shorter than a leg and they fell short): one crab
    # at the travel angle on that side to q's y, then straight along to q
    single = [right for right, need, w in ((True, need_r, wr), (False, need_l, wl))
              if need < SINGLE_ZIG_MM and w >= need - 1e-6]
    if single:
        right = single[0]
        b.crab_to_y(q[1], not right, sgn * travel_rad if right else -sgn * travel_rad)
        if abs(q[1] - b.pose[1]) >= 0.05:
            raise _NoTransit(f"the crab from ({x:.0f}, {y:.0f}) falls short of ({q[0]:.0f}, {q[1]:.0f}) mm")
        b.straight_to_x(q[0])
        return
    # (a short segment needs less room than that: with all it needs on one side, one pair does it,
    # and its halves would need less still, down to SPLIT_DEPTH's 64 pieces)
    whole = wr >= need_r - 1e-6 or wl >= need_l - 1e-6
    if wr + wl < MIN_ZIG_ROOM_MM and not whole and depth < SPLIT_DEPTH:
        mid = ((x + q[0]) / 2, (y + q[1]) / 2)
        state = b.snapshot()
        try:
            _drive_segment(b, mid, inside, travel_rad, depth + 1, max_side_mm)
            _drive_segment(b, q, inside, travel_rad, depth + 1, max_side_mm)
            return
        except _NoTransit:
            b.restore(state)
    if wr + wl < 1.0:
        raise _NoTransit(f"no room to crab from ({x:.0f}, {y:.0f}) to ({q[0]:.0f}, {q[1]:.0f}) mm")
    if b.pairs:
        _zig_pairs(b, q, a, k, sgn, tan, wr, wl, travel_rad)
    else:
        right = wr / need_r >= wl / need_l
        for _ in range(MAX_ZIGS):
            remaining = abs(q[1] - b.pose[1])
            if remaining < 0.05:
                break
            u = b.pose[0] - (a[0] + k * (b.pose[1] - a[1]))
            rate = (1 / tan - k * sgn) if right else (1 / tan + k * sgn)
            s = min(remaining, max(0.0, (wr - u) if right else (u + wl)) / rate)
            if s < 0.05:
                right = not right
                continue
            # the last zig, after a crab, no shorter than LAST_ZIG_MM (this zig stops short for it)
            s_min = LAST_ZIG_MM * math.sin(travel_rad)
            if s < remaining < s + s_min and remaining - s_min >= 0.05:
                s = remaining - s_min
            b.crab_to_y(b.pose[1] + sgn * s, not right, sgn * travel_rad if right else -sgn * travel_rad)
            right = not right
        else:
            raise _NoTransit(f"more than {MAX_ZIGS} crab zig-zags from ({x:.0f}, {y:.0f}) to ({q[0]:.0f}, "
                             f"{q[1]:.0f}) mm")
    if abs(q[1] - b.pose[1]) >= 0.05:
        raise _NoTransit(f"the crab zig-zags from ({x:.0f}, {y:.0f}) fall short of ({q[0]:.0f}, {q[1]:.0f}) mm")
    b.straight_to_x(q[0])


def _drive_to(b: _Builder, q, sp: Space, inside, travel_rad: float, roadmap=None, ends=None):
    """To q: straight through the transit region if that works, else along its shortest path
    (a roadmap's between two of its points, `ends`, or one made for the occasion)."""
    try:
        return _drive_segment(b, q, inside, travel_rad)
    except _NoTransit:
        pass
    if roadmap is not None and ends is not None:
        pts = roadmap.path(*ends)
    else:
        rm = cspace.Roadmap(sp.transit_main, [b.pose[:2], q], _transit_cost(travel_rad))
        if not math.isfinite(rm.cost(0, 1)):
            raise _NoTransit(f"({q[0]:.0f}, {q[1]:.0f}) mm is not connected to ({b.pose[0]:.0f}, {b.pose[1]:.0f}) mm")
        pts = rm.path(0, 1)
    for p in pts[1:]:
        _drive_segment(b, tuple(p), inside, travel_rad)


def _transit_cost(travel_rad: float):
    s = math.sin(travel_rad)
    return lambda dx, dy: np.maximum(np.hypot(dx, dy), np.abs(dy) / s)


def _cover_cell(b: _Builder, rows, start_hi: bool, sp: Space, inside, travel_rad: float):
    """Rows of one cell from rows[0]'s end (its x_hi if start_hi, else x_lo): each driven to the
    other end, backed off to where a crab may start, shifted to the next row's end on the same
    side (zig-zag crabs ending there), driven on to the row's end; if there is no way there,
    back along the row and shifted on the other side. Returns the side it ends on and the rows
    driven (fewer than all: no shift to the next row on either side)."""
    at_hi = start_hi
    if len(rows) >= 3 and _narrow(rows):
        state = b.snapshot()
        try:
            return _cover_narrow_cell(b, rows, start_hi, inside, travel_rad)
        except _NoTransit:
            b.restore(state)
    for i, row in enumerate(rows):
        b.straight_to_x(row.x_hi_mm if at_hi else row.x_lo_mm)
        at_hi = not at_hi
        b.straight_to_x(row.x_hi_mm if at_hi else row.x_lo_mm)
        if i + 1 == len(rows):
            break
        nxt = rows[i + 1]
        state = b.snapshot()
        for side in (at_hi, not at_hi):
            try:
                b.straight_to_x(row.t_hi_mm if side else row.t_lo_mm)
                _drive_to(b, (nxt.t_hi_mm if side else nxt.t_lo_mm, nxt.y_mm), sp, inside, travel_rad)
            except _NoTransit:
                b.restore(state)
                continue
            at_hi = side
            break
        else:
            return at_hi, i + 1
    return at_hi, len(rows)


# A cell whose rows are no longer than this (where a crab may start) is covered by one crab
# zig-zag from its first row to its last across its whole width, not row by row: the shifts
# between short rows are such zig-zags anyway, and at this width the zig-zag's vertices on
# each side (2 * width * tan(travel) apart, 239 mm at 14°) are closer than the footprint is
# wide (260.5 mm), so it leaves nothing between them.
NARROW_CELL_MM = 480.0
# Steep segments (a shift between rows, a transit's steep part) as out-and-back crab pairs that
# end on the segment (_zig_pairs), not zigs to the far side and a straight back: 1,000 mm less
# a shift. The encoder chooses a pair's two crab values together and solves its lengths to end
# where the plan does (cover_schedule._chained_crab_values), so the replay keeps to the plan.
SHIFT_PAIRS = True
NARROW_CELL_EVEN_MM = 10.0  # its rows' ends within this of each other (a rectangle, not a wedge)


def _narrow(rows) -> bool:
    los, his = [r.t_lo_mm for r in rows], [r.t_hi_mm for r in rows]
    return (max(his) - min(los) <= NARROW_CELL_MM and max(los) - min(los) <= NARROW_CELL_EVEN_MM
            and max(his) - min(his) <= NARROW_CELL_EVEN_MM)


def _cover_narrow_cell(b: _Builder, rows, start_hi: bool, inside, travel_rad: float):
    """A narrow cell: its first row, one zig-zag across the cell to its last row's end on the
    same side, its last row. Returns the side it ends on and the rows covered."""
    first, last = rows[0], rows[-1]
    b.straight_to_x(first.x_hi_mm if start_hi else first.x_lo_mm)
    at_hi = not start_hi
    b.straight_to_x(first.x_hi_mm if at_hi else first.x_lo_mm)
    b.straight_to_x(first.t_hi_mm if at_hi else first.t_lo_mm)
    width = min(r.t_hi_mm for r in rows) - max(r.t_lo_mm for r in rows)
    # zigs from side to side, not crab pairs: the zig-zag is what covers the cell
    pairs, b.pairs = b.pairs, False
    try:
        _drive_segment(b, (last.t_hi_mm if at_hi else last.t_lo_mm, last.y_mm), inside, travel_rad,
                       max_side_mm=width)
    finally:
        b.pairs = pairs
    b.straight_to_x(last.x_hi_mm if at_hi else last.x_lo_mm)
    at_hi = not at_hi
    b.straight_to_x(last.x_hi_mm if at_hi else last.x_lo_mm)
    return at_hi, len(rows)


def plan_crab_rows(room, robot, spacing_mm: float | None = None, angle: float = 0.0,
                   travel_deg: float | None = None, shift_pairs: bool = SHIFT_PAIRS,
                   order_start: bool = True, plain_image_bytes: int | None = None,
                   run_split_mm: float | None = None) -> CoveragePlan:
    """Crab rows along the x axis turned by `angle` (rad): the region the robot can reach from
    its start, its cells, their rows, the shifts between rows and the transits between cells.
    order_start: start where the cells' greedy order costs least (_best_start), else in the
    lowest cell's first row. travel_deg: the crab shifts' (None: crab_travel_deg(robot)).
    plain_image_bytes: refuse, before the shifts and transits are planned, a floor whose rows
    alone need a written-out schedule image larger than this (plain_image_lower_bound, with
    run_split_mm: the length above which a run ends in a creep segment of its own)."""
    travel_deg = crab_travel_deg(robot) if travel_deg is None else travel_deg
    legs, pose0, sp, _ = _crab_rows(room, robot, spacing_mm, angle, travel_deg, shift_pairs, order_start,
                                    plain_image_bytes=plain_image_bytes, run_split_mm=run_split_mm)
    return _finish_legs("crab-rows", room, robot, legs, pose0, angle, reach_of(room, robot, angle, sp))


# The longest plan a schedule holds: its total length field, in 1/256 mm, is 32 bits
# (omnigen.twin.sched.encode). A floor needing more rows than that is refused before the rows are
# planned, not minutes later when the image is encoded.
MAX_PLAN_MM = sched_format.U32 / 256
# The longest segment a schedule holds (1/16 mm units, 16 bits): a row longer is several.
MAX_SEGMENT_MM = sched_format.MAX_SEGMENT_U / 16


def _driven_rows(rows):
    """The rows of a cell that are driven as rows: a narrow cell's first and last (its zig-zag
    covers the rest), else all."""
    return [rows[0], rows[-1]] if len(rows) >= 3 and _narrow(rows) else rows


class FormatLimit(UserError):
    """A strategy's refusal of a floor whose plan is longer than a schedule holds (MAX_PLAN_MM),
    known before it is planned in full: least_mm is how long the plan would be at least."""

    def __init__(self, message: str, least_mm: float):
        super().__init__(message)
        self.least_mm = least_mm


def plan_length_lower_bound(plans, travel_rad: float) -> float:
    """The shortest crab rows over the cells' rows `plans` can be (mm): the rows driven, and
    between two rows of a cell the crabbing that shifts by their offset at the crab's travel
    angle at most (a crab pair or a zig-zag: |dy| / sin(travel)). Transits not counted; a bound
    for the cells the transits reach (a cell no transit reaches is not driven)."""
    total = 0.0
    for rows in plans:
        driven = _driven_rows(rows)
        total += sum(r.x_hi_mm - r.x_lo_mm for r in driven)
        total += abs(rows[-1].y_mm - rows[0].y_mm) / math.sin(travel_rad)
    return total


# A transit between two cells whose rows lie at least this far apart across the rows has a crab
# of its own: it leaves a row's end steered straight, a swing from there into a crab only yaws the
# chassis, and anything rising over 0.05 mm is driven as crabs (_drive_segment)
TRANSIT_RISE_MM = 1.0


def transit_segments_lower_bound(plans, travel_rad: float) -> int:
    """The fewest schedule segments the transits between the cells `plans` take. Every cell is
    entered and left at its rows, so the transits join every cell into one walk, whose cost is
    at least the minimum spanning tree's over the cells (any edge weight). Between two cells
    whose rows' spans across the rows are dy >= TRANSIT_RISE_MM apart, a transit is at least the
    straight back off the row's end to where a crab may start (a run of its own: the row drove
    the other way), its crabs (dy / sin(travel) of crabbing at least, in segments of
    MAX_SEGMENT_MM at most) and the straight from where the crab ends to the next row's end (the
    row drives the other way from there): none of them shares a segment with a row or a shift.
    Cells whose rows' spans overlap count nothing (a transit between them may be a straight)."""
    n = len(plans)
    if n < 2:
        return 0
    lo = np.array([min(r.y_mm for r in rows) for rows in plans])
    hi = np.array([max(r.y_mm for r in rows) for rows in plans])
    gap = np.maximum(0.0, np.maximum(lo[:, None] - hi[None, :], lo[None, :] - hi[:, None]))
    crab_segs = np.ceil(gap / math.sin(travel_rad) / MAX_SEGMENT_MM - 1e-9)
    w = np.where(gap >= TRANSIT_RISE_MM, 2 + np.maximum(1, crab_segs), 0).astype(np.int64)
    # Prim's minimum spanning tree on the complete graph of the cells
    best = w[0].copy()
    done = np.zeros(n, dtype=bool)
    done[0] = True
    total = 0
    for _ in range(n - 1):
        k = int(np.argmin(np.where(done, np.iinfo(np.int64).max, best)))
        total += int(best[k])
        done[k] = True
        best = np.minimum(best, w[k])
    return total


def plain_segments_lower_bound(plans, travel_rad: float, split_mm: float | None = None) -> int:
    """The fewest segments a written-out (format 2) schedule of crab rows over the cells' rows
    `plans` can have. Every row driven is a run of at least length / MAX_SEGMENT_MM segments;
    one longer than split_mm (None: a run is driven at one speed) ends in a creep segment shorter
    than that, the rest at least (length - split_mm) / MAX_SEGMENT_MM segments. Each shift to the next row of a normal cell is the straight back to where a crab may
    start, the one on to the row's end, and its crabs: two runs (out and back) where the next
    row's end is steeper than the crab travels from either end of this one, else at least one,
    each its share of the rise over sin(travel) long; a narrow cell's zig-zag at least one crab.
    The transits between cells: transit_segments_lower_bound. A bound for the cells the transits
    reach, as above."""
    def run(length_mm):
        # the creep end (under split_mm) is one segment of its own, the rest in the longest
        # segments: a 4.1 m row ending in a creep is two, not three
        if split_mm is not None and length_mm > split_mm:
            return max(1, math.ceil((length_mm - split_mm) / MAX_SEGMENT_MM)) + 1
        return max(1, math.ceil(length_mm / MAX_SEGMENT_MM))
    n = 0
    for rows in plans:
        driven = _driven_rows(rows)
        n += sum(run(r.x_hi_mm - r.x_lo_mm) for r in driven)
        if len(driven) < len(rows):
            n += 1
            continue
        for r0, r1 in zip(driven, driven[1:]):
            dy = abs(r1.y_mm - r0.y_mm)
            dx = min(abs(r1.t_lo_mm - r0.t_lo_mm), abs(r1.t_hi_mm - r0.t_hi_mm))
            crabs = 2 if dy > dx * math.tan(travel_rad) else 1
            n += 2 + crabs * run(dy / math.sin(travel_rad) / crabs)
    return n + transit_segments_lower_bound(plans, travel_rad)


def plain_image_lower_bound(plans, travel_rad: float, split_mm: float | None = None) -> int:
    """The fewest bytes a written-out (format 2) schedule image of crab rows over the cells'
    rows `plans` can have: plain_segments_lower_bound's segments, the header and the CRC."""
    n = plain_segments_lower_bound(plans, travel_rad, split_mm)
    return sched_format.HEADER_BYTES + sched_format.SEGMENT_BYTES * n + sched_format.CRC_BYTES


def _crab_rows_cells(room, robot, spacing_mm, angle, travel_deg):
    """The first half of crab rows: (Space, the cells' rows), refused where the robot does not
    fit, the rows alone are beyond the format's length, or no row fits."""
    bd = body(robot, travel_deg)
    width, _ = stripe(robot, bd)
    spacing = spacing_mm or (width - 10.0)
    free = planning_free(_rotate_room_geoms(room, angle))
    sp = space(free, bd, stripe_wo=_stripe_wo(robot, bd))
    if sp.transit_main.is_empty:
        raise UserError(f"{room.name}: the robot does not fit in the room (footprint {2 * bd.half_length_mm:.0f} x "
                        f"{bd.width_mm:.0f} mm plus {CLEARANCE_MM:g} mm clearance and the crab's swing; expected "
                        "free floor larger than that both ways)")
    rows_mm = sp.rows_main.area / spacing      # the rows alone, transits and shifts not counted
    if rows_mm > MAX_PLAN_MM:
        raise FormatLimit(f"{room.name}: crab-rows: the floor needs {rows_mm / 1e6:.1f} km of rows "
                          f"({sp.rows_main.area / 1e6:.0f} m² at {spacing:.0f} mm spacing), beyond the schedule "
                          f"format's {MAX_PLAN_MM / 1e6:.1f} km (expected at most about "
                          f"{MAX_PLAN_MM * spacing / 1e6:.0f} m² of floor the robot can reach)", rows_mm)
    cs = cells(sp.rows_main)
    plans = []
    for i, c in enumerate(cs):
        neighbours = [n for j, n in enumerate(cs) if j != i and n.intersects(c)]
        rows = cell_rows(c, sp.transit_main, neighbours, width / 2, spacing)
        if rows:
            plans.append(rows)
    if not plans:
        raise UserError(f"{room.name}: crab-rows: no row fits in the room")
    return sp, plans


def _check_crab_rows_bounds(name, plans, travel_rad, plain_image_bytes=None, run_split_mm=None):
    """Refuse, before the shifts and transits are planned, cells' rows whose crab rows would be
    beyond the format's length (FormatLimit) or, given plain_image_bytes, whose written-out image
    would be larger than that."""
    if (least_mm := plan_length_lower_bound(plans, travel_rad)) > MAX_PLAN_MM:
        raise FormatLimit(f"{name}: crab-rows: the floor's {sum(len(r) for r in plans)} rows and the crab shifts "
                          f"between them are at least {least_mm / 1e6:.2f} km, beyond the schedule format's "
                          f"{MAX_PLAN_MM / 1e6:.1f} km (expected a smaller floor)", least_mm)
    if plain_image_bytes is not None and \
            (least := plain_image_lower_bound(plans, travel_rad, run_split_mm)) > plain_image_bytes:
        raise UserError(f"{name}: crab-rows: the schedule image written out would be at least {least} B "
                        f"({len(plans)} cell{'s' * (len(plans) != 1)}, {sum(len(r) for r in plans)} rows), over the format's "
                        f"{plain_image_bytes} B (expected --compact auto or always, whose REPEAT records "
                        "hold alike rows once, or a smaller floor)")


def _crab_rows(room, robot, spacing_mm, angle, travel_deg, shift_pairs, order_start, near=None, toward=None,
               plain_image_bytes=None, run_split_mm=None, cells_pre=None):
    """plan_crab_rows' legs, start pose (plan frame), Space and the start's entry point (where
    a crab may reach the first row, plan frame). near: a point (plan frame) the robot comes
    from, toward: one it goes on to: the start's choice adds the ways from and to them.
    cells_pre: _crab_rows_cells' (Space, rows) for these arguments, already checked."""
    travel = math.radians(travel_deg)
    if cells_pre is None:
        sp, plans = _crab_rows_cells(room, robot, spacing_mm, angle, travel_deg)
        _check_crab_rows_bounds(room.name, plans, travel, plain_image_bytes, run_split_mm)
    else:
        sp, plans = cells_pre[0], list(cells_pre[1])
    # every cell is entered at an end of its first or last row and left at an end of the other
    points, entry = [], {}
    for ci, rows in enumerate(plans):
        for which, row in (("first", rows[0]), ("last", rows[-1])):
            for hi in (False, True):
                entry[(ci, which, hi)] = len(points)
                points.append((row.t_hi_mm if hi else row.t_lo_mm, row.y_mm))
    rm = cspace.Roadmap(sp.transit_main, points, _transit_cost(travel))
    inside = rm.inside
    # start: where the cells' greedy order costs the least transit (_best_start); the lowest
    # cell's first row at its lower-x end if that one fails, then the next cell
    starts = sorted(range(len(plans)), key=lambda ci: (plans[ci][0].y_mm, plans[ci][0].x_lo_mm))
    start0 = _best_start(plans, entry, rm, near, toward) if order_start else None
    remaining = set(range(len(plans)))
    cur, choice, b, pose0 = None, None, None, None
    while True:
        if cur is None:             # nothing driven yet: start afresh in the next cell
            todo = [ci for ci in starts if ci in remaining]
            if not todo:
                break
            choice = start0 if start0 is not None and start0[0] in remaining else (todo[0], "first", False)
            start0 = None
            r0 = plans[choice[0]][0 if choice[1] == "first" else -1]
            b = _Builder(robot, (r0.x_hi_mm if choice[2] else r0.x_lo_mm, r0.y_mm, 0.0), shift_pairs)
            pose0 = b.pose
            entry_pt = (r0.t_hi_mm if choice[2] else r0.t_lo_mm, r0.y_mm)
        ci, which, start_hi = choice
        remaining.discard(ci)
        rows = plans[ci] if which == "first" else plans[ci][::-1]
        state = b.snapshot()
        try:
            if cur is not None:
                b.straight_to_x(points[cur][0])         # back off the last row's end to where it crabs
                _drive_to(b, points[entry[choice]], sp, inside, travel, rm, (cur, entry[choice]))
            end_hi, done = _cover_cell(b, rows, start_hi, sp, inside, travel)
        except _NoTransit:          # its floor stays missed
            b.restore(state)
            if cur is None:
                continue
        else:
            last = rows[done - 1]
            if done == len(rows):
                cur = entry[(ci, "last" if which == "first" else "first", end_hi)]
            else:               # the rest of the cell is a cell of its own, entered from elsewhere
                rest = sorted(rows[done:], key=lambda r: r.y_mm)
                plans.append(rest)
                cj = len(plans) - 1
                remaining.add(cj)
                for w, row in (("first", rest[0]), ("last", rest[-1])):
                    for hi in (False, True):
                        entry[(cj, w, hi)] = len(points)
                        points.append((row.t_hi_mm if hi else row.t_lo_mm, row.y_mm))
                cur = len(points)
                points.append((last.t_hi_mm if end_hi else last.t_lo_mm, last.y_mm))
                rm = cspace.Roadmap(sp.transit_main, points, _transit_cost(travel))
        options = [(rm.cost(cur, entry[(cj, w, hi)]), cj, w, hi) for cj in remaining
                   for w in ("first", "last") for hi in (False, True)]
        options = [o for o in options if math.isfinite(o[0])]
        if not options:
            break
        choice = min(options)[1:]
    if b is None or not b.legs and cur is None:
        raise UserError(f"{room.name}: crab-rows: no row can be driven (the robot cannot crab between them)")
    return b.legs, pose0, sp, entry_pt


def _cell_exit_hi(rows, start_hi: bool) -> bool:
    """The side a cell's rows (in the order driven) end on, entered on side start_hi
    (_cover_cell: every row flips it; a narrow cell's zig-zag keeps it)."""
    if len(rows) >= 3 and _narrow(rows):
        return start_hi
    return start_hi != (len(rows) % 2 == 1)


def _best_start(plans, entry, rm, near=None, toward=None):
    """The start (cell, "first" | "last", side) from which the greedy order of the cells — after
    a cell, the cheapest entry of those left — reaches the most cells with the least transit
    cost (the roadmap's costs, as the planner's loop then takes them), the distances from `near`
    (a point the robot comes from) and from its end to `toward` (where it goes on to) added.
    None: no cells."""
    n = len(plans)
    if n == 0:
        return None
    opts = [(cj, w, hi) for cj in range(n) for w in ("first", "last") for hi in (False, True)]
    idx = np.array([entry[o] for o in opts])
    cell_of = np.array([o[0] for o in opts])

    def exit_of(o):
        cj, w, hi = o
        rows = plans[cj] if w == "first" else plans[cj][::-1]
        return entry[(cj, "last" if w == "first" else "first", _cell_exit_hi(rows, hi))]

    best_key, best = None, None
    for o in opts:
        left = np.ones(n, dtype=bool)
        left[o[0]] = False
        cur, total, reached = exit_of(o), 0.0, 1
        if near is not None:
            total += math.dist(near, rm.points[entry[o]])
        while left.any():
            c = np.where(left[cell_of], rm.dist[cur, idx], np.inf)
            k = int(np.argmin(c))
            if not np.isfinite(c[k]):
                break
            total += float(c[k])
            reached += 1
            left[opts[k][0]] = False
            cur = exit_of(opts[k])
        if toward is not None:
            total += math.dist(toward, rm.points[cur])
        key = (-reached, round(total, 3))
        if best_key is None or key < best_key:
            best_key, best = key, o
    return best


def _finish_legs(name, room, robot, legs, pose0_plan, angle, reach=None):
    pose0 = _to_world(pose0_plan, angle)
    traj = L.simulate(robot, legs, pose0)
    coverage = evaluate(room, robot, traj)
    reach = reach if reach is not None else reach_of(room, robot, angle)
    return CoveragePlan(name, pose0, tuple(legs), traj, coverage=coverage, reach=_beyond_unswept(reach, coverage))


def _beyond_unswept(reach: Reach, coverage: Coverage) -> Reach:
    """`reach` with the floor a strategy leaves out (`beyond`: rows' outside their rectangle, a
    per-part plan's parts it could not plan or reach) less what the plan sweeps all the same (a
    lap, a turn, the next part's rows): floor the stripe touched is reachable."""
    if reach.beyond.is_empty:
        return reach
    touched = reach.beyond.intersection(coverage.covering)
    if touched.is_empty:
        return reach
    return replace(reach, reachable=reach.reachable.union(touched), beyond=reach.beyond.difference(touched))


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
    spacing = spacing_mm or (robot.cleaning.width_mm if robot.cleaning is not None
                             else kinematics.width_over_wheels_mm(robot.geometry))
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
    return CoveragePlan("spiral", ideal.pose0, (), traj, ideal, pl, evaluate(room, robot, traj),
                        reach_of(room, robot, 0.0))


# ---- rows: boustrophedon with U-turns ---------------------------------------------------------------------
RAMP_MM = 30.0              # curvature ramps into and out of the turns (within the servo slew limit)


def _quarter_legs(robot, sign: float):
    """A curvature-continuous quarter turn (sign +1 left): ramp, arc at radius_min, ramp."""
    k = sign * 0.999 / kinematics.radius_min_mm(robot)
    arc_len = (math.pi / 2 - abs(k) * RAMP_MM) / abs(k)
    if arc_len <= 0:         # the two ramps alone turn a quarter or more
        raise UserError(f"{robot.path}: rows: radius_min {kinematics.radius_min_mm(robot):.1f} mm is too tight for "
                        f"the turns' {RAMP_MM:g} mm curvature ramps (expected radius_min above "
                        f"{RAMP_MM * 2 / math.pi * 0.999:.1f} mm for rows; a spiral covers the room without them)")
    return [L.arc(RAMP_MM, 0.0, k), L.arc(arc_len, k), L.arc(RAMP_MM, k, 0.0)]


def _quarter_shift(robot):
    """(along, across) displacement of a left quarter turn from heading 0, and the sweep's
    reach beyond the turn's end line across and its start line along."""
    tr = L.simulate(robot, _quarter_legs(robot, 1.0))
    x, y, _ = tr.end_pose
    bb = fp.trajectory_sweep(robot, tr).bounds
    return x, y, bb


def _rectangles(free):
    """The cells of the free area (plan frame) that are rectangles, largest first."""
    out = []
    for c in cells(free):
        box = shapely.box(*c.bounds)
        if c.area >= box.area - 1e-3:
            out.append(box)
    return sorted(out, key=lambda g: -g.area)


def plan_rows(room, robot, spacing_mm: float | None = None, angle: float = 0.0) -> CoveragePlan:
    """Boustrophedon rows along x (turned by `angle`): a headland lap along the walls, then the
    inner rows in a skip-row order joined by U-turns of radius_min (two quarter turns and a
    straight between them). U-turns need a rectangle: in a room that is not one, the largest
    rectangular cell (coverage.cells) whose U-turns fit is planned, and the rest of the floor is
    reported unreachable for rows, with that reason (Reach.beyond)."""
    from shapely import affinity
    free = _rotate_room_geoms(room, angle)
    boxes = _rectangles(free)
    whole = len(boxes) == 1 and boxes[0].equals(shapely.box(*free.bounds)) and not len(room.obstacles)
    if not boxes:
        raise UserError(f"{room.name}: rows: no rectangular cell in the room to turn in (U-turns need one; "
                        "use crab-rows)")
    err = None
    for box in boxes:
        try:
            legs, lap_start = _rows_in_box(room, robot, box.bounds, spacing_mm)
        except UserError as e:
            err = err or e
            continue
        if whole:
            return _finish_legs("rows", room, robot, legs, lap_start, angle)
        reach = reach_of(room, robot, angle)
        world_box = affinity.rotate(box, angle, origin=(0, 0), use_radians=True)
        x0, y0, x1, y1 = box.bounds
        why = (f"beyond the {x1 - x0:.0f} x {y1 - y0:.0f} mm rectangle rows plan in (U-turns at radius_min "
               "cover one rectangular cell of a room that is not one rectangle; crab-rows covers the rest)")
        reach = Reach(reach.free_mm2, reach.reachable.intersection(world_box), reach.narrow, reach.cut_off,
                      reach.at_walls, reach.edge_mm, reach.reachable.difference(world_box), why)
        return _finish_legs("rows", room, robot, legs, lap_start, angle, reach)
    if whole:
        raise err
    x0, y0, x1, y1 = boxes[0].bounds
    why = str(err).removeprefix(f"{room.name}: rows: ")
    raise UserError(f"{room.name}: rows: no rectangular cell of the room fits U-turns of radius_min "
                    f"({kinematics.radius_min_mm(robot):.0f} mm): the largest, {x1 - x0:.0f} x {y1 - y0:.0f} mm: "
                    f"{why} (use crab-rows)")


def _rows_in_box(room, robot, bounds, spacing_mm):
    """The lap and the U-turn rows in the rectangle `bounds` (plan frame): (legs, start pose)."""
    bd = body(robot)
    c = CLEARANCE_MM + MARGIN_MM
    x0, y0, x1, y1 = bounds
    b = bd.half_width_mm
    along, across, qb = _quarter_shift(robot)
    # a turn reaches qb[2] along from its start; it bulges outwards by `out` (steering left
    # slides the chassis right, and the footprint is wider at radius_min), so the lap keeps
    # that much more from the walls
    out = max(0.0, -qb[1] - b)
    turn_reach = qb[2]
    row_lo, row_hi = x0 + c + turn_reach, x1 - c - turn_reach
    ya, yb = y0 + c + b + out, y1 - c - b - out
    spacing = spacing_mm or (stripe(robot, bd)[0] - 10.0)
    n = max(2, math.ceil((yb - ya) / spacing - 1e-9) + 1)
    ys = np.linspace(ya, yb, n)
    step = ys[1] - ys[0]
    skip = math.ceil((2 * across) / step - 1e-9)
    if row_hi <= row_lo or n - 2 < 1:
        raise UserError(f"{room.name}: rows: the room is too small for U-turns of radius_min")
    if n * (row_hi - row_lo) > MAX_PLAN_MM:
        raise FormatLimit(f"{room.name}: rows: {n} rows of {(row_hi - row_lo) / 1000:.1f} m are "
                          f"{n * (row_hi - row_lo) / 1e6:.1f} km, beyond the schedule format's "
                          f"{MAX_PLAN_MM / 1e6:.1f} km (expected a smaller room)", n * (row_hi - row_lo))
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
    # the lap and the U-turns on top of the rows may still be more than a schedule holds: said
    # now, before the plan is simulated and swept
    if (total_mm := sum(leg.length_mm for leg in bl.legs)) > MAX_PLAN_MM:
        raise FormatLimit(f"{room.name}: rows: the lap, {n - 2} rows of {(row_hi - row_lo) / 1000:.1f} m and "
                          f"their U-turns are {total_mm / 1e6:.2f} km, beyond the schedule format's "
                          f"{MAX_PLAN_MM / 1e6:.1f} km (expected a smaller room)", total_mm)
    return bl.legs, lap_start


# Steps of the depth-first search before it gives up for the interleaved order (about a second):
# the corpus's rooms need a few dozen (skip 2..5), a 1,000-row room about 1,100, skip 7 up to
# 190,000; near m = 2·skip a larger skip backtracks for ever (skip 8, 25 rows: over a minute; a
# 50 mm cleaning stripe's rows, skip 17, hung the planner).
SKIP_ORDER_STEPS = 500_000


def _skip_order(n: int, skip: int):
    """An order of rows 1..n-2, starting from row 0, each step changing the row by >= skip
    (depth-first, nearest first). An explicit stack, not recursion: a long room has thousands
    of rows, deeper than Python's recursion limit.

    With m = n - 2 rows an order exists iff skip <= 1 or m >= 2·skip: below that row `skip` has
    no other row skip away, so it can only follow row 0 and end the order (None at once, where
    the search tried every order). Where the search takes more than SKIP_ORDER_STEPS steps the
    interleaved order is returned: the upper half's rows between the lower half's, h+1, 1,
    h+2, 2, ... (h = m // 2 >= skip, every step h or h + 1 rows)."""
    m = n - 2
    if m >= 1 and skip > 1 and m < 2 * skip:
        return None
    todo = set(range(1, n - 1))
    order: list[int] = []
    steps = 0

    def tries(cur):         # the rows to try after `cur`, nearest first, as todo is on arrival
        return cur, iter(sorted(todo, key=lambda r: (abs(r - cur), r)))
    stack = [tries(0)]
    while todo:
        steps += 1
        if steps > SKIP_ORDER_STEPS:
            h = m // 2
            return [r for i in range(1, m - h + 1) for r in ((h + i, i) if i <= h else (h + i,))]
        cur, rows = stack[-1]
        for j in rows:
            if abs(j - cur) >= skip:
                todo.remove(j)
                order.append(j)
                stack.append(tries(j))
                break
        else:               # no row fits after cur: back to the row before it
            stack.pop()
            if not stack:
                return None
            todo.add(order.pop())
    return order


# ---- crab rows with a row direction per part of the floor ------------------------------------------------
# Crab rows keep the heading, so a room's rows run one way. A room whose arms run both ways (an L
# with long thin arms) is shorter with each arm's rows along its length: the floor is split into
# parts of one direction each, each part planned as crab rows of its own (the seams overlapping),
# and the parts joined by transits that turn the chassis a quarter turn with arcs at radius_min,
# cusps between them. An arc driven open loop turns the chassis a little more than planned, which
# a gyro's heading hold corrects: by default only robots with [imu] plan this way.
CELL_DIRECTIONS = ("auto", "per-cell", "room")
SEAM_OVERLAP_MM = 30.0      # a part's floor reaches this far past its seam (the stripes overlap there)
MIN_PART_MM = 600.0         # a cell narrower than this either way keeps the room's direction
MIN_GAIN_MM = 500.0         # a cell takes the other direction where that saves this much (estimated)
TURN_ESTIMATE_MM = 1500.0   # a turn's transit, in the estimate that decides whether a split pays
SPLIT_SLACK = 0.06          # a split estimated at most this share longer is planned and compared
TURN_STRAIGHT_MM = 10.0     # the turn ends with a straight: the servos straighten before any crab
TURN_GRID_MM = 50.0         # where a turn may start: a grid of the transit region
TURN_TRIES = 12
TURN_HEADING_TOL_RAD = 1e-3


def use_cell_directions(robot, cell_directions: str = "auto") -> bool:
    """Whether crab rows choose a row direction per part of the floor: "per-cell", "room"
    (one direction for the room), "auto" (per-cell for a robot with a heading sensor)."""
    if cell_directions not in CELL_DIRECTIONS:
        raise UserError(f"--cell-directions: unknown choice (got {cell_directions!r}; expected one of "
                        f"{', '.join(CELL_DIRECTIONS)})")
    return cell_directions == "per-cell" or (cell_directions == "auto" and getattr(robot, "imu", None) is not None)


def _rotate(geom, angle: float):
    from shapely import affinity
    return affinity.rotate(geom, angle, origin=(0, 0), use_radians=True)


def _rows_estimate_mm(poly, width: float, spacing: float, shift_mm: float) -> float:
    """The rows and shifts crab rows spend on a cell (plan frame, rows along x)."""
    x0, y0, x1, y1 = poly.bounds
    h = y1 - y0
    if h <= 1e-6:
        return 0.0
    n = max(1, math.ceil(max(0.0, h - width) / spacing - 1e-9) + 1)
    return n * poly.area / h + (n - 1) * shift_mm


def _floor_estimate_mm(geom_world, angle: float, width: float, spacing: float, shift_mm: float) -> float:
    return sum(_rows_estimate_mm(c, width, spacing, shift_mm) for c in cells(_rotate(geom_world, -angle))
               if c.area > 1.0)


def direction_parts(room, robot, always: bool = False):
    """The floor split into parts of one row direction each, [(polygon, angle)] (world frame),
    where that is estimated to beat one direction for the room by more than its turns; None
    where it does not (always: any split there is, for tests and measurements). The cells of
    each direction's decomposition whose rows along it are estimated shorter by MIN_GAIN_MM than
    along the other are that direction's; the rest of the floor the other's."""
    bd = body(robot)
    width, _ = stripe(robot, bd)
    spacing = width - 10.0
    shift = spacing / math.sin(math.radians(crab_travel_deg(robot)))
    free = room.free
    single = min(_floor_estimate_mm(free, a, width, spacing, shift) for a in ROW_ANGLES)
    best = None
    for a, b in ((ROW_ANGLES[0], ROW_ANGLES[1]), (ROW_ANGLES[1], ROW_ANGLES[0])):
        chosen = []
        for c in cells(_rotate(free, -a)):
            x0, y0, x1, y1 = c.bounds
            if min(x1 - x0, y1 - y0) < MIN_PART_MM:
                continue
            cw = _rotate(c, a)
            own = _rows_estimate_mm(c, width, spacing, shift)
            if own < _floor_estimate_mm(cw, b, width, spacing, shift) - (0.0 if always else MIN_GAIN_MM):
                chosen.append(cw)
        if not chosen:
            continue
        part_a = shapely.union_all(chosen)
        rest = free.difference(part_a)
        if rest.area < 0.05 * free.area:
            continue
        pieces = [(p, a) for p in cspace.parts(part_a)] + [(p, b) for p in cspace.parts(rest) if p.area > 1.0]
        est = (sum(_floor_estimate_mm(p, ang, width, spacing, shift) for p, ang in pieces)
               + TURN_ESTIMATE_MM * (len(pieces) - 1))
        if (always or est < single * (1.0 + SPLIT_SLACK)) and (best is None or est < best[0]):
            best = (est, pieces)
    if best is None:
        return None
    out = []
    for p, ang in best[1]:      # each part reaches past its seams into its neighbours' floor
        grown = shapely.buffer(p, SEAM_OVERLAP_MM, join_style="mitre").intersection(free)
        grown = max(cspace.parts(grown), key=lambda g: g.area) if cspace.parts(grown) else p
        out.append((shapely.set_precision(grown, GRID_MM), ang))
    return out


def _turn_variants(robot, sign: float):
    """Quarter turns (sign +1: to the left) from rest to rest, straight ahead: a short straight,
    arcs at radius_min forwards and backwards with cusps between them, a short straight;
    each (legs, end pose from the origin at heading 0). The arcs' lengths are solved so that
    the heading turns by exactly a quarter, the swings' yaw included."""
    key = (L._robot_key(robot), sign)
    if key in _TURNS:
        return _TURNS[key]
    k = 0.999 / kinematics.radius_min_mm(robot)
    out = []
    for pattern in (((False, 1.0),), ((True, 1.0),), ((False, 0.5), (True, 0.5)), ((True, 0.5), (False, 0.5)),
                    ((False, 1 / 3), (True, 1 / 3), (False, 1 / 3)), ((True, 1 / 3), (False, 1 / 3), (True, 1 / 3))):
        for end_reverse in (False, True):
            scale = 1.0

            def make(scale):
                legs = [L.arc(frac * scale * (math.pi / 2) / k, (-sign if rev else sign) * k, reverse=rev)
                        for rev, frac in pattern]
                # straights before and after: the servos straighten before the arcs' steering
                # (from a crab: its yaw returns first) and after it
                return [L.arc(TURN_STRAIGHT_MM, reverse=pattern[0][0]), *legs,
                        L.arc(TURN_STRAIGHT_MM, reverse=end_reverse)]
            for _ in range(5):
                legs = make(scale)
                err = L.simulate(robot, legs).end_pose[2] - sign * math.pi / 2
                scale -= sign * err / (math.pi / 2)
            legs = make(scale)
            out.append((legs, L.simulate(robot, legs).end_pose))
    _TURNS[key] = out
    return out


_TURNS: dict = {}


class _Chain:
    """Legs in the world frame across parts of different row directions: the pose and servo
    angles they reach, driven in the plan frame of the direction at hand."""

    def __init__(self, robot, room, pose0):
        self.robot, self.room = robot, room
        self.legs: list = []
        self.start = self.pose = tuple(pose0)
        self.servo = L.straight_servo_deg(robot)
        self.travel = math.radians(crab_travel_deg(robot))
        self._spaces: dict = {}
        forbid = shapely.buffer(room.blocked, CLEARANCE_MM + MARGIN_MM, quad_segs=4)
        shapely.prepare(forbid)
        self.forbid = forbid

    def space(self, angle: float):
        if angle not in self._spaces:
            bd = body(self.robot)
            sp = space(_rotate_room_geoms(self.room, angle), bd, stripe_wo=_stripe_wo(self.robot, bd))
            inside = sp.transit_main.buffer(cspace.TOUCH_MM, quad_segs=1)
            shapely.prepare(inside)
            world = _rotate(sp.transit_main, angle)
            shapely.prepare(world)
            self._spaces[angle] = (sp, inside, world)
        return self._spaces[angle]

    def append(self, legs):
        if not legs:
            return
        tr = L.simulate(self.robot, legs, self.pose, self.servo)
        self.legs.extend(legs)
        self.pose, self.servo = tr.end_pose, tr.end_servo_deg

    def builder(self, angle: float):
        x, y, th = self.pose
        c, s = math.cos(-angle), math.sin(-angle)
        b = _Builder(self.robot, (c * x - s * y, s * x + c * y, th - angle), SHIFT_PAIRS)
        b.servo = self.servo
        return b

    def back_off(self, angle: float):
        """From a row's end along the row to where a crab may start (the transit region), as a
        cell's rows are left."""
        sp, _, _ = self.space(angle)
        b = self.builder(angle)
        x, y = b.pose[0], b.pose[1]
        ivs = _pieces_1d(sp.transit_main.intersection(_hline(sp.transit_main, y)))
        if not ivs:
            return
        lo, hi = min(ivs, key=lambda iv: 0.0 if iv[0] <= x <= iv[1] else min(abs(x - iv[0]), abs(x - iv[1])))
        xt = min(max(x, lo), hi)
        if 1e-6 < abs(xt - x) <= 2 * body(self.robot).crab_bulge_x_mm + MARGIN_MM + 1.0:
            b.straight_to_x(xt)
            self.append(b.legs)

    def drive(self, angle: float, target_world):
        """Through the transit region at `angle` to a point (world). _NoTransit if no way."""
        sp, inside, _ = self.space(angle)
        c, s = math.cos(-angle), math.sin(-angle)
        q = (c * target_world[0] - s * target_world[1], s * target_world[0] + c * target_world[1])
        b = self.builder(angle)
        _drive_to(b, q, sp, inside, self.travel)
        self.append(b.legs)

    def turn(self, angle_from: float, angle_to: float, target_world):
        """A quarter turn from heading angle_from to angle_to, started where the way from here
        to it and from its end to target_world is short, its sweep with the clearance inside the
        free area; then on to target_world. _NoTransit if none is found."""
        sign = 1.0 if math.remainder(angle_to - angle_from, 2 * math.pi) > 0 else -1.0
        _, _, world_a = self.space(angle_from)
        _, _, world_b = self.space(angle_to)
        x0, y0, x1, y1 = world_a.bounds
        gx, gy = np.meshgrid(np.arange(x0, x1, TURN_GRID_MM), np.arange(y0, y1, TURN_GRID_MM))
        c, s = math.cos(angle_from), math.sin(angle_from)
        # and places on the line the robot is on (along angle_from): reached by a straight, where
        # one on the grid beside it may need many short zig-zags (their swings add up)
        along = np.arange(-max(x1 - x0, y1 - y0), max(x1 - x0, y1 - y0), TURN_GRID_MM / 2)
        gx = np.concatenate([gx.ravel(), self.pose[0] + c * along])
        gy = np.concatenate([gy.ravel(), self.pose[1] + s * along])
        ok = shapely.contains_xy(world_a, gx, gy)
        gx, gy = gx[ok], gy[ok]
        way = _transit_cost(self.travel)
        cb, sb = math.cos(angle_to), math.sin(angle_to)
        found = []
        for vi, (legs, end) in enumerate(_turn_variants(self.robot, sign)):
            dx, dy = c * end[0] - s * end[1], s * end[0] + c * end[1]
            qx, qy = gx + dx, gy + dy
            ok = shapely.contains_xy(world_b, qx, qy)
            # the ways' lengths as crab rows drive them: steeper than the crab's travel, longer
            ax, ay = gx - self.pose[0], gy - self.pose[1]
            bx, by = target_world[0] - qx, target_world[1] - qy
            cost = (way(c * ax + s * ay, -s * ax + c * ay) + way(cb * bx + sb * by, -sb * bx + cb * by)
                    + sum(lg.length_mm for lg in legs))
            for i in np.flatnonzero(ok):
                found.append((float(cost[i]), vi, float(gx[i]), float(gy[i])))
        found.sort()
        from shapely import affinity
        sweeps = {}
        tried = 0
        for cost, vi, px, py in found:
            legs, _ = _turn_variants(self.robot, sign)[vi]
            if vi not in sweeps:
                tr = L.simulate(self.robot, legs, (0.0, 0.0, angle_from))
                sweeps[vi] = fp.trajectory_sweep(self.robot, tr)
            if self.forbid.intersects(affinity.translate(sweeps[vi], px, py)):
                continue
            state = (list(self.legs), self.pose, self.servo)
            try:
                self.drive(angle_from, (px, py))
                tr = L.simulate(self.robot, legs, self.pose, self.servo)      # from where the drive ended
                if self.forbid.intersects(fp.trajectory_sweep(self.robot, tr)):
                    raise _NoTransit("the turn's sweep is not free")
                if abs(math.remainder(tr.end_pose[2] - angle_to, 2 * math.pi)) > TURN_HEADING_TOL_RAD:
                    raise _NoTransit("the turn does not end at the rows' heading")
                self.legs.extend(legs)
                self.pose, self.servo = tr.end_pose, tr.end_servo_deg
                self.drive(angle_to, target_world)
                return
            except _NoTransit:
                self.legs, self.pose, self.servo = state
            tried += 1
            if tried >= TURN_TRIES:
                break
        raise _NoTransit("no place to turn")


def parts_lower_bounds(room, robot, parts, run_split_mm: float | None = None):
    """The parts' cells and rows ({part index: (Space, rows)}, the parts too small for the robot
    left out) and what a per-cell plan over them is at least: its length (mm: each part's
    plan_length_lower_bound, summed) and its written-out image (bytes: each part's
    plain_segments_lower_bound, summed, one header and CRC). A per-cell plan drives every
    part's legs whole, and the ways and turns between parts come on top. FormatLimit where one
    part alone is beyond the format's length."""
    from .room import Room
    travel_deg = crab_travel_deg(robot)
    pre, least_mm, least_segs = {}, 0.0, 0
    for i, (poly, ang) in enumerate(parts):
        try:
            pre[i] = _crab_rows_cells(Room(room.name, poly, (), poly), robot, None, ang, travel_deg)
        except FormatLimit:             # (a UserError too, but not a part too small)
            raise
        except UserError:               # too small for the robot on its own: its floor stays missed
            continue
        least_mm += plan_length_lower_bound(pre[i][1], math.radians(travel_deg))
        least_segs += plain_segments_lower_bound(pre[i][1], math.radians(travel_deg), run_split_mm)
    return pre, least_mm, sched_format.HEADER_BYTES + sched_format.SEGMENT_BYTES * least_segs + sched_format.CRC_BYTES


def plan_cell_directions(room, robot, order_start: bool = True, always: bool = False,
                         plain_image_bytes: int | None = None, run_split_mm: float | None = None) -> CoveragePlan | None:
    """Crab rows with a row direction per part of the floor (direction_parts), the parts joined
    by quarter turns; None if one direction for the room is estimated as short, or fewer than
    two directions could be driven. A part that cannot be planned or reached is left out (its
    floor counts as missed). None too, before any part is planned, where the parts' rows and
    shifts together (each part's plan_length_lower_bound, summed) are beyond the format's length
    or, given plain_image_bytes, their written-out images' segments (plain_segments_lower_bound,
    summed) need a larger image: the per-cell plan drives every part's legs whole."""
    from shapely.ops import nearest_points

    from .room import Room
    parts = direction_parts(room, robot, always)
    if parts is None:
        return None
    n = len(parts)
    # first a part with the fewest neighbours (an arm's end), the largest of those; then the
    # part nearest to the last one
    nb = [sum(1 for j in range(n) if j != i and parts[i][0].distance(parts[j][0]) < 1.0) for i in range(n)]
    order = [min(range(n), key=lambda i: (nb[i], -parts[i][0].area))]
    while len(order) < n:
        last = parts[order[-1]][0]
        order.append(min((i for i in range(n) if i not in order), key=lambda i: (parts[i][0].distance(last), i)))
    travel_deg = crab_travel_deg(robot)
    try:
        pre, least_mm, least_bytes = parts_lower_bounds(room, robot, parts, run_split_mm)
    except FormatLimit:                 # one part alone is more than a schedule holds
        return None
    if least_mm > MAX_PLAN_MM or plain_image_bytes is not None and least_bytes > plain_image_bytes:
        return None
    chain, angle, directions, left_out = None, None, [], []
    for k, i in enumerate(order):
        poly, ang = parts[i]
        sub = Room(room.name, poly, (), poly)
        c, s = math.cos(-ang), math.sin(-ang)

        def plan_frame(pt):
            return (c * pt[0] - s * pt[1], s * pt[0] + c * pt[1])
        near = None if chain is None else plan_frame(chain.pose)
        # it ends near the next part: the point of that part nearest to this one
        toward = None
        if k + 1 < n:
            toward = plan_frame(nearest_points(poly, parts[order[k + 1]][0])[1].coords[0])
        try:
            if i not in pre:
                raise UserError("too small for the robot")
            legs, pose0_plan, _, entry_pt = _crab_rows(sub, robot, None, ang, travel_deg, SHIFT_PAIRS,
                                                       order_start, near, toward, cells_pre=pre[i])
        except UserError:               # too small for the robot on its own: its floor stays missed
            left_out.append(poly)
            continue
        entry = _to_world((*entry_pt, 0.0), ang)[:2]
        if chain is None:               # the plan starts where the first part's would
            chain = _Chain(robot, room, _to_world(pose0_plan, ang))
        else:
            state = (list(chain.legs), chain.pose, chain.servo)
            try:
                chain.back_off(angle)
                if ang == angle:
                    chain.drive(ang, entry)
                else:
                    chain.turn(angle, ang, entry)
            except _NoTransit:          # no way there: its floor stays missed
                chain.legs, chain.pose, chain.servo = state
                left_out.append(poly)
                continue
            b = chain.builder(ang)      # from the entry point along the row to its end
            b.straight_to_x(pose0_plan[0])
            chain.append(b.legs)
        chain.append(list(legs))
        angle = ang
        directions.append(ang)
    if chain is None or len(set(directions)) < 2:
        return None
    reaches = [reach_of(room, robot, a, chain.space(a)[0]) for a in ROW_ANGLES]
    reachable = shapely.union_all([r.reachable for r in reaches])
    narrow = shapely.intersection_all([r.narrow for r in reaches])
    cut_off = shapely.union_all([r.cut_off for r in reaches]).difference(reachable).difference(narrow)
    walls = shapely.intersection_all([r.at_walls for r in reaches])
    beyond, why = shapely.Polygon(), ""
    if left_out:            # said, as rows say what lies beyond their rectangle
        planned = shapely.union_all([parts[i][0] for i in order if not any(parts[i][0] is p for p in left_out)])
        beyond = shapely.union_all(left_out).difference(planned).intersection(reachable)
        reachable = reachable.difference(beyond)
        why = ("a part of the floor given a row direction of its own that the per-cell plan could not plan "
               "(too small for the robot alone) or reach (no transit or turn there); --cell-directions room "
               "plans the room in one direction")
    reach = Reach(reaches[0].free_mm2, reachable, narrow, cut_off, walls, reaches[0].edge_mm, beyond, why)
    out = _finish_legs("crab-rows", room, robot, chain.legs, chain.start, 0.0, reach)
    return replace(out, directions=tuple(round(math.degrees(a)) for a in directions))


# ---- choosing ---------------------------------------------------------------------------------------------
ROW_ANGLES = (0.0, math.pi / 2)     # rows along the room's x axis, or along its y axis


def _valid(p: CoveragePlan) -> bool:
    return p.coverage.collision_mm2 <= 1e-6 and p.coverage.clearance_violation_mm2 <= 1e-6


def plan(room, robot, strategy: str = "best", order_start: bool = True,
         cell_directions: str = "auto", plain_image_bytes: int | None = None,
         run_split_mm: float | None = None) -> CoveragePlan:
    """One strategy's plan (rows and crab-rows: the better of the two row directions, and for
    crab-rows with use_cell_directions a direction per part of the floor), or for `best` the
    plan with the highest coverage among those without collision, ties within BEST_TIE_PCT
    points going to the shortest time. order_start, plain_image_bytes, run_split_mm: plan_crab_rows'."""
    per_cell = use_cell_directions(robot, cell_directions)
    stripe(robot, body(robot))          # a [cleaning] stripe outside the hull: the robot file's error
    if strategy == "best":
        planned, errors = {}, {}
        size = {} if plain_image_bytes is None else {"plain_image_bytes": plain_image_bytes,
                                                     "run_split_mm": run_split_mm}
        with progress.bar("planning the room", total=len(STRATEGIES), unit="strategy") as bar:
            # the strategies that refuse a floor too long for a schedule early go first: where
            # they both do and the spiral cannot reach a wall, no strategy covers the floor
            for name in sorted(STRATEGIES, key=lambda n: n == "spiral"):
                if name == "spiral" and isinstance(errors.get("crab-rows"), FormatLimit) and "rows" in errors \
                        and (cut := _spiral_cut_short(room, robot)) is not None:
                    raise _too_long_for_every_strategy(room, errors, cut)
                bar.describe(f"planning the room: {name}")
                try:
                    planned[name] = plan(room, robot, name, order_start, cell_directions, **size)
                except UserError as e:      # a strategy that cannot plan this room takes no part
                    errors[name] = e
                bar.update()
        candidates = [planned[n] for n in STRATEGIES if n in planned]
        why = [f"{n}: " + str(errors[n]).removeprefix(f"{room.name}: ").removeprefix(f"{n}: ")
               for n in STRATEGIES if n in errors]
        valid = [p for p in candidates if _valid(p)]
        if not valid:
            why += [f"{p.strategy}: collides ({p.coverage.collision_mm2:.0f} mm² outside the free area)"
                    for p in candidates]
            how = " without collision" if candidates else ""     # none planned at all: the reasons say why
            raise UserError(f"{room.name}: no strategy plans this room{how} ({'; '.join(why)}; expected a room "
                            "the robot fits in with room to turn or crab)")
        return _pick(valid)
    if strategy == "spiral":
        return plan_spiral(room, robot)
    if strategy not in ("rows", "crab-rows"):
        raise UserError(f"--strategy: unknown strategy (got {strategy!r}; expected one of "
                        f"{', '.join(STRATEGIES)}, best)")
    fn = plan_rows if strategy == "rows" else plan_crab_rows
    out, errs = [], []
    for angle in ROW_ANGLES:
        try:
            out.append(fn(room, robot, angle=angle, **({"order_start": order_start, "plain_image_bytes": plain_image_bytes,
                                                        "run_split_mm": run_split_mm}
                                                       if fn is plan_crab_rows else {})))
        except UserError as e:
            errs.append(e)
    if per_cell and fn is plan_crab_rows:
        mixed = plan_cell_directions(room, robot, order_start, plain_image_bytes=plain_image_bytes,
                                     run_split_mm=run_split_mm)
        if mixed is not None:
            out.append(mixed)
    if not out:
        # too long both ways: the direction that needs the least says what the floor needs
        if all(isinstance(e, FormatLimit) for e in errs):
            raise min(errs, key=lambda e: e.least_mm)
        raise errs[0]
    valid = [p for p in out if _valid(p)]
    return _pick(valid or out)


def _spiral_cut_short(room, robot) -> float | None:
    """Where the spiral (plan_spiral) ends at the longest path a schedule holds before it reaches
    a wall or furniture: the radius it reaches (mm) — it covers no more than that disc — else None."""
    spacing = (robot.cleaning.width_mm if robot.cleaning is not None
               else kinematics.width_over_wheels_mm(robot.geometry))
    _, _, inradius = spiral_start(room)
    if paths.spiral_arc_length_mm(spacing, 2 * math.pi * (inradius / spacing + 1.0)) <= paths.MAX_LENGTH_MM:
        return None
    # the spiral's radius grows by `spacing` a turn: its arc length to radius r is about pi r^2 / spacing
    return math.sqrt(paths.MAX_LENGTH_MM * spacing / math.pi)


def _too_long_for_every_strategy(room, errors, spiral_radius_mm: float) -> UserError:
    """best's one line for a floor no strategy covers within a schedule: crab-rows (and rows)
    need more than the format's length, the spiral ends long before the walls."""
    crab = errors["crab-rows"]
    rows = errors["rows"]
    rows_why = (f"rows at least {rows.least_mm / 1e6:.2f} km" if isinstance(rows, FormatLimit)
                else "rows cannot plan it either")
    disc_m2 = math.pi * spiral_radius_mm ** 2 / 1e6
    area_m2 = room.free_area_mm2 / 1e6
    return UserError(f"{room.name}: no strategy covers the floor ({area_m2:.0f} m²) within the schedule format's "
                     f"{MAX_PLAN_MM / 1e6:.1f} km: crab-rows needs at least {crab.least_mm / 1e6:.2f} km, "
                     f"{rows_why}, and the spiral ends at the path's {paths.MAX_LENGTH_MM / 1000:.0f} m, "
                     f"{disc_m2:.0f} m² about its start (expected a floor of at most about "
                     f"{area_m2 * MAX_PLAN_MM / crab.least_mm:.0f} m², or its parts "
                     "planned one at a time)")


def _pick(plans):
    top = max(p.coverage.coverage_pct for p in plans)
    near = [p for p in plans if p.coverage.coverage_pct >= top - BEST_TIE_PCT]
    return min(near, key=lambda p: p.time_s)
