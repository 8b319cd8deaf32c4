"""The fit: a planned curvature profile -> segments whose curvature is linear in s.

Greedy: each segment as long as its pose stays within the position tolerance of the planned
path and its curvature within the curvature tolerance (half a servo PWM tick), its two end
values chosen so it ends on the planned path's heading and lateral position (so errors never
accumulate). docs/schedule.md, "Fit". Returns quantised pieces (length, unit, kappa0, slope);
the schedule (omnigen.schedule) gives them their speed and flags.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .planner import Plan
from .sched import COARSE_SHIFT, FINE_SHIFT, MAX_SEGMENT_U

JOINT_STEP_PER_MM = 2.0**-26        # curvature step at a joint small enough to ignore (64 LSB)


@dataclass(frozen=True)
class Piece:
    """One fitted segment: nodes i..j of the plan, quantised as a schedule segment stores it."""
    i: int
    j: int
    length_u: int
    coarse: bool
    kappa0_q32: int
    slope: int

    @property
    def shift(self) -> int:
        return COARSE_SHIFT if self.coarse else FINE_SHIFT

    @property
    def length_mm(self) -> float:
        return (self.length_u << self.shift) / 65536


@dataclass
class _Fit:
    segments: list
    nodes: list             # plan node index of each segment boundary (len = segments + 1)


def _chord(step, dth):
    """Chord of an arc of length `step` turning by dth: step * sin(dth/2)/(dth/2)."""
    half = dth * 0.5
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(half == 0.0, step, step * np.sin(half) / half)


def _arc(pose, ka, kb, length, u):
    """Poses at u (from 0) along a segment with curvature linear from ka to kb over length."""
    du = u[1:] - u[:-1]
    um = (u[:-1] + u[1:]) * 0.5
    dth = (ka + (kb - ka) * um / length) * du       # exact heading change for linear curvature
    th = np.empty(len(u))
    th[0] = pose[2]
    np.cumsum(dth, out=th[1:])
    th[1:] += pose[2]
    mid = th[:-1] + dth * 0.5
    chord = _chord(du, dth)
    cx, cy = chord * np.cos(mid), chord * np.sin(mid)
    x = np.empty(len(u))
    y = np.empty(len(u))
    x[0], y[0] = pose[0], pose[1]
    np.cumsum(cx, out=x[1:])
    np.cumsum(cy, out=y[1:])
    x[1:] += pose[0]
    y[1:] += pose[1]
    return x, y, th, cx, cy, um


def _ls_line(u, k, length):
    """End values (at 0 and length) of the least-squares line through (u, k), trapezoid
    weights (the integral over the segment)."""
    if len(u) == 2:
        return float(k[0]), float(k[1])
    w = np.empty(len(u))
    du = np.diff(u)
    w[0], w[-1] = du[0] / 2, du[-1] / 2
    w[1:-1] = (du[:-1] + du[1:]) / 2
    f = u / length
    s0, s1, s2 = w.sum(), w @ f, w @ (f * f)
    b0, b1 = w @ k, w @ (k * f)
    det = s0 * s2 - s1 * s1
    c0 = (s2 * b0 - s1 * b1) / det           # k ~ c0 + c1 * f
    c1 = (s0 * b1 - s1 * b0) / det
    return float(c0), float(c0 + c1)


class _Fitter:
    """Greedy: each segment as long as its pose stays within tol of the planned path (and its
    curvature within half a servo PWM tick of the planned one), with its two end curvatures
    chosen so the segment ends on the planned path's heading and lateral position (so errors
    never accumulate from segment to segment)."""

    def __init__(self, plan: Plan, tol_mm: float, kappa_tol, breaks, jumps, kappa_max_per_mm: float):
        self.plan = plan
        self.s, self.k = plan.s_mm, plan.kappa_per_mm
        self.x, self.y, self.th = plan.x_mm, plan.y_mm, plan.heading_rad
        self.cos_th, self.sin_th = np.cos(self.th), np.sin(self.th)
        self.tol, self.kappa_tol = tol_mm, kappa_tol
        self.kappa_max = kappa_max_per_mm      # no end beyond the tables' range (the firmware refuses it)
        # what a segment may leave unclosed at its end: the next ones take it back
        self.carry = min(tol_mm / 16, 0.005)
        self.carry_rad = self.carry / 200.0
        self.q16 = np.round(self.s * 65536).astype(np.int64)   # exact: the grid is 1/16 mm
        self.breaks = np.asarray(sorted(set(breaks)), dtype=np.int64)
        self.jumps = set(jumps)
        self.prev_end = None        # the committed previous segment's end curvature (float)
        self.continued = False      # whether the last accepted solve continued it

    def _check(self, pose, i, j, length, u, ka, kb):
        """(within tolerances, lateral error at the end, heading error at the end); the
        curvature first (cheap), then the pose."""
        sl = slice(i, j + 1)
        kerr = np.abs(ka + (kb - ka) * u / length - self.k[sl])
        if j in self.jumps:
            kerr[-1] = 0.0          # node j carries the curvature after the jump
        if np.any(kerr > self.kappa_tol[sl]):
            return False, math.inf, math.inf
        x, y, th, *_ = _arc(pose, ka, kb, length, u)
        lat = (y - self.y[sl]) * self.cos_th[sl] - (x - self.x[sl]) * self.sin_th[sl]
        xt, yt, tt = self._plan_at(j, x[-1], y[-1])
        lat_end = float((x[-1] - xt) * -math.sin(tt) + (y[-1] - yt) * math.cos(tt))
        th_end = float(th[-1] - tt)
        # an error inherited beyond the tolerance may remain while it is taken back
        ok = np.max(np.abs(lat)) <= max(self.tol, abs(float(lat[0])) * (1 + 1e-9))
        return bool(ok), lat_end, th_end

    def _solve(self, pose, i, j):
        """(ka, kb, ok) for the segment from node i (at `pose`) to node j.

        The least-squares line through the planned curvature leaves the curvature error
        orthogonal to 1 and u, which (to first order) means no heading and no lateral error
        at the segment's end: the fit closes by itself. Newton on the two end conditions
        (heading, lateral offset) removes what is left, including errors inherited from the
        previous segment. When that correction would cost more than the curvature tolerance
        (a short segment after an inherited error), take part of it, as long as what is handed
        on stays within `carry`.
        """
        length = (self.q16[j] - self.q16[i]) / 65536
        u = self.s[i:j + 1] - self.s[i]
        k = self.k[i:j + 1]
        if j in self.jumps:
            k = k.copy()
            k[-1] = 2 * k[-2] - k[-3] if len(k) >= 3 else k[-2]   # the curvature before the jump
        ka_ls, kb_ls = _ls_line(u, k, length)
        ka, kb = ka_ls, kb_ls
        # Newton on a sub-grid of at most ~128 steps (the curvature is linear: the heading is
        # exact on any grid, the positions to well below a nanometre here)
        stride = max(1, (len(u) - 1) // 128)
        uc = u[::stride] if (len(u) - 1) % stride == 0 else np.append(u[::stride], u[-1])
        converged = False
        for _ in range(6):
            x, y, th, cx, cy, um = _arc(pose, ka, kb, length, uc)
            # close onto the planned path where the end actually is, not onto node j: a lateral
            # excursion on a curve shifts the along-track position (d along/ds = kappa *
            # lateral), and node j's heading would leave that shift as a heading error
            xt, yt, tt = self._plan_at(j, x[-1], y[-1])
            c, s = math.cos(tt), math.sin(tt)
            r1 = th[-1] - tt
            r2 = -(x[-1] - xt) * s + (y[-1] - yt) * c
            if abs(r1) < 1e-12 and abs(r2) < 1e-9:
                converged = True
                break
            wb = um * um / (2 * length)
            wa = um - wb
            perp = cy * s + cx * c            # d(end)/d(heading at um), on the normal...
            tang = -cy * c + cx * s           # ...and on the tangent (moves the target heading)
            kt = self.k[j - 1 if j in self.jumps else j]
            half = length / 2
            j11, j12 = half - kt * float(tang @ wa), half - kt * float(tang @ wb)
            j21, j22 = float(perp @ wa), float(perp @ wb)
            det = j11 * j22 - j12 * j21
            if det == 0:
                break
            ka -= (j22 * r1 - j12 * r2) / det
            kb -= (-j21 * r1 + j11 * r2) / det
        # Candidates, best first: continuing the previous segment's end curvature with the end
        # chosen to close the heading (no curvature step at the joint, which a tick straddling
        # it would sample on the wrong side); the plain line when what it leaves is
        # negligible (a constant curvature stays exactly itself); the full correction; part of it.
        cands = []
        joint = self.prev_end is not None and i not in self.jumps
        if joint and abs(ka_ls - self.prev_end) > JOINT_STEP_PER_MM:
            x, y, th, *_ = _arc(pose, self.prev_end, kb_ls, length, uc)
            tt = self._plan_at(j, x[-1], y[-1])[2]
            kc = 2 * (tt - pose[2]) / length - self.prev_end
            cands.append(((self.prev_end, kc), 1.0))
        cands.append(((ka_ls, kb_ls), 0.1))
        if converged:
            cands.append(((ka, kb), None))
        for alpha in (0.5, 0.25, 0.0):
            cands.append(((ka_ls + alpha * (ka - ka_ls), kb_ls + alpha * (kb - kb_ls)), 1.0))
        for cand, carry in cands:
            if self._encoding(i, j, *cand) is None or max(abs(cand[0]), abs(cand[1])) > self.kappa_max:
                continue
            ok, lat_end, th_end = self._check(pose, i, j, length, u, *cand)
            if ok and (carry is None or (abs(lat_end) <= carry * self.carry
                                         and abs(th_end) <= carry * self.carry_rad)):
                self.continued = not joint or abs(cand[0] - self.prev_end) <= JOINT_STEP_PER_MM
                return cand[0], cand[1], True
        return ka_ls, kb_ls, False

    def _plan_at(self, j, x, y):
        """The planned pose nearest (x, y) around node j: node j's osculating arc moved along
        by the projection's offset (a few mm at most; the curvature's change over that is
        negligible)."""
        k = self.k[j - 1 if j in self.jumps else j]
        c, s = math.cos(self.th[j]), math.sin(self.th[j])
        dx, dy = x - self.x[j], y - self.y[j]
        d = (dx * c + dy * s) / max(1.0 - k * (-dx * s + dy * c), 0.5)
        turn = k * d
        chord = d if turn == 0.0 else 2.0 * math.sin(turn / 2) / k
        mid = self.th[j] + turn / 2
        return self.x[j] + chord * math.cos(mid), self.y[j] + chord * math.sin(mid), self.th[j] + turn

    def _encoding(self, i, j, ka, kb):
        """(coarse, length_u, slope) holding this segment: fine when it fits (finer curvature
        steps), else coarse; None when neither holds its length and slope."""
        q = int(self.q16[j] - self.q16[i])
        for coarse, shift in ((False, FINE_SHIFT), (True, COARSE_SHIFT)):
            length_u = q >> shift
            if length_u > MAX_SEGMENT_U:
                continue
            slope = int(round((kb - ka) * 2**32 / length_u * 65536))
            if -(1 << 31) <= slope < (1 << 31):
                return coarse, length_u, slope
        return None

    def _quantise(self, i, j, ka, kb) -> Piece:
        enc = self._encoding(i, j, ka, kb)
        if enc is None:     # the one-node fallback with a slope beyond the format: clip it
            length_u = int(self.q16[j] - self.q16[i]) >> FINE_SHIFT
            slope = int(round((kb - ka) * 2**32 / length_u * 65536))
            enc = False, length_u, max(-(1 << 31), min((1 << 31) - 1, slope))
        coarse, length_u, slope = enc
        # the executor evaluates kappa at u = floor(position in units): store the line's value
        # half a unit on, so that staircase is centred on the line instead of lagging it
        k0 = int(round(ka * 2**32 + slope / 131072))
        return Piece(i, j, length_u, coarse, k0, slope)

    def _commit(self, pose, i, j, seg: Piece):
        ka = (seg.kappa0_q32 - seg.slope / 131072) / 2**32
        kb = ka + seg.slope * seg.length_u / 65536 / 2**32
        x, y, th, *_ = _arc(pose, ka, kb, seg.length_mm, self.s[i:j + 1] - self.s[i])
        return (float(x[-1]), float(y[-1]), float(th[-1]))

    def _longest(self, pose, i, limit, guess):
        """(j, (ka, kb)) for the longest segment from node i that fits, ending at or before
        `limit`; (i + 1, None) when none does. Gallops up from the previous segment's length,
        then bisects. When that first try fails, the fitting lengths may lie below it (more
        curvature change than one line holds) or above it (an inherited error needs room to be
        taken back): scan 1, 2, 4, ... nodes and bisect above the longest that fits."""
        tried = {}

        def fits(j):
            if j not in tried:
                ka, kb, ok = self._solve(pose, i, j)
                tried[j] = (ka, kb) if ok else None
            return tried[j] is not None

        ok_j, bad_j = None, None
        j = min(limit, i + guess)
        if fits(j):
            ok_j = j
            while ok_j < limit:
                j = min(limit, i + 2 * (ok_j - i))
                if not fits(j):
                    bad_j = j
                    break
                ok_j = j
        else:
            ends, n = [], 1
            while i + n < limit:
                ends.append(i + n)
                n *= 2
            ends.append(limit)
            good = [e for e in ends if fits(e)]
            if not good:
                return i + 1, None
            ok_j = max(good)
            above = [e for e in tried if e > ok_j and tried[e] is None]
            bad_j = min(above) if above else None
        while bad_j is not None and bad_j - ok_j > 1:
            j = (ok_j + bad_j) // 2
            if fits(j):
                ok_j = j
            else:
                bad_j = j
        # a curvature step at the joint costs more (ticks straddling it) than a slightly
        # shorter segment that continues the previous one: take that when there is one
        self._solve(pose, i, ok_j)
        if not self.continued and self.prev_end is not None:
            for frac in (0.9, 0.75, 0.6):
                j = i + max(1, int((ok_j - i) * frac))
                ka, kb, ok = self._solve(pose, i, j)
                if ok and self.continued:
                    return j, (ka, kb)
                if j == i + 1:
                    break
        return ok_j, tried[ok_j]

    def run(self) -> _Fit:
        n = len(self.s)
        max_q16 = MAX_SEGMENT_U << COARSE_SHIFT
        pose = self.plan.x_mm[0], self.plan.y_mm[0], self.plan.heading_rad[0]
        segments, nodes = [], [0]
        i, guess = 0, 16
        while i < n - 1:
            nb = int(self.breaks[np.searchsorted(self.breaks, i, side="right")]) \
                if len(self.breaks) and self.breaks[-1] > i else n - 1
            limit = min(nb, n - 1, int(np.searchsorted(self.q16, self.q16[i] + max_q16, side="right")) - 1)
            lo, best = self._longest(pose, i, limit, guess)
            if best is None:
                # not even one node step fits (an undetected curvature step, or an unreachable
                # slope): take the planned curvature over one node step
                lo = i + 1
                best = (self.k[i], self.k[i] if lo in self.jumps else self.k[lo])
            seg = self._quantise(i, lo, *best)
            pose = self._commit(pose, i, lo, seg)
            self.prev_end = (seg.kappa0_q32 - seg.slope / 131072 + seg.slope * seg.length_u / 65536) / 2**32
            segments.append(seg)
            nodes.append(lo)
            guess = max(1, lo - i)
            i = lo
        return _Fit(segments, nodes)




def fit(plan: Plan, tol_mm: float, kappa_tol, breaks, jumps, kappa_max_per_mm: float) -> list[Piece]:
    """The pieces of the plan: position tolerance tol_mm, curvature tolerance kappa_tol (per
    node), no end curvature beyond kappa_max_per_mm, breaking at the plan nodes `breaks` and
    holding the curvature steps at `jumps`."""
    return _Fitter(plan, tol_mm, kappa_tol, breaks, jumps, kappa_max_per_mm).run().segments
