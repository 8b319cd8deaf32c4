"""The fit: a planned curvature profile -> segments whose curvature is linear in s.

The binding constraint is the curvature tolerance: at every plan node the segment's curvature
stays within half a servo PWM tick of the planned one (so the servo commands the tables derive
are the plan's). For a segment that starts at a given curvature (the previous one's end: no
step at the joint) that is a cone of slopes narrowing node by node; the segment runs to the
last node where the cone is not empty, so its length is found in one pass, not by trial. Inside
the cone, the slope is the one that closes the pose: the end's lateral offset plus its heading
error over a look-ahead distance, measured where the end is on the planned path, so pose errors
never accumulate. The position tolerance is checked along each segment and shortens it (by
bisection) where it binds. Curvature steps of the plan are joints: the segment before ends on
the old value, the next one starts on the new one. docs/schedule.md, "Fit".

Returns quantised pieces (length, unit, kappa0, slope); the schedule (omnigen.plan.schedule) gives
them their speed and flags, replays them and refits where the replay strays (`fit(..., pose0,
kappa0)` continues a fit from any node).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from ..twin.sched import COARSE_SHIFT, FINE_SHIFT, MAX_SEGMENT_U

if TYPE_CHECKING:
    from .planner import Plan

# the largest slope each unit holds: slope (kappa_q32 per unit * 2^16) within int32
# a joint may step by this share of the curvature tolerance when that closes the pose (a tick
# straddling it turns at most that step times half a tick's travel into heading)
JOINT_STEP_SHARE = 0.5
# a segment may leave this share of the position tolerance unclosed at its end, as lateral
# offset and as heading error over CARRY_LOOK_MM
CARRY_SHARE = 0.05
CARRY_LOOK_MM = 100.0
# The executor reads a segment's curvature at the unit its tick's lead falls in: a tick grid
# commensurate with the unit (a speed of whole units per tick) reads every unit at the same
# phase, so the staircase can sit up to half a unit's increment off the line for the whole
# segment, turning the run by up to its curvature change times half a unit. A coarse segment
# (1/16 mm units) changes its curvature by at most this much, so that stays below
# COARSE_BIAS_RAD; a longer change is fine segments (1/256 mm: 16 times less).
COARSE_BIAS_RAD = 2e-6
COARSE_DKAPPA_MAX = 2 * COARSE_BIAS_RAD / 2.0 ** (COARSE_SHIFT - 16)
_SLOPE_MAX = {shift: 2.0**31 / 2**16 / 2**32 / (2.0**(shift - 16)) for shift in (FINE_SHIFT, COARSE_SHIFT)}


@dataclass(frozen=True)
class Piece:
    """One fitted segment: nodes i..j of the plan, quantised as a schedule segment stores it."""
    i: int
    j: int
    length_u: int
    coarse: bool
    kappa0_q32: int
    slope: int
    # (lateral mm, heading rad) the fit expects off the plan at its end: the schedule's check
    # compares the replay with it to find where the model and the executor part
    end_error: tuple = field(default=(0.0, 0.0), compare=False)

    @property
    def shift(self) -> int:
        return COARSE_SHIFT if self.coarse else FINE_SHIFT

    @property
    def length_mm(self) -> float:
        return (self.length_u << self.shift) / 65536

    @property
    def kappa_start(self) -> float:
        """The line's value at the start (kappa0 is stored half a unit of slope on)."""
        return (self.kappa0_q32 - self.slope / 131072) / 2**32

    @property
    def kappa_end(self) -> float:
        return self.kappa_start + self.slope * self.length_u / 65536 / 2**32


def _chord(step, dth):
    """Chord of an arc of length `step` turning by dth: step * sin(dth/2)/(dth/2)."""
    return step * np.sinc(dth / (2 * np.pi))


def _arc(pose, ka, kb, length, u):
    """Poses at u (from 0) along a segment with curvature linear from ka to kb over length."""
    du = u[1:] - u[:-1]
    um = (u[:-1] + u[1:]) * 0.5
    dth = (ka + (kb - ka) * um / length) * du       # exact heading change for linear curvature
    th = np.empty(len(u))
    th[0] = pose[2]
    np.cumsum(dth, out=th[1:])
    th[1:] += pose[2]
    chord = _chord(du, dth)
    mid = th[:-1] + dth * 0.5
    x = np.empty(len(u))
    y = np.empty(len(u))
    x[0], y[0] = pose[0], pose[1]
    np.cumsum(chord * np.cos(mid), out=x[1:])
    np.cumsum(chord * np.sin(mid), out=y[1:])
    x[1:] += pose[0]
    y[1:] += pose[1]
    return x, y, th


class _Fitter:
    def __init__(self, plan: Plan, tol_mm: float, kappa_tol, breaks, jumps, kappa_max_per_mm: float,
                 joint_step_share: float = None, rate_max_per_mm2=None, quantise: bool = True,
                 ticks_mm=None):
        self.s, self.k = plan.s_mm, plan.kappa_per_mm
        self.x, self.y, self.th = plan.x_mm, plan.y_mm, plan.heading_rad
        self.cos_th, self.sin_th = np.cos(self.th), np.sin(self.th)
        self.tol_nodes = np.broadcast_to(np.asarray(tol_mm, dtype=float), self.s.shape)
        self.kappa_tol = np.broadcast_to(np.asarray(kappa_tol, dtype=float), self.s.shape)
        self.kappa_max = kappa_max_per_mm   # no end beyond the tables' range (the firmware refuses it)
        self.joint_step_share = JOINT_STEP_SHARE if joint_step_share is None else joint_step_share
        self.rate_max = None if rate_max_per_mm2 is None else \
            np.broadcast_to(np.asarray(rate_max_per_mm2, dtype=float), self.s.shape)
        self.quantise = quantise
        self.jumps = set(int(b) for b in jumps)
        self.ticks = None
        self.done_starts, self.done_ends = [], []     # the committed segments: start (mm), end value
        if ticks_mm is not None and len(ticks_mm) > 1:
            self._set_ticks(np.asarray(ticks_mm, dtype=float))
        self.q16 = np.round(self.s * 65536).astype(np.int64)   # exact: the grid is 1/16 mm
        self.breaks = np.asarray(sorted(set(int(b) for b in breaks)), dtype=np.int64)
        self.over_tolerance = []      # (node, lateral mm) where no length kept the pose within tol
        # where the plan's curvature changes slope at one node, not at its neighbours (a plan
        # linear in pieces has a few; a smooth one none)
        d2 = np.abs(np.diff(self.k, 2))
        near = np.maximum(np.concatenate([[0.0], d2[:-1]]), np.concatenate([d2[1:], [0.0]]))
        self.kinks = np.flatnonzero((d2 > 1e-3 * self.kappa_tol[1:-1]) & (d2 > 10 * near)) + 1

    # ---- one segment -------------------------------------------------------------------------
    def _target(self, i, j):
        """The planned curvature the segment from node i must follow at nodes i+1..j: a segment
        that ends at a step ends on the old value (the plan holds it up to the step)."""
        kt = self.k[i + 1:j + 1]
        if j in self.jumps:
            kt = kt.copy()
            kt[-1] = self.k[j - 1]
        return kt

    def _cone(self, i, ka, limit, widen=0.0):
        """Per end node i+1..limit: the slopes (lo, hi) for which the line from ka at node i stays
        within the curvature tolerance at every node up to it (empty once lo > hi)."""
        u = self.s[i + 1:limit + 1] - self.s[i]
        kt = self._target(i, limit)
        tl = self.kappa_tol[i + 1:limit + 1] + widen
        lo = np.maximum.accumulate((kt - tl - ka) / u)
        hi = np.minimum.accumulate((kt + tl - ka) / u)
        # the end within the tables' range; beyond a fine segment's length, a coarse slope
        lo = np.maximum(lo, (-self.kappa_max - ka) / u)
        hi = np.minimum(hi, (self.kappa_max - ka) / u)
        if self.rate_max is not None:        # the slope within the rate limit at every node so far
            rmax = np.minimum.accumulate(self.rate_max[i + 1:limit + 1])
            lo, hi = np.maximum(lo, -rmax), np.minimum(hi, rmax)
        length_q16 = self.q16[i + 1:limit + 1] - self.q16[i]
        coarse = length_q16 > (MAX_SEGMENT_U << FINE_SHIFT)
        smax = np.where(coarse, np.minimum(_SLOPE_MAX[COARSE_SHIFT], COARSE_DKAPPA_MAX / u),
                        _SLOPE_MAX[FINE_SHIFT]) * (1 - 1e-9)
        return u, np.maximum(lo, -smax), np.minimum(hi, smax)

    def _lateral(self, i, j, x, y):
        sl = slice(i, j + 1)
        return (y - self.y[sl]) * self.cos_th[sl] - (x - self.x[sl]) * self.sin_th[sl]

    def _end_error(self, j, x, y, th):
        """(lateral, heading) error of an end pose from the planned path where it is."""
        xt, yt, tt = self._plan_at(j, x, y)
        return (x - xt) * -math.sin(tt) + (y - yt) * math.cos(tt), th - tt

    # ---- the executor's ticks -----------------------------------------------------------------
    def _set_ticks(self, ticks):
        """The tick grid of a previous replay (its boundaries along the schedule): from here on
        a segment is driven as the executor drives it, a tick at a time, each at the curvature
        at its middle (the replay's lead), so a tick straddling a joint is what it is."""
        self.ticks = ticks
        self.ticks_q16 = np.round(ticks * 65536).astype(np.int64)
        self.ds_q16 = np.diff(self.ticks_q16)
        self.mids = (ticks[:-1] + ticks[1:]) / 2
        self.tick_of_node = np.searchsorted(self.mids, self.s, side="left")   # first tick driven from it
        # the planned pose at every tick boundary and middle
        pts = np.concatenate([ticks, self.mids])
        n = np.clip(np.searchsorted(self.s, pts, side="right") - 1, 0, len(self.s) - 2)
        d = pts - self.s[n]
        h = self.s[n + 1] - self.s[n]
        k0 = self.k[n]
        k1 = np.where(np.isin(n + 1, list(self.jumps)), self.k[n], self.k[n + 1])
        kd = k0 + (k1 - k0) * (d / 2) / h                     # mean curvature over [s_n, pts]
        dth = kd * d
        ch = d * np.sinc(dth / (2 * np.pi))
        mid = self.th[n] + dth / 2
        self.tick_plan = (self.x[n] + ch * np.cos(mid), self.y[n] + ch * np.sin(mid), self.th[n] + dth)
        self.tick_kappa = (k0 + (k1 - k0) * d / h)[:len(ticks)]           # at the boundaries

    def _tick_error(self, t, x, y, th):
        """(lateral, heading) error of a pose from the planned path near tick boundary t: the
        heading against the plan's where the pose is along it (the plan's at the boundary turned
        by its curvature over the pose's offset along), not at the boundary's own distance (the
        run drifts along the path by hundredths of a mm over metres, and on a curve the plan's
        heading a drift away is another: closing that would steer the run off the path)."""
        px, py, pt = self.tick_plan
        c, s_ = math.cos(pt[t]), math.sin(pt[t])
        dx, dy = x - px[t], y - py[t]
        along = dx * c + dy * s_
        return dy * c - dx * s_, th - pt[t] - float(self.tick_kappa[t]) * along

    def _start_pose(self, i):
        """The planned pose a fit from node i starts at: the node, or the boundary of the first
        tick driven from it."""
        if self.ticks is None:
            return float(self.x[i]), float(self.y[i]), float(self.th[i])
        t = int(self.tick_of_node[i])
        px, py, pt = self.tick_plan
        return float(px[t]), float(py[t]), float(pt[t])

    def _drive(self, pose, i, j, ka, kb, piece: Piece | None = None):
        """(lateral errors along, (lateral, heading) error at the end, end pose) of the segment
        i..j with curvature ka..kb, from `pose`: at the nodes in continuous curvature, or, with
        a tick grid, tick by tick as the executor drives it (boundaries and middles). With the
        quantised `piece`, each tick at the very value the executor reads: the value at the
        unit its lead falls in (a grid commensurate with the unit reads every unit at the same
        phase, so the staircase does not average out: a few hundred LSB over a long coarse
        segment turn the run by 1e-5 rad, which only the following segments can take back)."""
        length = self.s[j] - self.s[i]
        if self.ticks is None:
            u = self.s[i:j + 1] - self.s[i]
            x, y, th = _arc(pose, ka, kb, length, u)
            end = self._end_error(j, x[-1], y[-1], th[-1])
            return self._lateral(i, j, x, y), end, (float(x[-1]), float(y[-1]), float(th[-1]))
        a, b = int(self.tick_of_node[i]), int(self.tick_of_node[j])
        if b <= a:              # no tick's middle falls in it: it steers nothing
            px, py, pt = self.tick_plan
            lat, dth = self._tick_error(a, *pose)
            return np.array([lat]), (lat, dth), pose
        ds = self.ticks[a + 1:b + 1] - self.ticks[a:b]
        if piece is None:
            k = ka + (kb - ka) * (self.mids[a:b] - self.s[i]) / length
        else:
            # the executor's lead: the tick's start plus half its step, in the segment's units
            at = self.ticks_q16[a:b] + (self.ds_q16[a:b] >> 1) - self.q16[i]
            u = (np.maximum(at, 0) >> piece.shift) & 0xFFFF
            value = piece.kappa0_q32 + (piece.slope >> 16) * u + (((piece.slope & 0xFFFF) * u) >> 16)
            k = value / 2.0**32
        # the executor reads the curvature one segment ahead of the tick's start at most: a
        # tick that starts before the previous segment gets the previous one's end value
        if len(self.done_starts) >= 1:
            c = np.searchsorted(self.done_starts, self.ticks[a:b], side="right") - 1
            early = c < len(self.done_starts) - 1
            if early.any():
                k = np.where(early, np.asarray(self.done_ends)[np.minimum(c + 1, len(self.done_ends) - 1)], k)
        dth = k * ds
        th = pose[2] + np.concatenate([[0.0], np.cumsum(dth)])
        ch = ds * np.sinc(dth / (2 * np.pi))
        x = pose[0] + np.concatenate([[0.0], np.cumsum(ch * np.cos(th[:-1] + dth / 2))])
        y = pose[1] + np.concatenate([[0.0], np.cumsum(ch * np.sin(th[:-1] + dth / 2))])
        hch = ds / 2 * np.sinc(dth / 2 / (2 * np.pi))
        mx = x[:-1] + hch * np.cos(th[:-1] + dth / 4)
        my = y[:-1] + hch * np.sin(th[:-1] + dth / 4)
        px, py, pt = self.tick_plan
        nt = len(self.ticks)
        bx, by, bt = px[a:b + 1], py[a:b + 1], pt[a:b + 1]
        qx, qy, qt = px[nt + a:nt + b], py[nt + a:nt + b], pt[nt + a:nt + b]
        lat_b = (y - by) * np.cos(bt) - (x - bx) * np.sin(bt)
        lat_m = (my - qy) * np.cos(qt) - (mx - qx) * np.sin(qt)
        end = self._tick_error(b, x[-1], y[-1], th[-1])
        return np.concatenate([lat_b, lat_m]), end, (float(x[-1]), float(y[-1]), float(th[-1]))

    def _closing_line(self, pose, i, j, ka0, free, inherited=(0.0, 0.0)):
        """(ka, kb, max lateral error, within the curvature tolerance) of the segment i..j that
        ends on the planned path's heading and lateral position, its start within `free` of
        ka0 (a small step at the joint). The end's errors are linear in (ka, kb) to far below
        the tolerances here: three evaluations give them."""
        u = self.s[i:j + 1] - self.s[i]
        length = u[-1]
        kt = self._target(i, j)
        kb0 = float(kt[-1])
        d = 1e-7
        res = []
        for ka, kb in ((ka0, kb0), (ka0 + d, kb0), (ka0, kb0 + d)):
            lat, (lat_end, th_end), _ = self._drive(pose, i, j, ka, kb)
            res.append((np.array([lat_end, th_end * length]), lat))
        (r0, l0), (ra, la), (rb, lb) = res
        jac = np.column_stack([(ra - r0) / d, (rb - r0) / d])
        try:
            da, db = np.linalg.solve(jac, -r0)
        except np.linalg.LinAlgError:
            da, db = 0.0, 0.0
        if abs(da) > free:
            # the step it would take at the joint is too large: start at the nearest allowed
            # value and close lateral + length * heading with the end alone
            da = math.copysign(free, da)
            g = np.array([1.0, 1.0])          # lateral + (length * heading), per unit of each
            db = -float(g @ (r0 + jac[:, 0] * da)) / float(g @ jac[:, 1]) if g @ jac[:, 1] != 0 else 0.0
        ka, kb = ka0 + da, kb0 + db
        lat = l0 + (la - l0) * (da / d) + (lb - l0) * (db / d)
        left = r0 + jac @ np.array([da, db])     # what it leaves at the end: lateral, length * heading
        line = ka + (kb - ka) * u[1:] / length
        inside = bool(np.all(np.abs(line - kt) <= self.kappa_tol[i + 1:j + 1])) and \
            max(abs(ka), abs(kb)) <= self.kappa_max and self._encodable(i, j, ka, kb)
        if self.rate_max is not None:
            inside = inside and abs(kb - ka) / length <= float(np.min(self.rate_max[i:j + 1]))
        # what is left at the end is taken back by the next segments: only a little of it
        # (or no more than it inherited)
        carry = float(np.min(self.tol_nodes[i:j + 1])) * CARRY_SHARE
        closed = abs(left[0]) <= max(carry, 0.5 * abs(inherited[0])) and \
            abs(left[1]) / length * CARRY_LOOK_MM <= max(carry, 0.5 * abs(inherited[1]) * CARRY_LOOK_MM)
        return ka, kb, float(np.max(np.abs(lat))), inside and closed

    def _encodable(self, i, j, ka, kb):
        if not self.quantise:
            return True
        q = int(self.q16[j] - self.q16[i])
        shift = COARSE_SHIFT if (q >> FINE_SHIFT) > MAX_SEGMENT_U else FINE_SHIFT
        if shift == COARSE_SHIFT and abs(kb - ka) > COARSE_DKAPPA_MAX * (1 - 1e-9):
            return False
        return abs(kb - ka) / (q / 65536) <= _SLOPE_MAX[shift] * (1 - 1e-9)

    def _segment(self, pose, i, ka, limit, free):
        """(j, ka, kb) of the longest segment from node i (at pose, curvature ka up to a step of
        `free`) that closes the pose within both tolerances, at most to `limit`."""
        # no line from within `free` of ka stays in the band beyond the end of the cone of the
        # band widened by `free`
        u, lo, hi = self._cone(i, ka, limit, widen=free)
        ok = lo <= hi
        m = len(ok) if ok.all() else int(np.argmin(ok))
        if m == 0:          # no slope reaches node i+1 in tolerance (ka off the band): straight to it
            return i + 1, ka, float(self._target(i, i + 1)[0])
        if self.ticks is None:
            lat0, th0 = self._end_error(i, *pose)
        else:
            lat0, th0 = self._tick_error(int(self.tick_of_node[i]), *pose)
        bound = max(float(np.min(self.tol_nodes[i:i + m + 1])), abs(lat0) * (1 + 1e-9))
        tried = {}

        def attempt(j):
            if j not in tried:
                a, b, err, inside = self._closing_line(pose, i, j, ka, free, (lat0, th0))
                tried[j] = (a, b, err, inside and err <= bound)
            return tried[j][3]

        j = i + m
        # a segment that could run past a kink of the plan ends on it: the next one then starts
        # on the plan's own line (a plan linear in pieces is fitted piece by piece)
        kinks = self.kinks[(self.kinks > i) & (self.kinks < j)]
        if len(kinks) and attempt(int(kinks[-1])):
            return int(kinks[-1]), tried[int(kinks[-1])][0], tried[int(kinks[-1])][1]
        if attempt(j):
            return j, tried[j][0], tried[j][1]
        good, bad = i, j
        while bad - good > 1:
            mid = (good + bad) // 2
            if attempt(mid):
                good = mid
            else:
                bad = mid
        if good > i:
            return good, tried[good][0], tried[good][1]
        # no length closes the pose within both tolerances (an error inherited beyond what one
        # segment takes back): the line that comes closest to closing it within the curvature
        # tolerance, from the start value nearest the plan's the joint's step allows (so the
        # line can run on), the longest that keeps the pose; what is left the next segments
        # take back (the schedule's replay check tightens the tolerances where that fails)
        ka = ka + max(-free, min(free, float(self.k[i]) - ka))
        u0, lo0, hi0 = self._cone(i, ka, limit)
        ok0 = lo0 <= hi0
        m0 = max(1, len(ok0) if ok0.all() else int(np.argmin(ok0)))
        best = None
        for jj in sorted({i + max(1, m0 >> k) for k in range(12)}, reverse=True):
            a, b, err = self._clipped_line(pose, i, jj, ka, float(lo0[jj - i - 1]), float(hi0[jj - i - 1]))
            if err <= bound:
                return jj, a, b
            if best is None or err < best[3]:
                best = (jj, a, b, err)
        self.over_tolerance.append((i, best[3]))
        return best[:3]

    def _clipped_line(self, pose, i, j, ka, lo, hi):
        """(ka, kb, max lateral error) of the line from ka to node j whose slope in [lo, hi]
        comes closest to closing lateral + max(length, CARRY_LOOK_MM) * heading at the end."""
        u = self.s[i:j + 1] - self.s[i]
        length = u[-1]
        res = []
        for sigma in (lo, hi):
            lat, (lat_end, th_end), _ = self._drive(pose, i, j, ka, ka + sigma * length)
            res.append((lat_end + max(length, CARRY_LOOK_MM) * th_end, lat))
        (f0, l0), (f1, l1) = res
        t = 0.5 if f0 == f1 else min(1.0, max(0.0, f0 / (f0 - f1)))
        sigma = lo + t * (hi - lo)
        return ka, ka + sigma * length, float(np.max(np.abs(l0 + t * (l1 - l0))))

    # ---- quantisation --------------------------------------------------------------------------
    def _quantise(self, i, j, ka, kb, trim_q16: int = 0) -> Piece:
        q = int(self.q16[j] - self.q16[i]) - trim_q16
        coarse = (q >> FINE_SHIFT) > MAX_SEGMENT_U
        shift = COARSE_SHIFT if coarse else FINE_SHIFT
        length_u = q >> shift
        slope = int(round((kb - ka) * 2**32 / length_u * 65536))
        slope = max(-(1 << 31), min((1 << 31) - 1, slope))
        # the executor evaluates kappa at u = floor(position in units): store the line's value
        # half a unit on, so that staircase is centred on the line instead of lagging it
        k0 = int(round(ka * 2**32 + slope / 131072))
        return Piece(i, j, length_u, coarse, k0, slope)

    def _plan_at(self, j, x, y):
        """The planned pose nearest (x, y) around node j: node j's osculating arc moved along
        by the projection's offset (a few micrometres; the curvature's change over that is
        negligible)."""
        k = self.k[j - 1 if j in self.jumps else j]
        c, s = math.cos(self.th[j]), math.sin(self.th[j])
        dx, dy = x - self.x[j], y - self.y[j]
        d = (dx * c + dy * s) / max(1.0 - k * (-dx * s + dy * c), 0.5)
        turn = k * d
        chord = d if turn == 0.0 else 2.0 * math.sin(turn / 2) / k
        mid = self.th[j] + turn / 2
        return self.x[j] + chord * math.cos(mid), self.y[j] + chord * math.sin(mid), self.th[j] + turn

    # ---- the whole plan -----------------------------------------------------------------------
    def run(self, start: int = 0, pose=None, kappa_start: float | None = None) -> list:
        """Pieces (quantised) or, without quantisation, lines (i, j, ka, kb) in float."""
        n = len(self.s)
        max_q16 = MAX_SEGMENT_U << COARSE_SHIFT
        if pose is None:
            pose = self._start_pose(start)
        pieces = []
        i = start
        first = kappa_start is None
        ka = self.k[i] if first else kappa_start
        while i < n - 1:
            nb = int(self.breaks[np.searchsorted(self.breaks, i, side="right")]) \
                if len(self.breaks) and self.breaks[-1] > i else n - 1
            limit = min(nb, n - 1, int(np.searchsorted(self.q16, self.q16[i] + max_q16, side="right")) - 1)
            # a step at the joint: a share of the tolerance, more when the previous segment
            # ended off the plan (so the next can start back on it)
            free = self.kappa_tol[i] if first else \
                self.kappa_tol[i] * self.joint_step_share + (abs(ka - self.k[i]) if self.joint_step_share else 0.0)
            j, ka, kb = self._segment(pose, i, ka, limit, free)
            if self.quantise:
                seg = self._quantise(i, j, ka, kb)
                ka, kb = seg.kappa_start, seg.kappa_end
                pieces.append(seg)
            else:
                pieces.append((i, j, ka, kb))
            u = self.s[i:j + 1] - self.s[i]
            x, y, th = _arc(pose, ka, kb, u[-1], u)
            _, end_error, tick_pose = self._drive(pose, i, j, ka, kb, pieces[-1] if self.quantise else None)
            self.done_starts.append(float(self.s[i]))
            self.done_ends.append(kb)
            if self.quantise and j == n - 1:
                # the run stops at the schedule's end: there, where the planned path ends (the
                # lateral offsets on a curve leave a little along the path)
                if self.ticks is None:
                    c, s_ = math.cos(self.th[j]), math.sin(self.th[j])
                    along = (x[-1] - self.x[j]) * c + (y[-1] - self.y[j]) * s_
                else:
                    # driven tick by tick, the segment ended at the tick boundary b (where the
                    # previous run ended, maybe a little past the plan's end): how far the pose
                    # there is ahead of the plan at the same distance is what the end is moved
                    # back by (not the ticks' own overrun: that is the previous fit's, and adding
                    # it fed each refit on its predecessor's)
                    px, py, pt = self.tick_plan
                    e = int(self.tick_of_node[j])
                    along = (tick_pose[0] - px[e]) * math.cos(pt[e]) + (tick_pose[1] - py[e]) * math.sin(pt[e])
                seg = self._quantise(i, j, ka, kb, int(round(along * 65536)))
                pieces[-1] = seg
            if self.quantise:
                pieces[-1] = replace(pieces[-1], end_error=(float(end_error[0]), float(end_error[1])))
            pose = tick_pose
            # the next one continues this one's end (no step at the joint), or starts on the
            # new value after a step of the plan
            first = j in self.jumps
            ka = self.k[j] if first else kb
            i = j
        return pieces


def fit(plan: Plan, tol_mm: float, kappa_tol, breaks, jumps, kappa_max_per_mm: float,
        start: int = 0, pose=None, kappa_start: float | None = None, ticks_mm=None,
        before: list[Piece] = ()) -> list[Piece]:
    """The pieces of the plan from node `start` (default: the whole plan, from its first pose):
    position tolerance tol_mm and curvature tolerance kappa_tol (each a number or one per node), no end curvature beyond
    kappa_max_per_mm, breaking at the plan nodes `breaks` and holding the curvature steps at
    `jumps`. `pose` and `kappa_start` continue a fit from a piece that ends at `start`;
    `ticks_mm`, a previous replay's tick boundaries, drives each segment tick by tick as the
    executor will (then the last piece keeps its length: the run's end is the ticks');
    `before`, the pieces a continued fit follows (the executor's look-ahead reads into them)."""
    f = _Fitter(plan, tol_mm, kappa_tol, breaks, jumps, kappa_max_per_mm, ticks_mm=ticks_mm)
    f.done_starts = [float(plan.s_mm[p.i]) for p in before]
    f.done_ends = [p.kappa_end for p in before]
    return f.run(start, pose, kappa_start)


def n_min(plan: Plan, kappa_tol, breaks, samples: int = 33) -> int:
    """A lower bound on the segments of any fit of the plan within the curvature tolerance:
    the fewest lines, each within kappa_tol of the planned curvature at every node it covers,
    joined at nodes, breaking at `breaks` (the curvature steps, the start of the slow end).
    Greedy farthest reach is optimal for such a cover (a line that fits also fits any part of
    its nodes); each line's reach is the best over `samples` start values across the band (so
    the count is exact up to that sampling). For a smooth curvature a line spans about
    sqrt(16 kappa_tol / |kappa''|), so this is about integral sqrt(|kappa''| / (16 kappa_tol)) ds
    (interpolating lines, which fit through the planned values at the joints, span
    sqrt(8 kappa_tol / |kappa''|): 1.41 times as many) plus one per break."""
    s, k = plan.s_mm, plan.kappa_per_mm
    tol = np.broadcast_to(np.asarray(kappa_tol, dtype=float), s.shape)
    jumps = set(int(b) for b in plan.jumps)
    stops = sorted(set(int(b) for b in breaks) | {len(s) - 1})
    spread = np.linspace(-1.0, 1.0, samples)
    count, i, window = 0, 0, N_MIN_WINDOW
    for stop in stops:
        while i < stop:
            best = _reach(s, k, tol, i, stop, stop in jumps, spread, window)
            window = max(N_MIN_WINDOW, 2 * best)
            i += best
            count += 1
    return count


# n_min's first look ahead (nodes); a line that reaches past it looks twice as far, and so on
N_MIN_WINDOW = 256
N_MIN_CELLS = 1 << 18      # at most this many (start value, node) pairs in one array


def _reach(s, k, tol, i: int, stop: int, jump_at_stop: bool, spread, window: int) -> int:
    """How many nodes after node i (up to `stop`) the best of the lines starting at k[i] +
    tol[i] * spread stays within the band: all start values at once, over a window of nodes
    that doubles until a line fails inside it (a running max/min over a prefix is the prefix
    of the running max/min, so the count is that of the whole stretch)."""
    starts = k[i] + tol[i] * spread
    while True:
        end = min(stop, i + window)
        u = s[i + 1:end + 1] - s[i]
        kt = k[i + 1:end + 1]
        if jump_at_stop and end == stop:
            kt = kt.copy()
            kt[-1] = k[stop - 1]
        tl = tol[i + 1:end + 1]
        lo_k, hi_k = kt - tl, kt + tl
        best = 1
        rows = max(1, N_MIN_CELLS // len(u))       # start values at a time: bounded memory
        for r in range(0, len(starts), rows):
            a = starts[r:r + rows, None]
            ok = np.maximum.accumulate((lo_k - a) / u, axis=1) <= np.minimum.accumulate((hi_k - a) / u, axis=1)
            # per start value: the nodes before its first miss (all of them when it has none)
            reach = np.where(ok.all(axis=1), len(u), np.argmin(ok, axis=1))
            best = max(best, int(reach.max()))
            if best == len(u):
                break
        if best < len(u) or end == stop:
            return best
        window *= 2


def tick_errors(plan: Plan, ticks_mm, x_mm, y_mm, heading_rad) -> tuple[np.ndarray, np.ndarray]:
    """(lateral mm, heading rad) of poses at tick boundaries `ticks_mm` off the plan, as the
    fit measures them (the heading against the plan's where the pose is along it)."""
    f = _Fitter(plan, 1.0, 1.0, [], plan.jumps, 1.0, ticks_mm=ticks_mm)
    px, py, pt = (a[:len(f.ticks)] for a in f.tick_plan)
    c, s_ = np.cos(pt), np.sin(pt)
    dx, dy = np.asarray(x_mm) - px, np.asarray(y_mm) - py
    return dy * c - dx * s_, np.asarray(heading_rad) - pt - f.tick_kappa * (dx * c + dy * s_)


def start_tick(plan: Plan, ticks_mm, node: int) -> int:
    """The tick boundary a fit continued from `node` starts at (the first tick driven from it)."""
    ticks = np.asarray(ticks_mm, dtype=float)
    return int(np.searchsorted((ticks[:-1] + ticks[1:]) / 2, plan.s_mm[node], side="left"))
