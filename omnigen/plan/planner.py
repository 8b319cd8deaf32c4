"""Planners: from the ideal path to a curvature profile the robot can drive.

The robot drives curvature only, within two limits from the float model:
- |kappa| <= 1/radius_min (every servo within its range);
- |dkappa/ds| <= slew / (v * max_module |dservo/dkappa|): the servo's slew rate at the planned
  speed v, carried through the model's servo angle as a function of curvature.

`clamp` is the paper's rule (Zheng 2013 §2.3.3): |kappa| > 1/radius_min -> radius_min,
|kappa| < 1/radius_straight -> straight, open loop, so everything after a clamped stretch is
displaced. `track` (default) is a curvature-limited follower run offline: a vector-field path
follower with curvature feed-forward (heading error towards atan(d/approach)), whose output is
clamped to the curvature limit and rate-limited by the slew limit, so after an infeasible
stretch it rejoins the ideal path instead of running parallel to it.

Both return a `Plan`: curvature on a uniform arc-length grid, the planned path (that curvature
driven exactly), the ideal path's infeasible stretches, departure_mm (max distance from the
planned to the ideal path) and where the plan rejoins the ideal path after each stretch.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..model import kinematics
from .paths import Path, distance_along, distance_to_polyline, integrate_arcs
from ..target import TICK_HZ

PLANNERS = ("track", "clamp")
REJOIN_MM = 1.0             # "rejoined": the planned path within this of the ideal, for good
# The track plan is the follower's curvature made linear in pieces (so the fit holds it in as
# few segments as it has pieces): the chassis centre within SIMPLIFY_MM of where the follower's
# curvature takes it (measured against the follower's path within SIMPLIFY_WINDOW_MM along it),
# knots added SIMPLIFY_ROUNDS times at most, the offsets checked at every LP_STRIDE-th node
# in the linear programme (and at all of them after).
SIMPLIFY_MM = 0.25
SIMPLIFY_WINDOW_MM = 20.0
SIMPLIFY_ROUNDS = 12
LP_STRIDE = 4
# The linearised fit holds dense (nodes x knots) matrices, several at once: beyond this many
# cells (128 MiB each) the profile is kept as it is rather than simplified, so a long path on a
# tight robot costs memory in proportion to its length, not its square.
SIMPLIFY_MAX_CELLS = 16_000_000
# The linear programme's time grows about as knots^1.5 (HiGHS, dense: 49 knots 0.5 s, 471 knots
# 12 s, 925 knots 50-144 s on the development machine) and a round may solve it three times:
# beyond this many knots the profile is kept as it is (the fit then takes more segments), so no
# path plans for minutes. The suite's and the schedule matrix's paths take at most 51.
SIMPLIFY_MAX_KNOTS = 128
# The follower changes curvature at up to this share of the rate limit (Limits.rate_per_mm2:
# the servos' slew, and the modules' swing per frame), so the pieces have room to follow it.
FOLLOW_RATE_SHARE = 0.9
CURVATURE_MARGIN = 2.0      # the plan's curvature limit: this many curvature tolerances inside the tables'
SWING_FRAME_MM = 1.0        # the chassis' slide (the modules' swing) per 20 ms frame, at most


@dataclass(frozen=True)
class Limits:
    """What the robot can drive, from the float model and the robot file."""
    kappa_max_per_mm: float         # 1/radius_min
    kappa_straight_per_mm: float    # 1/radius_straight (clamp planner only)
    speed_mm_s: float               # planned cruise speed (the slew limit's worst case)
    slew_deg_per_s: float
    half_tick_deg: float            # half a servo PWM tick, as servo angle
    grid_kappa: np.ndarray = field(repr=False)            # curvature grid for the slope below
    grid_dservo_dkappa: np.ndarray = field(repr=False)    # max over modules |dservo/dkappa|, deg*mm
    grid_swing_mm: np.ndarray = field(repr=False)         # kinematics.swing_offset_mm on the grid

    @classmethod
    def from_robot(cls, robot, speed_mm_s: float) -> "Limits":
        # within the tables' range (kin_lookup saturates there, the firmware refuses beyond it)
        # and what the pulse limits let the servos reach, by CURVATURE_MARGIN curvature
        # tolerances: the fit may need to steer a little tighter than the plan to close its pose
        top = math.floor(2.0**32 / kinematics.radius_min_mm(robot)) / 2.0**32
        near = kinematics.inverse(robot.geometry, [top * (1 - 1e-6), top]).servo_deg
        dservo = float(np.max(np.abs(near[:, 1] - near[:, 0]))) / (top * 1e-6)      # deg*mm there
        kmax = top - CURVATURE_MARGIN * kinematics.half_tick_deg(robot) / dservo
        grid = np.linspace(-kmax, kmax, 401)
        servo = kinematics.inverse(robot.geometry, grid).servo_deg
        slope = np.max(np.abs(np.gradient(servo, grid, axis=1)), axis=0)
        swing = kinematics.swing_offset_mm(robot.geometry, grid, kmax)
        return cls(kmax, 1.0 / kinematics.radius_straight_mm(robot), float(speed_mm_s),
                   robot.servo.slew_deg_per_s, kinematics.half_tick_deg(robot), grid, slope, swing)

    def swing_offset_mm(self, kappa):
        """Sideways offset of the chassis centre from the arc point at curvature kappa
        (kinematics.swing_offset_mm): steering an offset module slides the chassis."""
        return np.interp(kappa, self.grid_kappa, self.grid_swing_mm)

    def _dservo_dkappa(self, kappa):
        return np.interp(np.clip(kappa, -self.kappa_max_per_mm, self.kappa_max_per_mm),
                         self.grid_kappa, self.grid_dservo_dkappa)

    def rate_per_mm2(self, kappa):
        """Largest |dkappa/ds| the servos follow at the planned speed, at curvature kappa: their
        slew rate, and the modules' swing: commanded once a frame, a curvature change slides
        the chassis sideways by |dY/dkappa| times it, and no more than SWING_FRAME_MM a frame."""
        slew = self.slew_deg_per_s / (self.speed_mm_s * self._dservo_dkappa(kappa))
        k = np.clip(kappa, -self.kappa_max_per_mm, self.kappa_max_per_mm)
        slide = np.interp(k, self.grid_kappa, np.abs(np.gradient(self.grid_swing_mm, self.grid_kappa)))
        frame_mm = self.speed_mm_s / TICK_HZ
        return np.minimum(slew, SWING_FRAME_MM / (np.maximum(slide, 1e-9) * frame_mm))

    def kappa_tol_per_mm(self, kappa):
        """The curvature change that moves the most sensitive servo by half a PWM tick."""
        return self.half_tick_deg / self._dservo_dkappa(kappa)


def jump_nodes(kappa: np.ndarray, limits: Limits, s_mm: np.ndarray | None = None) -> np.ndarray:
    """Nodes b where the curvature steps between b-1 and b: an isolated change of more than a
    servo tick (not a steep ramp, whose neighbouring changes are alike) and, given the nodes'
    positions, more than the rate limit allows over the step (a follower's fastest change is
    no step). The planned path holds the old curvature up to b and switches there."""
    dk = np.abs(np.diff(kappa))
    if len(dk) < 3:
        return np.zeros(0, dtype=np.int64)
    neighbours = np.maximum(np.concatenate(([0.0], dk[:-1])), np.concatenate((dk[1:], [0.0])))
    tol = limits.kappa_tol_per_mm(kappa[1:])
    step = dk > 2 * tol
    if s_mm is not None:
        step &= dk > 1.5 * limits.rate_per_mm2(kappa[1:]) * np.diff(s_mm)
    return np.flatnonzero(step & (dk > 4 * neighbours)) + 1


@dataclass(frozen=True)
class Stretch:
    """Where the ideal path asks for more than the robot can do."""
    kind: str           # "curvature" (|kappa| > 1/radius_min) or "curvature rate" (servo slew)
    start_mm: float     # along the ideal path
    length_mm: float
    peak: float         # max |kappa| (1/mm) or max |dkappa/ds| (1/mm^2) inside
    limit: float        # the limit it exceeds, same unit


@dataclass(frozen=True)
class Rejoin:
    """After an infeasible stretch: where the planned path is back within REJOIN_MM of the ideal
    path for good (until the next stretch)."""
    stretch: Stretch
    at_mm: float | None         # along the planned path; None = never rejoins
    ideal_at_mm: float | None   # the ideal path's s there
    after_mm: float | None      # along the ideal path, from the stretch's end to the rejoin


@dataclass(frozen=True)
class Plan:
    planner: str
    ideal: Path
    limits: Limits
    s_mm: np.ndarray            # uniform grid, same spacing as the ideal path
    kappa_per_mm: np.ndarray    # planned curvature at the nodes (linear in between)
    x_mm: np.ndarray            # the arc point: that curvature driven exactly, as arcs
    y_mm: np.ndarray
    heading_rad: np.ndarray
    chassis_x_mm: np.ndarray    # the planned path of the chassis centre A: the arc point
    chassis_y_mm: np.ndarray    # offset sideways by the modules' swing (Limits.swing_offset_mm)
    ideal_s_mm: np.ndarray      # the ideal path's s each node tracks
    jumps: np.ndarray           # nodes where the curvature steps (held up to the node)
    stretches: tuple[Stretch, ...]
    distance_to_ideal_mm: np.ndarray
    rejoins: tuple[Rejoin, ...]

    @property
    def length_mm(self) -> float:
        return float(self.s_mm[-1])

    @property
    def departure_mm(self) -> float:
        return float(np.max(self.distance_to_ideal_mm))

    @property
    def infeasible_mm(self) -> float:
        return float(sum(st.length_mm for st in self.stretches))


def _runs(mask: np.ndarray):
    """(start, stop) index pairs of the True runs of a boolean array (stop exclusive)."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def infeasible_masks(path: Path, limits: Limits):
    """Per sample: over the curvature limit; over the curvature-rate limit (but within the first)."""
    k = path.kappa_per_mm
    over_k = np.abs(k) > limits.kappa_max_per_mm * (1 + 1e-9)
    rate = np.abs(np.gradient(k, path.s_mm))
    over_rate = ~over_k & (rate > limits.rate_per_mm2(k) * (1 + 1e-9))
    return over_k, over_rate, rate


def infeasible_stretches(path: Path, limits: Limits) -> tuple[Stretch, ...]:
    over_k, over_rate, rate = infeasible_masks(path, limits)
    s, h = path.s_mm, path.spacing_mm
    out = []
    for kind, mask, value, limit in (("curvature", over_k, np.abs(path.kappa_per_mm), None),
                                     ("curvature rate", over_rate, rate, None)):
        for a, b in _runs(mask):
            lim = limits.kappa_max_per_mm if kind == "curvature" else float(
                np.min(limits.rate_per_mm2(path.kappa_per_mm[a:b])))
            # each sample stands for h of path (half a spacing either side, within the path)
            start = max(0.0, s[a] - h / 2)
            stop = min(path.length_mm, s[b - 1] + h / 2)
            out.append(Stretch(kind, float(start), float(stop - start), float(np.max(value[a:b])), float(lim)))
    return tuple(sorted(out, key=lambda st: st.start_mm))


def _finish(planner: str, path: Path, limits: Limits, s: np.ndarray, kappa: np.ndarray,
            ideal_s: np.ndarray) -> Plan:
    jumps = jump_nodes(kappa, limits, s)
    per_step = (kappa[:-1] + kappa[1:]) / 2         # linear between nodes...
    per_step[jumps - 1] = kappa[jumps - 1]          # ...except into a jump: held, then switched
    x, y, th = integrate_arcs(np.diff(s), kappa, path.pose0, per_step=per_step)
    cx, cy = chassis_path(np.diff(s), per_step, kappa, path.pose0, limits)
    dist = distance_to_polyline(cx, cy, path.x_mm, path.y_mm)
    stretches = infeasible_stretches(path, limits)
    return Plan(planner, path, limits, s, kappa, x, y, th, cx, cy, ideal_s, jumps, stretches, dist,
                _rejoins(s, ideal_s, dist, stretches))


def chassis_path(step_mm, kappa_step, kappa_nodes, pose0, limits: Limits):
    """Where the chassis centre A goes for a curvature profile, the modules' swing included.

    A moves at the schedule's speed along its heading (s is A's arc length, dθ/ds = κ) and
    slides sideways by dY(κ) as the servos steer (Limits.swing_offset_mm, Y = 0 straight
    ahead, where every run starts). With V = A - n(θ)·Y, V' = u(θ)·(1 + κ·Y): V follows arcs,
    A sits Y beside it. Returns A's x, y at the nodes.
    """
    h = np.asarray(step_mm, dtype=float)
    k = np.asarray(kappa_step, dtype=float)
    off_nodes = limits.swing_offset_mm(kappa_nodes)
    off_step = (off_nodes[:-1] + off_nodes[1:]) / 2
    dth = k * h
    th = pose0[2] + np.concatenate([[0.0], np.cumsum(dth)])
    chord = h * (1.0 + k * off_step) * np.sinc(dth / (2 * np.pi))
    mid = th[:-1] + dth / 2
    vx = pose0[0] + np.concatenate([[0.0], np.cumsum(chord * np.cos(mid))])
    vy = pose0[1] + np.concatenate([[0.0], np.cumsum(chord * np.sin(mid))])
    return vx - np.sin(th) * off_nodes, vy + np.cos(th) * off_nodes


def _rejoins(s, ideal_s, dist, stretches) -> tuple[Rejoin, ...]:
    out = []
    for n, st in enumerate(stretches):
        end_ideal = st.start_mm + st.length_mm
        i_end = min(int(np.searchsorted(ideal_s, end_ideal)), len(s) - 1)
        nxt = stretches[n + 1].start_mm if n + 1 < len(stretches) else math.inf
        i_next = max(i_end + 1, min(int(np.searchsorted(ideal_s, nxt)), len(s)))
        far = np.flatnonzero(dist[i_end:i_next] >= REJOIN_MM)
        if len(far) and i_end + far[-1] == i_next - 1:
            out.append(Rejoin(st, None, None, None))
            continue
        i = i_end + (far[-1] + 1 if len(far) else 0)
        out.append(Rejoin(st, float(s[i]), float(ideal_s[i]), float(max(0.0, ideal_s[i] - end_ideal))))
    return tuple(out)


def plan_spacing_mm(path: Path, unit_mm: float | None) -> float:
    """The plan's grid: the path's spacing, rounded to a multiple of unit_mm (the schedule's
    length unit, so every node is a representable segment boundary)."""
    if not unit_mm:
        return path.spacing_mm
    return unit_mm * max(1, round(path.spacing_mm / unit_mm))


# ---- clamp: the paper's rule --------------------------------------------------------------------
def clamp(path: Path, limits: Limits, step_mm: float | None = None, unit_mm: float | None = None) -> Plan:
    step = step_mm or path.spacing_mm
    s = np.arange(int(path.length_mm / step + 1e-9) + 1) * step
    # the last node at the path's end (on the unit grid), not up to a step short of it
    end = path.length_mm if not unit_mm else math.floor(path.length_mm / unit_mm + 1e-9) * unit_mm
    if end - s[-1] > 1e-9 * step:
        s = np.append(s, end)
    k = np.interp(s, path.s_mm, path.kappa_per_mm)
    # a step of the ideal curvature (between two of its samples) stays a step on this grid:
    # a node inside it takes the value of its nearer side, not a blend
    for b in jump_nodes(path.kappa_per_mm, limits):
        lo, hi = path.s_mm[b - 1], path.s_mm[b]
        inside = (s > lo) & (s < hi)
        k[inside] = np.where(s[inside] < (lo + hi) / 2, path.kappa_per_mm[b - 1], path.kappa_per_mm[b])
    kmax = limits.kappa_max_per_mm
    planned = np.where(np.abs(k) < limits.kappa_straight_per_mm, 0.0, np.clip(k, -kmax, kmax))
    return _finish("clamp", path, limits, s, planned, s.copy())


# ---- track: a curvature-limited follower, offline ---------------------------------------------------
def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _project(X, Y, TH, K, hi: float, m: int, x: float, y: float) -> float:
    """Arc length of the point nearest (x, y) on the ideal path near its sample m (spacing hi):
    one Newton step in the curve's local frame (tangent and curvature) there, so the result
    moves smoothly with (x, y) (a polyline projection sticks to the vertices from afar)."""
    c, s = math.cos(TH[m]), math.sin(TH[m])
    along = (x - X[m]) * c + (y - Y[m]) * s
    lat = -(x - X[m]) * s + (y - Y[m]) * c
    step = along / max(1.0 - K[m] * lat, 0.1)
    return m * hi + max(-2.0 * hi, min(2.0 * hi, step))


def track(path: Path, limits: Limits, step_mm: float | None = None, unit_mm: float | None = None,
          approach_mm: float | None = None, ramp_mm: float = 10.0) -> Plan:
    """Follow the ideal path with |kappa| <= kappa_max and |dkappa/ds| <= the slew limit.

    Law (per step h of the plan's grid): lateral offset d (left +) and heading error e from
    the reference point, which moves along the ideal path as the robot's projection does
    (Frenet rate cos(e)/(1 - kappa_ref d), corrected by one Newton step and kept monotone);
    command kappa_ff - (4/approach)*wrap(e + atan(d/approach)), kappa_ff = kappa_ref cos(e)/(1 -
    kappa_ref d). Linearised: d'' + (4/a) d' + (4/a^2) d = 0, critically damped over a/2.
    The offsets are those of the chassis centre A, which sits beside the arc point by the
    modules' swing (Limits.swing_offset_mm): so the follower never simply copies the ideal
    curvature, whose changes would slide A off the path.
    """
    kmax = limits.kappa_max_per_mm
    a = approach_mm if approach_mm is not None else 0.5 / kmax
    gain = 4.0 / a
    h = step_mm or path.spacing_mm      # the robot's step
    hi = path.spacing_mm                # the ideal path's grid
    n = len(path.s_mm)
    length = path.length_mm
    X, Y, TH, K = (arr.tolist() for arr in (path.x_mm, path.y_mm, path.heading_rad, path.kappa_per_mm))
    over_k, over_rate, _ = infeasible_masks(path, limits)
    infeasible_at = (over_k | over_rate).tolist()
    # per sample: the last sample the nearest-point search may reach from here (itself if the
    # path is feasible here and for the next approach distance)
    window_end = np.arange(n)
    margin = int(math.ceil(a / hi))
    # ...and at most half the robot's tightest circle ahead, so a path that comes back near
    # itself (a figure eight's crossing) is not skipped
    reach = int(math.pi / kmax / hi)
    for first, end in _runs(over_k):
        stop = min(n - 1, end - 1 + margin)
        span = slice(max(0, first - margin), stop + 1)
        window_end[span] = np.maximum(window_end[span], stop)
    # rate limit per step as a function of the current curvature (fine table, linear lookup)
    rate_grid = np.linspace(-kmax, kmax, 2001)
    rate_step = (limits.rate_per_mm2(rate_grid) * h * FOLLOW_RATE_SHARE).tolist()
    rate_scale = (len(rate_grid) - 1) / (2 * kmax)

    def ref(sr):
        f = sr / hi
        j = min(int(f), n - 2)
        f -= j
        th0 = TH[j]
        return (X[j] + f * (X[j + 1] - X[j]), Y[j] + f * (Y[j + 1] - Y[j]),
                th0 + f * (TH[j + 1] - th0), K[j] + f * (K[j + 1] - K[j]))

    x, y, th = path.pose0
    kap = max(-kmax, min(kmax, K[0]))
    rate = 0.0                      # dkappa per step
    ramp = max(ramp_mm, 2 * h)
    sr = 0.0
    kappas, refs = [kap], [0.0]
    cos, sin, atan = math.cos, math.sin, math.atan
    max_steps = 4 * n + 1000        # a follower that never reaches the end is a bug: stop anyway
    sw_grid, sw_mm = limits.grid_kappa.tolist(), limits.grid_swing_mm.tolist()
    sw_scale = (len(sw_grid) - 1) / (sw_grid[-1] - sw_grid[0])

    sw0, sw_last = sw_grid[0], len(sw_grid) - 2

    def swing(k):
        f = (k - sw0) * sw_scale
        j = int(f)
        j = 0 if j < 0 else (sw_last if j > sw_last else j)
        return sw_mm[j] + (f - j) * (sw_mm[j + 1] - sw_mm[j])

    # The loop runs once per step of the plan (tens of thousands): the clamps are written out
    # as what max(lo, min(hi, v)) returns (v when strictly inside, else the bound), and a value
    # used twice is computed once -- the same operations on the same floats, so the same bits.
    pi, two_pi = math.pi, 2 * math.pi
    nkmax = -kmax
    window_end = window_end.tolist()
    while len(kappas) < max_steps:
        xr, yr, thr, kr = ref(sr)
        c, s_ = cos(thr), sin(thr)
        # the chassis centre A = V + n(θ)·Y(κ), not the arc point V, must follow the path: V
        # is steered onto the path shifted by -n·Y at the reference's own curvature (the
        # current κ's slide would feed straight through into the error and ring)
        off = swing(kr)
        ex, ey = x - (xr + s_ * off), y - (yr - c * off)
        d = -ex * s_ + ey * c
        e = (th - thr + pi) % two_pi - pi                       # _wrap
        ce = cos(e)
        denom = 1.0 - kr * d
        if 0.1 > denom:                                         # max(1.0 - kr * d, 0.1)
            denom = 0.1
        j = int(sr / hi)
        cmd = kr * ce / denom - gain * ((e + atan(d / a) + pi) % two_pi - pi)
        m = kmax if not cmd < kmax else cmd                     # max(-kmax, min(kmax, cmd))
        cmd = m if m > nkmax else nkmax
        # smooth rate limit: the curvature heads for the command over 2*ramp mm, its rate
        # within the slew limit and changing by at most that limit per `ramp` mm (no kinks
        # for a 50 Hz executor to straddle; the approach over twice the jerk's length never
        # asks for more jerk than that, so it does not overshoot)
        lim = rate_step[int((kap + kmax) * rate_scale + 0.5)]          # per step
        jr = j if j < n - 2 else n - 2
        # the reference's own slope, where the robot can follow it
        ff = 0.0 if infeasible_at[jr] else (K[jr + 1] - K[jr]) / hi * h * (ce if ce > 0.0 else 0.0) / denom
        v = ff + (cmd - kap) * h / (2 * ramp)
        m = lim if not v < lim else v                           # max(-lim, min(lim, v))
        want = m if m > -lim else -lim
        step_lim = lim * h / ramp                               # -lim * h / ramp is its negative
        v = want - rate
        m = step_lim if not v < step_lim else v
        rate += m if m > -step_lim else -step_lim
        v = kap + rate
        m = kmax if not v < kmax else v
        new = m if m > nkmax else nkmax
        rate = new - kap                # held at the limit, the rate is what it moved (no wind-up)
        mean = (kap + new) * 0.5
        dth = mean * h
        # (x, y) is the arc point V: it moves (1 + κ·Y) per mm of the chassis centre's arc
        hv = h * (1.0 + mean * swing(mean))
        chord = hv if dth == 0.0 else 2.0 * sin(dth / 2) * hv / dth
        mid = th + dth / 2
        x += chord * cos(mid)
        y += chord * sin(mid)
        th += dth
        kap = new
        # reference progress: inside (or just before) an infeasible stretch the robot cannot
        # follow the ideal path, so the reference is the nearest point up to just past the
        # stretch's end (window_end, reach); elsewhere the Frenet rate, then one Newton step on the projection.
        if j > n - 1:
            j = n - 1
        w_end = window_end[j]
        if w_end > j + reach:
            w_end = j + reach
        if w_end > j:
            seg = slice(j, w_end + 1)
            near = j + int(np.argmin((path.x_mm[seg] - x) ** 2 + (path.y_mm[seg] - y) ** 2))
            sp = max(sr, _project(X, Y, TH, K, hi, near, x, y))      # continuous: no steps of hi
        else:
            v = h * ce / denom
            sp = sr + (v if v > 0.0 else 0.0)
            if sp < length:
                xr, yr, thr, kr = ref(sp)
                c, s_ = cos(thr), sin(thr)
                along = (x - xr) * c + (y - yr) * s_
                lat = -(x - xr) * s_ + (y - yr) * c
                sp += along / max(1.0 - kr * lat, 0.1)
            sp = min(max(sp, sr), sr + 4 * h)
        if sp >= length:
            # this node would pass the ideal path's end: a last, shorter step to the end
            frac = (length - sr) / (sp - sr) if sp > sr else 0.0
            last = frac * h if not unit_mm else math.floor(frac * h / unit_mm + 1e-9) * unit_mm
            s = np.arange(len(kappas)) * h
            if last > 1e-9 * h:
                kappas.append(kappas[-1] + (kap - kappas[-1]) * last / h)
                refs.append(length)
                s = np.append(s, s[-1] + last)
            break
        sr = sp
        kappas.append(kap)
        refs.append(sr)
    else:
        s = np.arange(len(kappas)) * h
    raw = np.array(kappas)
    kappa = simplify(path, limits, s, raw)
    s, kappa, refs = _end_where(path, limits, s, raw, kappa, np.array(refs), unit_mm)
    return _finish("track", path, limits, s, kappa, refs)


def _end_where(path: Path, limits: Limits, s, raw, kappa, refs, unit_mm):
    """The simplified profile's end moved (on the unit grid) to where the follower's chassis
    path ends: its small lateral offsets on curves leave a little along the path."""
    if kappa is raw or len(s) < 3:
        return s, kappa, refs
    h = np.diff(s)
    ax, ay = chassis_path(h, (raw[:-1] + raw[1:]) / 2, raw, path.pose0, limits)
    bx, by = chassis_path(h, (kappa[:-1] + kappa[1:]) / 2, kappa, path.pose0, limits)
    tx, ty = ax[-1] - ax[-2], ay[-1] - ay[-2]
    along = ((bx[-1] - ax[-1]) * tx + (by[-1] - ay[-1]) * ty) / math.hypot(tx, ty)
    end = s[-1] - along
    if unit_mm:
        end = round(end / unit_mm) * unit_mm
    keep = int(np.searchsorted(s, end - 1e-9))        # nodes strictly before the new end
    keep = max(keep, 2)
    s2 = np.append(s[:keep], end)
    k2 = np.append(kappa[:keep], np.interp(end, s, kappa))
    r2 = np.append(refs[:keep], refs[-1])
    return s2, k2, r2


def _knots_dp(s: np.ndarray, kappa: np.ndarray, band: float, offset_mm: float) -> list[int]:
    """Nodes where a line between neighbouring ones strays from kappa by more than `band`, or
    by more than turns it offset_mm off over the line's length L (a deviation d bends a piece
    by about d L^2 / 8), the ends included: Douglas-Peucker on kappa(s)."""
    knots = {0, len(s) - 1}
    stack = [(0, len(s) - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        line = kappa[a] + (kappa[b] - kappa[a]) * (s[a:b + 1] - s[a]) / (s[b] - s[a])
        dev = np.abs(kappa[a:b + 1] - line)
        m = int(np.argmax(dev))
        if dev[m] > min(band, 8 * offset_mm / (s[b] - s[a]) ** 2):
            knots.add(a + m)
            stack += [(a, a + m), (a + m, b)]
    return sorted(knots)


def _hat_basis(s: np.ndarray, knots: list[int]) -> np.ndarray:
    """(nodes, knots) values of the piecewise-linear hat functions on the knots."""
    kn = np.asarray(knots)
    basis = np.zeros((len(s), len(kn)))
    for n in range(len(kn)):
        basis[kn[n], n] = 1.0
        if n > 0:
            a, b = kn[n - 1], kn[n]
            basis[a:b, n] = (s[a:b] - s[a]) / (s[b] - s[a])
        if n + 1 < len(kn):
            a, b = kn[n], kn[n + 1]
            basis[a + 1:b + 1, n] = (s[b] - s[a + 1:b + 1]) / (s[b] - s[a])
    return basis


def simplify(path: Path, limits: Limits, s: np.ndarray, kappa: np.ndarray) -> np.ndarray:
    """The follower's curvature profile made linear in pieces (continuous), so the fit holds it
    in one segment per piece: the chassis centre within SIMPLIFY_MM of where the follower's
    profile takes it, every piece's slope within the rate limit. Knots: where a line strays
    from the profile by what would slide the chassis by SIMPLIFY_MM (Douglas-Peucker); their
    values: linear least squares on the chassis centre's lateral offset (the profile's small
    changes, linearised: the arc point's offset from the heading change, plus the swing's
    slide), the rates bounded; then the exact check, and knots added where it fails.
    Returns the new curvature at the nodes."""
    if len(jump_nodes(kappa, limits, s)) or len(s) < 4:
        return kappa
    h = np.diff(s)
    th = path.pose0[2] + np.concatenate([[0.0], np.cumsum((kappa[:-1] + kappa[1:]) / 2 * h)])
    ax, ay = chassis_path(h, (kappa[:-1] + kappa[1:]) / 2, kappa, path.pose0, limits)
    swing = limits.swing_offset_mm(kappa)
    slide = np.interp(kappa, limits.grid_kappa, np.gradient(limits.grid_swing_mm, limits.grid_kappa))
    ux, uy = np.cos(th), np.sin(th)
    vx, vy = ax + uy * swing, ay - ux * swing           # the arc point V = A - n(theta) Y
    tx, ty = np.gradient(ax), np.gradient(ay)           # the chassis centre's own direction
    norm = np.hypot(tx, ty)
    tx, ty = tx / norm, ty / norm
    nx, ny = -ty, tx
    # the follower's chassis path, continued straight at both ends: a piece's end a little
    # further along is no miss
    reach = 2 * SIMPLIFY_WINDOW_MM
    ex = np.concatenate([[ax[0] - reach * tx[0]], ax, [ax[-1] + reach * tx[-1]]])
    ey = np.concatenate([[ay[0] - reach * ty[0]], ay, [ay[-1] + reach * ty[-1]]])
    es = np.concatenate([[s[0] - reach], s, [s[-1] + reach]])
    w = np.zeros(len(s))                     # trapezoid weights of the nodes
    w[:-1] += h / 2
    w[1:] += h / 2
    band = SIMPLIFY_MM / max(float(np.max(np.abs(slide))), 1e-9)
    rate = limits.rate_per_mm2(kappa)
    kmax = limits.kappa_max_per_mm
    knots = _knots_dp(s, kappa, band, SIMPLIFY_MM / 2)
    # A's offset across its path at node m from small curvature changes dk at the nodes
    # (linearised): the heading change turns V about each earlier node, V's speed factor
    # 1 + kappa Y changes, and A = V + n Y moves with Y(kappa) and with n's turn
    wc = w[:, None]
    speed = swing + kappa * slide                       # d(kappa Y)/dkappa
    n_dot_n = (nx * -uy + ny * ux)[:, None]
    n_dot_u = (nx * ux + ny * uy)[:, None]
    v_dot_t = (tx * vx + ty * vy)[:, None]
    slide_n, swing_n = n_dot_n * slide[:, None], n_dot_u * swing[:, None]
    by_vx, by_vy, by_ux, by_uy = vx[:, None], vy[:, None], (speed * ux)[:, None], (speed * uy)[:, None]

    def cw(v):
        """The weighted running sum down the nodes of a temporary v, in v's own buffer."""
        v *= wc
        return np.cumsum(v, axis=0, out=v)

    def across(cols):
        """turn + along + n.n slide cols - n.u swing cw(cols), with turn = (t.V) cw(cols) -
        tx cw(cols vx) - ty cw(cols vy) and along = nx cw(cols speed ux) + ny cw(cols speed
        uy): those operations in that order (a product's operands either way round give the
        same bits), in place, so the nodes x knots matrices are a handful, not a score."""
        summed = cw(cols.copy())
        out = v_dot_t * summed
        part = cw(cols * by_vx)
        part *= tx[:, None]
        out -= part
        part = cw(cols * by_vy)
        part *= ty[:, None]
        out -= part
        along = cw(cols * by_ux)
        along *= nx[:, None]
        part = cw(cols * by_uy)
        part *= ny[:, None]
        along += part
        out += along
        out += np.multiply(slide_n, cols, out=part)
        out -= np.multiply(swing_n, summed, out=summed)
        return out

    for _ in range(SIMPLIFY_ROUNDS):
        if len(s) * (len(knots) + 1) > SIMPLIFY_MAX_CELLS or len(knots) > SIMPLIFY_MAX_KNOTS:
            return kappa
        basis = _hat_basis(s, knots)
        lin = across(np.column_stack([basis, kappa]))
        g, base = lin[:, :-1], lin[:, -1]
        kn = np.asarray(knots)
        n_k = len(kn)
        steps = np.array([float(np.min(rate[kn[n]:kn[n + 1] + 1])) * (s[kn[n + 1]] - s[kn[n]])
                          for n in range(n_k - 1)])
        near = (kn[:, None] + np.arange(-LP_STRIDE, LP_STRIDE + 1)[None, :]).ravel()
        rows = np.unique(np.clip(np.concatenate([np.arange(0, len(s), LP_STRIDE), near]), 0, len(s) - 1))
        rest = np.zeros(len(s))          # what the linearisation misses, from the last solution
        best = None
        for _ in range(3):
            values = _minimax_knots(g[rows], base[rows] - rest[rows], steps, kmax)
            if values is None:
                break
            out = basis @ values
            bx, by = chassis_path(h, (out[:-1] + out[1:]) / 2, out, path.pose0, limits)
            miss = distance_along(bx, by, s, ex, ey, es, SIMPLIFY_WINDOW_MM)
            if best is None or miss.max() < best[1].max():
                best = (out, miss)
            if miss.max() <= SIMPLIFY_MM:
                return out
            rest = ((bx - ax) * nx + (by - ay) * ny) - (g @ values - base)
        if best is None:
            return kappa
        # knots in the middle of every piece where the exact check failed, and of its
        # neighbours (the offset there may come from before)
        far = np.flatnonzero(best[1] > SIMPLIFY_MM)
        where = np.unique(np.clip(np.searchsorted(kn, far, side="right") - 1, 0, n_k - 2))
        where = np.unique(np.clip(np.concatenate([where - 1, where, where + 1]), 0, n_k - 2))
        new = {int((kn[p] + kn[p + 1]) // 2) for p in where} - set(knots)
        if not new:
            return kappa
        knots = sorted(set(knots) | new)
    return kappa


def _minimax_knots(g: np.ndarray, target: np.ndarray, steps: np.ndarray, kmax: float):
    """The knot values c minimising max |g c - target| with |c| <= kmax and |c[n+1] - c[n]| <=
    steps[n] (a linear programme), or None."""
    from scipy.optimize import linprog
    rows, n_k = g.shape
    ones = np.ones((rows, 1))
    diff = np.zeros((n_k - 1, n_k + 1))
    diff[np.arange(n_k - 1), np.arange(n_k - 1)] = -1.0
    diff[np.arange(n_k - 1), np.arange(1, n_k)] = 1.0
    a_ub = np.vstack([np.hstack([g, -ones]), np.hstack([-g, -ones]), diff, -diff])
    b_ub = np.concatenate([target, -target, steps, steps])
    cost = np.zeros(n_k + 1)
    cost[-1] = 1.0
    sol = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=[(-kmax, kmax)] * n_k + [(0, None)], method="highs")
    return sol.x[:-1] if sol.status == 0 else None


def plan(path: Path, robot, planner: str = "track", speed_mm_s: float | None = None,
         unit_mm: float | None = None) -> Plan:
    """Plan `path` for `robot`; the grid's spacing is a multiple of unit_mm when given."""
    speed = robot.drive.max_speed_mm_s if speed_mm_s is None else speed_mm_s
    limits = Limits.from_robot(robot, speed)
    step = plan_spacing_mm(path, unit_mm)
    if planner == "clamp":
        return clamp(path, limits, step, unit_mm)
    if planner == "track":
        return track(path, limits, step, unit_mm)
    raise ValueError(f"unknown planner {planner!r}")
