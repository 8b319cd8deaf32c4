"""Schedules: a planned curvature profile -> fixed-point segments the firmware steps through.

Pipeline (`schedule_for`): path -> planner (omnigen.planner) -> speed profile -> piecewise-
linear kappa(s) fit with a tolerance on the resulting position error -> fixed-point segments ->
the `schedule.bin` image (header, segments, CRC-16) -> replay through `Cursor`, the bit-exact
twin of firmware/core/sched.c, integrating the pose tick by tick -> deviation from the planned
path. Encoding and ranges: docs/schedule.md; shared units: docs/fixedpoint.md.

Segment i covers length_u units from where segment i-1 ended; its unit is 1/256 mm (fine:
<= 256 mm, steep curvature slopes) or 1/16 mm (coarse: <= 4096 mm), bit 15 of its speed
field. At u units into it, with u = (s_q16 - start_q16) >> 8 (fine) or >> 12 (coarse):

    kappa_q32(u) = kappa0_q32 + floor(slope * u / 2^16)        (1/mm * 2^32)
    step_q16     = (speed & 0x7FFF) << 4                         (mm per 50 Hz tick * 2^16)

The firmware computes floor(slope*u/2^16) as hi*u + ((lo*u) >> 16) with slope = hi*2^16 + lo:
two 16x16->32 multiplies, no division, the segment's fields cached when it is entered.
"""
from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass, field

import numpy as np

from . import kinematics
from .errors import ParamError, UserError
from .paths import Path, distance_to_polyline, integrate_arcs
from .planner import PLANNERS, Plan, plan as make_plan

TICK_HZ = 50                        # docs/fixedpoint.md: the control tick rides on the 50 Hz frame
FORMAT_VERSION = 1
MAGIC = b"OS"                       # omnigen schedule
HEADER = struct.Struct("<2sBBHHI")  # magic, version, segment bytes, count, image bytes, length_q16
SEGMENT = struct.Struct("<HiiH")    # length_u, kappa0_q32, slope, step_q12
CRC_BYTES = 2
FINE_SHIFT = 8                      # u = (s_q16 - start) >> 8: 1/256 mm
COARSE_SHIFT = 12                   # u = (s_q16 - start) >> 12: 1/16 mm
COARSE_FLAG = 0x8000                # bit 15 of a segment's speed field
MAX_SEGMENT_U = 0xFFFF              # 255.996 mm fine, 4095.94 mm coarse
KAPPA_LIMIT_Q32 = 1 << 30           # |kappa| <= 0.25 /mm (R >= 4 mm): int32 sums never overflow
STEP_Q12_MAX = 0x7FFF               # 8 mm per tick = 400 mm/s
GRID_MM = 2.0 ** (COARSE_SHIFT - 16)    # plan nodes (segment boundaries) sit on a 1/16 mm grid
MAX_IMAGE_BYTES = 0xFFFF
MAX_LENGTH_Q16 = 0xFFFFFFFF

STATUS_OK, STATUS_VERSION, STATUS_SIZE, STATUS_CRC = range(4)   # sched_status_t
STATUS_NAMES = ("SCHED_OK", "SCHED_ERR_VERSION", "SCHED_ERR_SIZE", "SCHED_ERR_CRC")

DEFAULT_TOLERANCE_MM = 0.05         # replay: distance from the planned path
JOINT_STEP_PER_MM = 2.0**-26       # curvature step at a joint small enough to ignore (64 LSB)
MIN_TOLERANCE_MM = 0.05             # the per-tick sampling alone reaches ~0.03 mm (docs/schedule.md)
FIT_SHARE = 0.5                     # of it for the segments' shape; the rest for per-tick sampling
RAMP_LEVEL_TICKS = 5                # speed ramps: one level per 0.1 s, a step of <= accel * 0.1 s


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no xorout)."""
    return binascii.crc_hqx(bytes(data), 0xFFFF)


def speed_to_step_q12(speed_mm_s: float) -> int:
    return int(round(speed_mm_s / TICK_HZ * 4096))


def step_q16_to_speed(step_q16: int) -> float:
    return step_q16 / 65536 * TICK_HZ


# ---- segments and the image ----------------------------------------------------------------------
@dataclass(frozen=True)
class Segment:
    length_u: int           # 1 .. 65535 units (1/256 mm fine, 1/16 mm coarse)
    kappa0_q32: int         # curvature at the segment's start
    slope: int              # curvature increment per unit, * 2^16 (int32)
    step_q12: int           # speed, mm per tick * 2^12 (1 .. 32767)
    coarse: bool = False

    @property
    def shift(self) -> int:
        return COARSE_SHIFT if self.coarse else FINE_SHIFT

    @property
    def length_q16(self) -> int:
        return self.length_u << self.shift

    @property
    def length_mm(self) -> float:
        return self.length_q16 / 65536

    @property
    def speed_field(self) -> int:
        return self.step_q12 | (COARSE_FLAG if self.coarse else 0)

    def kappa_q32_at(self, u: int) -> int:
        """The firmware's arithmetic: kappa0 + hi*u + ((lo*u) >> 16)."""
        hi, lo = self.slope >> 16, self.slope & 0xFFFF
        return self.kappa0_q32 + hi * u + ((lo * u) >> 16)


class FormatRangeError(ValueError):
    """A schedule that the segment format cannot hold."""


def encode(segments) -> bytes:
    """The schedule image: header, segments, CRC-16 over everything before it (little-endian)."""
    segments = list(segments)
    if not segments:
        raise FormatRangeError("no segments")
    size = HEADER.size + SEGMENT.size * len(segments) + CRC_BYTES
    if size > MAX_IMAGE_BYTES:
        raise FormatRangeError(f"{len(segments)} segments make a {size}-byte image "
                               f"(the format holds <= {MAX_IMAGE_BYTES} bytes)")
    length_q16 = sum(seg.length_q16 for seg in segments)
    if length_q16 > MAX_LENGTH_Q16:
        raise FormatRangeError(f"length {length_q16 / 65536:.0f} mm exceeds the position format's "
                               f"{MAX_LENGTH_Q16 / 65536:.0f} mm")
    body = bytearray(HEADER.pack(MAGIC, FORMAT_VERSION, SEGMENT.size, len(segments), size, length_q16))
    for seg in segments:
        if not 1 <= seg.length_u <= MAX_SEGMENT_U:
            raise FormatRangeError(f"segment length {seg.length_u} units out of 1..{MAX_SEGMENT_U}")
        if not 1 <= seg.step_q12 <= STEP_Q12_MAX:
            raise FormatRangeError(f"speed {seg.step_q12 / 4096 * TICK_HZ:.1f} mm/s out of the format's "
                                   f"{1 / 4096 * TICK_HZ:.4f}..{STEP_Q12_MAX / 4096 * TICK_HZ:.1f} mm/s")
        if not -(1 << 31) <= seg.slope < (1 << 31):
            raise FormatRangeError(f"curvature slope {seg.slope} does not fit int32")
        for k in (seg.kappa0_q32, seg.kappa_q32_at(seg.length_u)):
            if abs(k) > KAPPA_LIMIT_Q32:
                raise FormatRangeError(f"curvature {k / 2**32:.4g} /mm beyond the format's "
                                       f"±{KAPPA_LIMIT_Q32 / 2**32:g} /mm")
        body += SEGMENT.pack(seg.length_u, seg.kappa0_q32, seg.slope, seg.speed_field)
    body += struct.pack("<H", crc16(body))
    assert len(body) == size
    return bytes(body)


def check_image(image: bytes) -> int:
    """sched_open's validation, in the same order: the sched_status_t it returns."""
    size = len(image)
    if size < HEADER.size + CRC_BYTES:
        return STATUS_SIZE
    magic, version, seg_bytes, count, stated, _ = HEADER.unpack_from(image, 0)
    if magic != MAGIC or version != FORMAT_VERSION or seg_bytes != SEGMENT.size:
        return STATUS_VERSION
    if stated != size or count == 0 or HEADER.size + count * SEGMENT.size + CRC_BYTES != size:
        return STATUS_SIZE
    if crc16(image[:-CRC_BYTES]) != struct.unpack_from("<H", image, size - CRC_BYTES)[0]:
        return STATUS_CRC
    return STATUS_OK


def decode(image: bytes) -> list[Segment]:
    status = check_image(image)
    if status != STATUS_OK:
        raise ValueError(f"not a valid schedule image: {STATUS_NAMES[status]}")
    count = HEADER.unpack_from(image, 0)[3]
    out = []
    for i in range(count):
        length_u, k0, slope, speed = SEGMENT.unpack_from(image, HEADER.size + i * SEGMENT.size)
        out.append(Segment(length_u, k0, slope, speed & STEP_Q12_MAX, bool(speed & COARSE_FLAG)))
    return out


class Cursor:
    """Bit-exact twin of firmware/core/sched.c: the same fields, the same integer arithmetic,
    the segment's bytes read only when it is entered. A copy is an independent cursor."""
    __slots__ = ("image", "count", "length_q16", "index", "offset", "seg_start_q16", "seg_end_q16",
                 "pos_q16", "kappa0_q32", "slope_hi", "slope_lo", "shift", "step_q16", "lead_q16")

    def __init__(self, image: bytes):
        status = check_image(image)
        if status != STATUS_OK:
            raise ValueError(f"sched_open: {STATUS_NAMES[status]}")
        self.image = bytes(image)
        _, _, _, self.count, _, self.length_q16 = HEADER.unpack_from(self.image, 0)
        self.rewind()

    def rewind(self) -> None:
        self.index, self.offset = 0, HEADER.size
        self.seg_start_q16 = self.pos_q16 = self.lead_q16 = 0
        self._load()

    def _load(self) -> None:
        length_u, k0, slope, speed = SEGMENT.unpack_from(self.image, self.offset)
        self.shift = COARSE_SHIFT if speed & COARSE_FLAG else FINE_SHIFT
        self.seg_end_q16 = (self.seg_start_q16 + (length_u << self.shift)) & 0xFFFFFFFF
        self.kappa0_q32 = k0
        self.slope_hi, self.slope_lo = slope >> 16, slope & 0xFFFF
        self.step_q16 = (speed & STEP_Q12_MAX) << 4

    def copy(self) -> "Cursor":
        c = Cursor.__new__(Cursor)
        for name in Cursor.__slots__:
            setattr(c, name, getattr(self, name))
        return c

    def advance(self, ds_q16: int) -> int:
        if self.index >= self.count:
            return 0
        while ds_q16 >= self.seg_end_q16 - self.pos_q16:
            ds_q16 -= self.seg_end_q16 - self.pos_q16
            self.pos_q16 = self.seg_end_q16
            if self.index + 1 >= self.count:
                self.index = self.count
                self.step_q16 = 0
                return 0
            self.index += 1
            self.offset += SEGMENT.size
            self.seg_start_q16 = self.seg_end_q16
            self._load()
        self.pos_q16 += ds_q16
        return 1

    def kappa_q32(self) -> int:
        u = (self.pos_q16 - self.seg_start_q16) >> self.shift
        return self.kappa0_q32 + self.slope_hi * u + ((self.slope_lo * u) >> 16)

    def kappa_ahead_q32(self, ds_q16: int) -> int:
        """kappa_q32() of a copy advanced by ds_q16 (what a lead cursor reads), without the copy
        while the lead stays in the current segment."""
        if self.index < self.count and ds_q16 < self.seg_end_q16 - self.pos_q16:
            u = (self.pos_q16 + ds_q16 - self.seg_start_q16) >> self.shift
            return self.kappa0_q32 + self.slope_hi * u + ((self.slope_lo * u) >> 16)
        probe = self.copy()
        probe.advance(ds_q16)
        return probe.kappa_q32()

    def kappa_lead_q32(self, ahead_q16: int) -> int:
        """sched_kappa_lead_q32: the curvature at max(position + ahead, the furthest lead
        position asked for before), held at the end: what a second cursor advanced there reads."""
        self.lead_q16 = max(self.lead_q16, min(self.pos_q16 + ahead_q16, self.length_q16))
        return self.kappa_ahead_q32(self.lead_q16 - self.pos_q16)

    def position_q16(self) -> int:
        return self.pos_q16


# ---- speed profile ---------------------------------------------------------------------------------
def ramp_levels(cruise_mm_s: float, accel_mm_s2: float, length_mm: float):
    """Speed levels of the start and end ramps: equal steps of <= accel * level time, each level
    held RAMP_LEVEL_TICKS ticks. Returns (levels mm/s ascending, the last = top speed;
    up-ramp boundaries along s; down-ramp boundaries along s). A path too short for both
    ramps at cruise gets a lower top level."""
    level_s = RAMP_LEVEL_TICKS / TICK_HZ
    n_full = max(1, math.ceil(cruise_mm_s / (accel_mm_s2 * level_s) - 1e-9))
    step = cruise_mm_s / n_full
    for n in range(n_full, 0, -1):
        levels = [step * k for k in range(1, n + 1)]
        if 2 * sum(levels[:-1]) * level_s < length_mm:
            break
    up = np.cumsum([v * level_s for v in levels[:-1]])
    down = length_mm - up[::-1]
    return levels, up, down


# ---- the fit ------------------------------------------------------------------------------------------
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

    def __init__(self, plan: Plan, tol_mm: float, kappa_tol, breaks, jumps, ramp_speed, desat_speed):
        self.plan = plan
        self.s, self.k = plan.s_mm, plan.kappa_per_mm
        self.x, self.y, self.th = plan.x_mm, plan.y_mm, plan.heading_rad
        self.cos_th, self.sin_th = np.cos(self.th), np.sin(self.th)
        self.tol, self.kappa_tol = tol_mm, kappa_tol
        # what a segment may leave unclosed at its end: the next ones take it back
        self.carry = min(tol_mm / 16, 0.005)
        self.carry_rad = self.carry / 200.0
        self.q16 = np.round(self.s * 65536).astype(np.int64)   # exact: the grid is 1/16 mm
        self.breaks = np.asarray(sorted(set(breaks)), dtype=np.int64)
        self.jumps = set(jumps)
        self.ramp_speed, self.desat_speed = ramp_speed, desat_speed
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
            if self._encoding(i, j, *cand) is None:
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

    def _quantise(self, i, j, ka, kb) -> Segment:
        enc = self._encoding(i, j, ka, kb)
        if enc is None:     # the one-node fallback with a slope beyond the format: clip it
            length_u = int(self.q16[j] - self.q16[i]) >> FINE_SHIFT
            slope = int(round((kb - ka) * 2**32 / length_u * 65536))
            enc = False, length_u, max(-(1 << 31), min((1 << 31) - 1, slope))
        coarse, length_u, slope = enc
        # the ramp level of [s_i, s_j); no wheel over its limit anywhere on [s_i, s_j]
        speed = min(float(np.min(self.ramp_speed[i:j])), float(np.min(self.desat_speed[i:j + 1])))
        # the executor evaluates kappa at u = floor(position in units): store the line's value
        # half a unit on, so that staircase is centred on the line instead of lagging it
        k0 = int(round(ka * 2**32 + slope / 131072))
        return Segment(length_u, k0, slope, speed_to_step_q12(speed), coarse)

    def _commit(self, pose, i, j, seg: Segment):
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


# ---- replay --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Replay:
    kappa_q32: np.ndarray       # per tick: the curvature driven over the tick
    ds_q16: np.ndarray          # per tick: the advance
    step_q16: np.ndarray        # per tick: the planned speed read at the tick's start
    x_mm: np.ndarray            # poses at tick boundaries (ticks + 1)
    y_mm: np.ndarray
    heading_rad: np.ndarray

    @property
    def ticks(self) -> int:
        return len(self.ds_q16)


def replay(image: bytes, pose0, lead: str = "mid", kappa_bias_q32: float = 0.0) -> Replay:
    """Step the bit-exact executor tick by tick and drive each tick as an exact arc.

    Each tick advances by the planned step; the curvature driven over the tick is read at the
    tick's middle (lead="mid": a lead cursor half a step ahead, what the firmware's pre-steer
    cursor provides) or at its start (lead="start"). kappa_bias_q32 adds a constant bias (LSBs)
    to every tick's curvature, to measure what a rounding bias costs.
    """
    cur = Cursor(image)
    ks, ds, steps = [], [], []
    while True:
        step = cur.step_q16
        k = cur.kappa_ahead_q32(step >> 1) if lead == "mid" else cur.kappa_q32()
        p0 = cur.pos_q16
        on = cur.advance(step)
        ks.append(k)
        ds.append(cur.pos_q16 - p0)
        steps.append(step)
        if not on:
            break
    k = np.array(ks, dtype=np.int64)
    d = np.array(ds, dtype=np.int64)
    x, y, th = integrate_arcs(d / 65536.0, None, pose0, per_step=(k + kappa_bias_q32) / 2**32)
    return Replay(k, d, np.array(steps, dtype=np.int64), x, y, th)


def replay_deviation_mm(rep: Replay, plan: Plan):
    """Nearest-point distance from the replayed poses (tick boundaries and tick middles) to the
    planned path in float."""
    k = rep.kappa_q32 / 2**32
    h = rep.ds_q16 / 65536.0
    half = h / 2
    dth = k * half
    chord = half * np.sinc(dth / (2 * np.pi))
    mid_x = rep.x_mm[:-1] + chord * np.cos(rep.heading_rad[:-1] + dth / 2)
    mid_y = rep.y_mm[:-1] + chord * np.sin(rep.heading_rad[:-1] + dth / 2)
    px = np.concatenate([rep.x_mm, mid_x])
    py = np.concatenate([rep.y_mm, mid_y])
    return distance_to_polyline(px, py, plan.x_mm, plan.y_mm)


# ---- the whole pipeline --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Schedule:
    robot: object
    path: Path
    plan: Plan
    speed_mm_s: float
    tolerance_mm: float
    segments: tuple
    image: bytes
    replay: Replay = field(repr=False)
    deviation_mm: np.ndarray = field(repr=False)
    segment_s_mm: np.ndarray = field(repr=False)    # segment boundaries along the schedule

    @property
    def length_mm(self) -> float:
        return sum(seg.length_q16 for seg in self.segments) / 65536

    @property
    def duration_s(self) -> float:
        return self.replay.ticks / TICK_HZ

    @property
    def crc(self) -> int:
        return struct.unpack_from("<H", self.image, len(self.image) - CRC_BYTES)[0]

    def report(self) -> dict:
        """The `--json` contract of `omnigen schedule`."""
        return {"planner": self.plan.planner, "segments": len(self.segments), "bytes": len(self.image),
                "length_mm": round(self.length_mm, 3), "duration_s": round(self.duration_s, 3),
                "max_deviation_mm": round(float(np.max(self.deviation_mm)), 4),
                "rms_deviation_mm": round(float(np.sqrt(np.mean(self.deviation_mm ** 2))), 4),
                "infeasible_mm": round(self.plan.infeasible_mm, 3),
                "departure_mm": round(self.plan.departure_mm, 3)}


def desaturated_speed_mm_s(robot, kappa, cruise_mm_s: float) -> np.ndarray:
    """Chassis speed with no wheel above the motor limit at each curvature."""
    limit = min(robot.motor.max_wheel_speed_mm_s, robot.motor.full_duty_speed_mm_s)
    ratio = kinematics.inverse(robot.geometry, kappa).speed_ratio
    return kinematics.desaturate(np.full(len(kappa), cruise_mm_s), ratio, limit)


def check_speed(robot, speed_mm_s: float | None) -> float:
    """The cruise speed: `speed_mm_s` (ParamError on it when bad), or the robot's
    drive.max_speed_mm_s when None (an error then names the robot file and that key)."""
    top = robot.drive.max_speed_mm_s
    format_max = STEP_Q12_MAX / 4096 * TICK_HZ
    if speed_mm_s is None:
        if speed_to_step_q12(top) > STEP_Q12_MAX:
            raise UserError(f"{robot.path}: drive.max_speed_mm_s: beyond the schedule format's speed range "
                            f"(got {top:g}; expected <= {format_max:.1f} mm/s)")
        return float(top)
    if not (math.isfinite(speed_mm_s) and speed_mm_s > 0):
        raise ParamError("speed_mm_s", f"not a positive speed (got {speed_mm_s!r}; expected > 0 mm/s)", speed_mm_s)
    if speed_mm_s > top * (1 + 1e-12):
        raise ParamError("speed_mm_s", f"above the robot's drive.max_speed_mm_s (got {speed_mm_s:g}; "
                         f"expected <= {top:g} mm/s for robot {robot.name})", speed_mm_s)
    if speed_to_step_q12(speed_mm_s) > STEP_Q12_MAX:
        raise ParamError("speed_mm_s", f"beyond the schedule format's speed range (got {speed_mm_s:g}; "
                         f"expected <= {format_max:.1f} mm/s)", speed_mm_s)
    return float(speed_mm_s)


def schedule_for(robot, path: Path, planner: str = "track", speed_mm_s: float | None = None,
                 tolerance_mm: float = DEFAULT_TOLERANCE_MM) -> Schedule:
    """Plan, fit, encode and replay a path for a robot. Raises UserError on bad input."""
    if planner not in PLANNERS:
        raise ParamError("planner", f"unknown planner (got {planner!r}; expected one of {', '.join(PLANNERS)})",
                         planner)
    if not (math.isfinite(tolerance_mm) and MIN_TOLERANCE_MM <= tolerance_mm <= 100):
        raise ParamError("tolerance_mm", f"out of range (got {tolerance_mm!r}; expected {MIN_TOLERANCE_MM:g}..100 mm: "
                         "below that the 50 Hz tick's own sampling error dominates)", tolerance_mm)
    speed = check_speed(robot, speed_mm_s)
    pl = make_plan(path, robot, planner, speed, unit_mm=GRID_MM)
    kappa_tol = pl.limits.kappa_tol_per_mm(pl.kappa_per_mm)
    # speed: ramps at both ends, desaturation everywhere
    levels, up, down = ramp_levels(speed, robot.drive.accel_mm_s2, pl.length_mm)
    s = pl.s_mm
    ramp_speed = np.full(len(s), levels[-1])
    for k, boundary in enumerate(up):
        ramp_speed[s < boundary] = np.minimum(ramp_speed[s < boundary], levels[k])
    for k, boundary in enumerate(down):
        ramp_speed[s >= boundary] = np.minimum(ramp_speed[s >= boundary], levels[len(levels) - 2 - k])
    desat = desaturated_speed_mm_s(robot, pl.kappa_per_mm, levels[-1])
    ramp_nodes = [int(np.clip(np.searchsorted(s, b - 1e-9), 1, len(s) - 1)) for b in (*up, *down)]
    jumps = pl.jumps.tolist()
    fit = _Fitter(pl, FIT_SHARE * tolerance_mm, kappa_tol, ramp_nodes + jumps, jumps, ramp_speed, desat).run()
    try:
        image = encode(fit.segments)
    except FormatRangeError as e:
        raise UserError(f"{path.option}: the schedule leaves the format's range ({e}; expected a shorter "
                        "or simpler path, or a larger --tolerance-mm)") from None
    rep = replay(image, path.pose0)
    dev = replay_deviation_mm(rep, pl)
    boundaries = np.concatenate([[0], np.cumsum([seg.length_q16 for seg in fit.segments])]) / 65536
    return Schedule(robot, path, pl, speed, tolerance_mm, tuple(fit.segments), image, rep, dev, boundaries)


# ---- rendering -------------------------------------------------------------------------------------------
def _fmt(value: float, spec: str) -> str:
    return format(value, spec)


def render_schedule(sched: Schedule, source_name: str | None = None) -> dict[str, str | bytes]:
    """{"schedule.h", "schedule.c": text, "schedule.bin": bytes}: a pure function of its inputs.
    The PROGMEM array in schedule.c holds exactly the bytes of schedule.bin."""
    from .codegen import render

    robot, pl, rep = sched.robot, sched.plan, sched.replay
    image = sched.image
    report = sched.report()
    rejoin_of = {id(rj.stretch): rj for rj in pl.rejoins}
    stretches = []
    for st in pl.stretches:
        rj = rejoin_of.get(id(st))
        note = ""
        if rj is not None and st.kind == "curvature":
            note = ("; never rejoins the ideal path" if rj.at_mm is None else
                    f"; back within {1:g} mm of the ideal path {rj.after_mm:.0f} mm after it")
        stretches.append({"kind": st.kind, "start_mm": st.start_mm, "length_mm": st.length_mm,
                          "peak": st.peak, "limit": st.limit, "rejoin": note})
    segs = []
    at = HEADER.size
    for i, seg in enumerate(sched.segments):
        k1 = seg.kappa_q32_at(seg.length_u)
        segs.append({"i": i, "s0": _fmt(sched.segment_s_mm[i], ".3f"), "s1": _fmt(sched.segment_s_mm[i + 1], ".3f"),
                     "k0": _fmt(seg.kappa0_q32 / 2**32, ".6e"), "k1": _fmt(k1 / 2**32, ".6e"),
                     "speed": _fmt(seg.step_q12 / 4096 * TICK_HZ, ".2f"), "unit": "1/16" if seg.coarse else "1/256",
                     "bytes": list(image[at:at + SEGMENT.size])})
        at += SEGMENT.size
    ctx = dict(
        source=source_name or robot.path, robot=robot, format_version=FORMAT_VERSION,
        path_description=sched.path.description, planner=pl.planner,
        speed=_fmt(sched.speed_mm_s, "g"), accel=_fmt(robot.drive.accel_mm_s2, "g"),
        ramp_ticks=RAMP_LEVEL_TICKS, tolerance=_fmt(sched.tolerance_mm, "g"),
        radius_min=_fmt(1.0 / pl.limits.kappa_max_per_mm, ".3f"), slew=_fmt(robot.servo.slew_deg_per_s, "g"),
        wheel_limit=_fmt(min(robot.motor.max_wheel_speed_mm_s, robot.motor.full_duty_speed_mm_s), "g"),
        tick_hz=TICK_HZ, max_dev=_fmt(report["max_deviation_mm"], ".4f"),
        rms_dev=_fmt(report["rms_deviation_mm"], ".4f"), image_bytes=len(image),
        length=_fmt(sched.length_mm, ".3f"), duration=_fmt(sched.duration_s, ".2f"), ticks=rep.ticks,
        departure=_fmt(report["departure_mm"], ".1f"), infeasible=_fmt(report["infeasible_mm"], ".1f"),
        stretches=stretches, segments=segs, segment_bytes=SEGMENT.size, fine_shift=FINE_SHIFT,
        coarse_shift=COARSE_SHIFT,
        length_q16=HEADER.unpack_from(image, 0)[5], crc=sched.crc,
        header_bytes=list(image[:HEADER.size]), crc_bytes=list(image[-CRC_BYTES:]))
    return {"schedule.h": render("schedule.h.j2", **ctx), "schedule.c": render("schedule.c.j2", **ctx),
            "schedule.bin": bytes(image)}


def default_path(robot) -> Path:
    """The product's default run: the paper's Archimedean spiral, 5 turns, spaced by the robot's
    width over the wheels (the floor covered once)."""
    from .paths import spiral
    return spiral(kinematics.width_over_wheels_mm(robot.geometry), 5)


def default_files(robot, source_name: str | None = None) -> dict[str, str | bytes]:
    """The default schedule's files (spiral, 5 turns, track planner, the robot's max speed)."""
    return render_schedule(schedule_for(robot, default_path(robot)), source_name)
