"""Fixed-point curvature -> servo lookup tables: node choice, quantisation, error measurement,
and a bit-exact Python model of the C interpolation in firmware/core/kin.c.

Everything here returns data and writes nothing. The format is documented in docs/tables.md;
in short:

- input: kappa_q32 = κ·2³² (1/mm, signed). u = min(|kappa_q32|, KIN_KAPPA_MAX_Q32), where
  KIN_KAPPA_MAX_Q32 = floor(2³² / radius_min_mm), so the tightest turn is never below radius_min.
- position: nodes are 2^S apart in kappa_q32, so pos = u >> (S - 16) holds the node index in its
  high bits and the 16-bit fraction within the segment in its low 16: no multiply, no division.
  NODES = (KIN_KAPPA_MAX_Q32 >> S) + 2, so the index never exceeds NODES - 2 (no bounds check).
- each node holds the FL servo angle for κ >= 0 (inner wheel) and κ <= 0 (outer wheel) in 1/256
  PWM tick relative to straight ahead, and the wheel speed ratios inner/outer in Q14: the float
  model's values at the node, rounded. Between nodes: a + round(d·frac / 2¹⁶). A node's row in
  flash (format 2) stores each column's value a (servo int24, ratio uint16) next to its step d to
  the next node (int16; 0 in the last row), so a lookup reads one row, in order.
- per module: OCR = clamp(floor((BASE + SIGN·X) / 256)), X the interpolated column of the
  module's side, SIGN the module's mirror sign times its reversal, BASE its straight-ahead OCR in
  1/256 tick with the 1/2 of the rounding folded in. The clamp to the pulse limits is the last
  step, so no int32 input can leave them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..twin import kin, sched
from ..model import kinematics
from .. import target
from ..model.chassis import LAYOUT, MODULES
from ..generator_defaults import DEFAULT_MAX_ERROR_TICKS  # noqa: F401 - the help states it
from ..errors import ParamError, UserError

FORMAT_VERSION = 2
TICK_US = target.SERVO_TICK_US
SERVO_FRAC_BITS = 8        # servo entries in 1/256 tick
RATIO_FRAC_BITS = 14       # docs/fixedpoint.md: ratio_q14
POS_FRAC_BITS = 16         # fraction of the position within a segment
MAX_NODES = 256            # the node index is one byte
NODE_BYTES = 18            # per column value and step: servo 2 x (int24 + int16), ratio 2 x (uint16 + int16)
SERVO_ENTRY_LIMIT = 2**23  # servo values are int24 in flash
SAMPLES_PER_SIGN = 100_001 # uniform |κ| sweep, each sign, plus every node and midpoint
QUICK_STRIDE = 16          # candidates are first screened on every 16th sweep sample (and nodes, midpoints)
KAPPA_Q32_LIMIT = 2**31 - 1  # docs/fixedpoint.md: |κ| ≤ 0.5 /mm
ROUNDING_FLOOR_TICKS = 0.5
# Which FL column (0 inner, 1 outer) each module reads for κ >= 0, and its mirror sign
# (FR(κ) = -FL(-κ), RL(κ) = -FL(κ), RR(κ) = FL(-κ)). For κ < 0 the columns swap.
MODULE_MIRROR = {m.name: m.mirror for m in LAYOUT}


@dataclass(frozen=True)
class Layout:
    """Index arithmetic. The firmware's: nodes 2^spacing_log2 apart in kappa_q32, so that
    pos = |kappa_q32| >> (spacing_log2 - 16) is index (high bits) and 16-bit fraction at once.
    With `mul` set, the alternative measured for the report: any uniform spacing, at the cost of
    a 32x16 multiply pos = floor(|kappa_q32| * mul / 2^16) (not rendered)."""
    nodes: int
    kappa_max_q32: int
    spacing_log2: int | None = None
    mul: int | None = None

    @property
    def shift(self) -> int:
        return self.spacing_log2 - POS_FRAC_BITS

    @property
    def spacing_q32(self) -> float:
        return float(2**self.spacing_log2) if self.mul is None else 2.0**32 / self.mul

    @property
    def node_spacing_per_mm(self) -> float:
        return self.spacing_q32 / 2.0**32

    def node_kappa_per_mm(self) -> np.ndarray:
        return np.arange(self.nodes) * self.node_spacing_per_mm


@dataclass(frozen=True, eq=False)
class Table:
    """One robot's tables and their measured accuracy (bit-exact model vs float model)."""
    robot_name: str
    robot_sha256: str
    us_per_deg: float
    radius_min_mm: float             # the table's tightest radius (>= the robot's minimum)
    radius_min_geometric_mm: float   # the robot's minimum: geometry and servo windows
    radius_min_cause: str            # what sets that minimum (kinematics.radius_min_cause)
    layout: Layout
    servo_q8: np.ndarray = field(repr=False)   # (nodes, 2) int64: FL inner, outer; 1/256 tick
    ratio_q14: np.ndarray = field(repr=False)  # (nodes, 2) int64: inner, outer
    base_q8: dict = field(repr=False)          # per module, +128 rounding folded in
    sign: dict = field(repr=False)             # per module, ±1
    ocr_min: int
    ocr_max: int
    straight_ocr: dict = field(repr=False)     # per module: the float model rounded, = kin_lookup(0)
    clamp_lo: dict = field(repr=False)         # per module: whether any node lies below KIN_OCR_MIN
    clamp_hi: dict = field(repr=False)         # ... above KIN_OCR_MAX (else kin.c leaves that test out)
    max_error_target_ticks: float
    max_error_ticks: float
    mean_error_ticks: float
    worst_kappa_q32: int
    worst_module: str
    ratio_max_error_lsb: float
    samples: int
    uniform_any_nodes: int | None   # any uniform spacing (multiply in the index) meeting the target
    free_nodes_estimate: int | None  # freely placed nodes, estimated (not implemented in C)
    crab: "Crab" = None                # the crab command's constants
    # what kin.c computes each module's BASE and SIGN from at run time (kin_set_module)
    center_q8: int = 0                 # servo.center_pulse_us as OCR, 1/256 tick, +128
    straight_q8: dict = field(default=None, repr=False)    # per module: straight ahead, mirrored
    mirror: dict = field(default=None, repr=False)         # per module: ±1
    trim_max_q8: int = 0               # servo.trim_range_us, 1/256 tick
    reversible: dict = field(default=None, repr=False)     # per module: may its reversal change at run time

    @property
    def nodes(self) -> int:
        return self.layout.nodes

    @property
    def kappa_max_q32(self) -> int:
        return self.layout.kappa_max_q32

    @property
    def table_bytes(self) -> int:
        return self.layout.nodes * NODE_BYTES

    @property
    def max_error_deg(self) -> float:
        return self.max_error_ticks * TICK_US / self.us_per_deg

    @property
    def mean_error_deg(self) -> float:
        return self.mean_error_ticks * TICK_US / self.us_per_deg

    @property
    def worst_radius_mm(self) -> float | None:
        """Signed radius of the worst sample; None if it is straight ahead (κ = 0)."""
        return None if self.worst_kappa_q32 == 0 else 2.0**32 / self.worst_kappa_q32

    def report(self) -> dict:
        """The `omnigen tables --json` contract, exactly."""
        return {"radius_min_mm": float(self.radius_min_mm), "nodes": int(self.nodes),
                "table_bytes": int(self.table_bytes),
                "max_error_ticks": float(self.max_error_ticks),
                "max_error_deg": float(self.max_error_deg),
                "worst_radius_mm": self.worst_radius_mm, "samples": int(self.samples)}


@dataclass(frozen=True)
class Crab:
    """kin_crab's constants: x = phi_cdeg * mul >> shift (1/256 tick), OCR_m = clamp((BASE_m ±
    x) >> 8), minus for a reversed servo (no mirror: a crab turns every servo the same way),
    |phi| <= max_cdeg."""
    max_cdeg: int
    mul: int
    shift: int


CRAB_MUL_LIMIT = 1 << 15     # kin_crab: a signed 16 x 16 product


def crab_constants(robot, reach: dict, ocr_min: int, ocr_max: int) -> Crab:
    """The crab range in 0.01 deg (kinematics.crab_range_deg, floored, and every OCR it gives
    inside the pulse limits) and the multiplier, as precise as a 16-bit one gets."""
    q8_per_cdeg = robot.servo.us_per_deg / TICK_US * 2**SERVO_FRAC_BITS / 100.0
    max_cdeg = min(int(math.floor(kinematics.crab_range_deg(robot) * 100 + 1e-9)), 9000)
    shift = 0
    while round(q8_per_cdeg * 2**(shift + 1)) < CRAB_MUL_LIMIT and shift < 24:
        shift += 1
    mul = int(round(q8_per_cdeg * 2**shift))
    if not 1 <= mul < CRAB_MUL_LIMIT:
        raise UserError(f"{robot.path}: servo.us_per_deg: no 16-bit crab multiplier for it (got "
                        f"{robot.servo.us_per_deg:g}; expected 0.01..1000 µs per degree)")
    while max_cdeg > 0 and max_cdeg * mul >= 1 << 30:
        max_cdeg -= 1
    crab = Crab(max_cdeg, mul, shift)
    def inside(c: Crab) -> bool:
        """No OCR of the range's ends needs the clamp, for any base the settings may set."""
        ends = np.array([-c.max_cdeg, c.max_cdeg])
        x = (ends * c.mul) >> c.shift
        return all(ocr_min <= (base + rev * x[i]) >> SERVO_FRAC_BITS <= ocr_max
                   for m in MODULES for base, _ in reach[m] for rev in (-1, 1) for i in range(2))

    while crab.max_cdeg > 0:       # the fixed point must not need the clamp at the range's ends
        if inside(crab):
            break
        crab = Crab(crab.max_cdeg - 1, mul, shift)
    return crab


# ---- index arithmetic ----------------------------------------------------------------------------
def shift_layout(spacing_log2: int, kappa_max_q32: int) -> Layout:
    """Nodes 2^spacing_log2 apart, enough that |kappa| <= kappa_max never reads past the last:
    the index u >> spacing_log2 is at most nodes - 2, so node index + 1 always exists."""
    return Layout((kappa_max_q32 >> spacing_log2) + 2, kappa_max_q32, spacing_log2=spacing_log2)


def mul_layout(nodes: int, kappa_max_q32: int) -> Layout | None:
    """Any uniform spacing: the largest 16-bit multiplier keeping pos(kappa_max) inside the last
    segment (kappa_max * mul < (nodes - 1) * 2^32). For the report's comparison only."""
    mul = ((nodes - 1) * 2**32 - 1) // kappa_max_q32
    return Layout(nodes, kappa_max_q32, mul=mul) if 1 <= mul < 2**16 else None


def ocr_limits(robot) -> tuple[int, int]:
    """OCR range whose pulses (OCR + 1 ticks) stay within [pulse_min_us, pulse_max_us]."""
    lo = math.ceil(robot.servo.pulse_min_us / TICK_US) - 1
    hi = math.floor(robot.servo.pulse_max_us / TICK_US) - 1
    if lo > hi:
        raise UserError(f"{robot.path}: servo.pulse_max_us: no whole 0.5 µs tick between the pulse "
                        f"limits (got {robot.servo.pulse_min_us:g}..{robot.servo.pulse_max_us:g} µs; "
                        "expected at least 0.5 µs apart)")
    return lo, hi


def ideal_ocr(robot, kappa_q32) -> tuple[np.ndarray, np.ndarray]:
    """Float model: real-valued OCR (pulse clamped to the limits, /tick - 1), shape (4, N), and
    speed ratios ·2¹⁴ per side (2, N), at exactly the represented curvature kappa_q32 / 2³²."""
    kappa = np.asarray(kappa_q32, dtype=np.float64) / 2.0**32
    st = kinematics.inverse(robot.geometry, kappa)
    ocr = np.empty((4, kappa.size))
    for i, m in enumerate(MODULES):
        pulse = np.clip(kinematics.servo_pulse_us(robot, m, st.servo_deg[i]),
                        robot.servo.pulse_min_us, robot.servo.pulse_max_us)
        ocr[i] = pulse / TICK_US - 1.0
    ratio = np.stack([st.speed_ratio[0], st.speed_ratio[1]]) * 2.0**RATIO_FRAC_BITS
    return ocr, ratio


def center_q8(robot) -> int:
    """servo.center_pulse_us as an OCR in 1/256 tick, +128 (the rounding half of the >> 8)."""
    return round((robot.servo.center_pulse_us / TICK_US - 1.0) * 256) + 128


def straight_q8(robot, module: str) -> int:
    """The module's straight-ahead servo angle (mirrored per module) as pulse, 1/256 tick."""
    s0 = kinematics.straight_servo_deg(robot.geometry) * MODULE_MIRROR[module]
    return round(s0 * robot.servo.us_per_deg / TICK_US * 256)


trim_q8 = target.trim_q8     # the firmware's trim unit, owned by target


def module_base(center: int, straight: int, trim: int, reversed_: bool, mirror: int) -> tuple[int, int]:
    """(BASE, SIGN) of a module as kin.c computes them from the settings (kin_set_module):
    BASE = center + trim ± straight (1/256 tick, +128 folded in), SIGN = mirror · reversal."""
    rev = -1 if reversed_ else 1
    return center + trim + rev * straight, mirror * rev


def _straight_base(robot, module: str) -> tuple[int, int]:
    """(BASE in 1/256 tick with +128 folded in, straight-ahead OCR before the clamp), for the
    robot file's trim and reversal: what the firmware starts from."""
    base, _ = module_base(center_q8(robot), straight_q8(robot, module), trim_q8(robot.modules[module].trim_us),
                          robot.modules[module].reversed, MODULE_MIRROR[module])
    return base, base >> SERVO_FRAC_BITS


# ---- building -----------------------------------------------------------------------------------
def _columns(robot, layout: Layout):
    """Node entries: FL servo (1/256 tick rel. straight) and ratios (Q14), inner and outer.
    None where the float model has no solution (a last node far beyond radius_min)."""
    kappa = layout.node_kappa_per_mm()
    inner = kinematics.inverse(robot.geometry, kappa)
    outer = kinematics.inverse(robot.geometry, -kappa)
    z = kinematics.straight_servo_deg(robot.geometry)
    q8_per_deg = robot.servo.us_per_deg / TICK_US * 2**SERVO_FRAC_BITS
    servo = np.stack([(inner.servo_deg[0] - z) * q8_per_deg, (outer.servo_deg[0] - z) * q8_per_deg], axis=1)
    ratio = np.stack([inner.speed_ratio[0], outer.speed_ratio[0]], axis=1) * 2**RATIO_FRAC_BITS
    if not (np.all(np.isfinite(servo)) and np.all(np.isfinite(ratio))):
        return None
    return np.round(servo).astype(np.int64), np.round(ratio).astype(np.int64)


def _fits(servo, ratio, reach) -> str | None:
    """Why these entries do not fit kin.c's arithmetic, or None: int24 servo entries whose
    neighbours differ by less than 2^15 (one 16x16 multiply), uint16 ratios likewise, and every
    module's BASE + SIGN*x within [0, 2^24) so bits 8..23 are its OCR, for every (BASE, SIGN) of
    `reach` (per module: what the settings may make of it)."""
    if np.any(np.abs(np.diff(servo, axis=0)) >= 2**15) or np.any(np.abs(np.diff(ratio, axis=0)) >= 2**15):
        return "steps between nodes too large"
    if np.any(np.abs(servo) >= SERVO_ENTRY_LIMIT):
        return "servo angles beyond the int24 entries"
    if np.any(ratio < 0) or np.any(ratio >= 2**16):
        return "speed ratio beyond Q2.14 (>= 4)"
    for m in MODULES:
        for base, sign in reach[m]:
            q8 = base + sign * servo
            if q8.min() < 0 or q8.max() >= 2**24:
                return f"servo {m} pulse beyond the OCR format"
    return None


def _clamp_needed(servo, reach, ocr_min, ocr_max) -> tuple[dict, dict]:
    """Per module, whether the clamp at each end can change an output for any (BASE, SIGN) the
    settings may give it. An interpolated value lies between its segment's two node values and
    the OCR is monotone in it, so every output lies within the node OCRs of both columns (either
    column feeds each module, by the sign of κ); where they all lie within a limit, kin.c leaves
    that comparison out."""
    lo, hi = {}, {}
    for m in MODULES:
        ocr = np.concatenate([(base + sign * servo).ravel() for base, sign in reach[m]]) >> SERVO_FRAC_BITS
        lo[m], hi[m] = bool(ocr.min() < ocr_min), bool(ocr.max() > ocr_max)
    return lo, hi


def _extra_samples(layout: Layout) -> np.ndarray:
    """Every node and node midpoint up to kappa_max (magnitudes, int64 kappa_q32)."""
    i = np.arange(layout.nodes)
    extra = np.concatenate([i, i[:-1] + 0.5]) * layout.node_spacing_per_mm * 2.0**32
    return np.unique(np.round(extra[extra <= layout.kappa_max_q32]).astype(np.int64))


class _Evaluator:
    """Measures candidate layouts against the float model; the sweep's float values are
    computed once, the nodes and midpoints of each candidate on demand."""

    def __init__(self, robot, kappa_max_q32: int):
        self.robot = robot
        # sorted already: dropping repeats (only a tiny kappa_max makes any) is np.unique
        mags = np.round(np.linspace(0, kappa_max_q32, SAMPLES_PER_SIGN)).astype(np.int64)
        mags = mags[np.concatenate([[True], np.diff(mags) != 0])]
        self.sweep = np.concatenate([-mags[:0:-1], mags])          # mags[0] is 0: once
        self.sweep_ocr, self.sweep_ratio = ideal_ocr(robot, self.sweep)
        self.ocr_min, self.ocr_max = ocr_limits(robot)
        self.base_q8, self.sign, self.straight = {}, {}, {}
        for m in MODULES:
            self.base_q8[m], target = _straight_base(robot, m)
            self.straight[m] = int(np.clip(target, self.ocr_min, self.ocr_max))
            self.sign[m] = MODULE_MIRROR[m] * (-1 if robot.modules[m].reversed else 1)
        # every (BASE, SIGN) the firmware may set at run time: any trim within the range, either
        # mounting (the extremes of both bound everything between)
        self.center = center_q8(robot)
        self.trim_max = trim_q8(robot.servo.trim_range_us)
        self.reversible = {m: kinematics.reversible(robot, m) for m in MODULES}
        self.reach = {m: [module_base(self.center, straight_q8(robot, m), trim, rev, MODULE_MIRROR[m])
                          for trim in (-self.trim_max, self.trim_max)
                          for rev in ((False, True) if self.reversible[m] else (robot.modules[m].reversed,))]
                      for m in MODULES}

    def samples(self, layout: Layout) -> np.ndarray:
        extra = _extra_samples(layout)
        extra = np.unique(np.concatenate([-extra, extra]))
        at = np.minimum(np.searchsorted(self.sweep, extra), self.sweep.size - 1)
        return np.concatenate([self.sweep, extra[self.sweep[at] != extra]])

    def lower_bound(self, layout: Layout, servo, ratio) -> float:
        """The max error over a subset of the samples (every node and midpoint, where the chord
        is furthest off, and every 16th of the sweep): a candidate above the bound here is above
        it on all of them, at a tenth of the cost of measuring it."""
        extra = _extra_samples(layout)
        kq = np.concatenate([-extra, extra, self.sweep[::QUICK_STRIDE]])
        ideal_o, _ = ideal_ocr(self.robot, kq[:2 * extra.size])
        ideal_o = np.concatenate([ideal_o, self.sweep_ocr[:, ::QUICK_STRIDE]], axis=1)
        ocr, _ = kin.kin_lookup_arrays(layout, servo, ratio, self.base_q8, self.sign, self.ocr_min, self.ocr_max, kq)
        return float(np.max(np.abs(ocr - ideal_o)))

    def measure(self, layout: Layout, servo, ratio) -> dict:
        kq = self.samples(layout)
        extra = kq[self.sweep.size:]
        ideal_o, ideal_r = ideal_ocr(self.robot, extra)
        ideal_o = np.concatenate([self.sweep_ocr, ideal_o], axis=1)
        ideal_r = np.concatenate([self.sweep_ratio, ideal_r], axis=1)
        ocr, rat = kin.kin_lookup_arrays(layout, servo, ratio, self.base_q8, self.sign,
                                 self.ocr_min, self.ocr_max, kq)
        err = np.abs(ocr - ideal_o)
        mod, col = divmod(int(np.argmax(err)), kq.size)
        return {"max": float(err[mod, col]), "mean": float(np.mean(err)),
                "worst_kappa_q32": int(kq[col]), "worst_module": MODULES[mod],
                "ratio_max": float(np.max(np.abs(rat - ideal_r))), "samples": int(kq.size)}


# The tightest turn a robot may have at most: beyond it the tables' curvature range is a few
# LSB of kappa_q32 (a km's radius is 4295), and the robot steers nothing worth a schedule.
RADIUS_MIN_MAX_MM = 1e6


def steering_radius_min_mm(robot) -> float:
    """kinematics.radius_min_mm, or one line naming the robot file when its geometry and servo
    window leave no turning range the tables and the schedule format can hold."""
    g, sv = robot.geometry, robot.servo
    values = (f"pivot_distance_mm {g.pivot_distance_mm:g}, pivot_angle_deg {g.pivot_angle_deg:g}, link_mm "
              f"{g.link_mm:g}, servo.max_deg {sv.max_deg:g}")
    try:
        with np.errstate(all="ignore"):
            r = float(kinematics.radius_min_mm(robot))
    except (ValueError, ZeroDivisionError, FloatingPointError, OverflowError):
        r = math.nan
    if not math.isfinite(r) or r > RADIUS_MIN_MAX_MM:
        raise UserError(f"{robot.path}: servo.max_deg: leaves the robot no turning range (got {values}: "
                        + ("no curvature found" if not math.isfinite(r) else f"radius_min {r:.4g} mm")
                        + f"; expected a geometry and servo window whose tightest turn is <= {RADIUS_MIN_MAX_MM:g} mm)")
    with np.errstate(all="ignore"):
        st = kinematics.inverse(g, [0.0, 1.0 / r]).servo_deg
    swing_us = float(np.max(np.abs(st[:, 1] - st[:, 0]))) * sv.us_per_deg
    if not swing_us >= 2 * TICK_US:
        raise UserError(f"{robot.path}: servo.max_deg: the servos' whole turning range is {swing_us:.3g} µs of pulse "
                        f"(got {values}, us_per_deg {sv.us_per_deg:g}; expected at least two PWM ticks, "
                        f"{2 * TICK_US:g} µs)")
    if 1.0 / r > sched.KAPPA_LIMIT_Q32 / 2**32:
        raise UserError(f"{robot.path}: geometry.pivot_distance_mm: a turn tighter than the schedule format's "
                        f"(got {values}: radius_min {r:.4g} mm; expected >= {2**32 / sched.KAPPA_LIMIT_Q32:g} mm)")
    return r


def check_radius_min(robot, radius_min_mm: float | None) -> float:
    """The table's radius_min: the robot's minimum by default; a smaller one is refused."""
    least = steering_radius_min_mm(robot)
    if radius_min_mm is None:
        return least
    if not math.isfinite(radius_min_mm) or radius_min_mm <= 0:
        raise ParamError("radius_min_mm", f"not a positive radius (got {radius_min_mm:g}; expected "
                         f"a radius in mm >= the robot's minimum {least:.2f})", radius_min_mm)
    if radius_min_mm < least * (1 - 1e-12):
        st = kinematics.inverse(robot.geometry, [1.0 / radius_min_mm])
        windows = kinematics.servo_windows(robot)
        out = [max(w[0] - a, a - w[1]) for a, w in zip(st.servo_deg[:, 0], windows)]
        i = int(np.argmax(out))
        lo, hi = windows[i]
        raise ParamError(
            "radius_min_mm", f"{radius_min_mm:g} mm needs servo {MODULES[i]} at "
            f"{st.servo_deg[i, 0]:+.3f}°, outside its {lo:+.3f} .. {hi:+.3f}° (got {radius_min_mm:g}; "
            f"expected >= the robot's minimum {least:.2f} mm, set by {kinematics.radius_min_cause(robot)}, "
            f"for robot {robot.name})", radius_min_mm)
    return max(radius_min_mm, least)


def _nonuniform_estimate(robot, kappa_max_q32: int, budget_ticks: float) -> int | None:
    """Fewest nodes with free placement: greedy longest segments whose chord stays within the
    interpolation budget on both servo columns. An estimate for the report, not a C layout."""
    if budget_ticks <= 0:
        return None
    grid = np.linspace(0.0, kappa_max_q32 / 2.0**32, 20001)
    per_deg = robot.servo.us_per_deg / TICK_US
    f = np.stack([kinematics.inverse(robot.geometry, grid).servo_deg[0],
                  kinematics.inverse(robot.geometry, -grid).servo_deg[0]]) * per_deg
    start, nodes = 0, 1
    while start < grid.size - 1:
        def ok(end):
            t = (grid[start:end + 1] - grid[start]) / (grid[end] - grid[start])
            chord = f[:, start:start + 1] + (f[:, end:end + 1] - f[:, start:start + 1]) * t
            return np.max(np.abs(chord - f[:, start:end + 1])) <= budget_ticks
        lo, hi = start + 1, grid.size - 1
        if ok(hi):
            lo = hi
        else:
            while hi - lo > 1:
                mid = (lo + hi) // 2
                lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        start, nodes = lo, nodes + 1
    return nodes


def tables_for(robot, radius_min_mm: float | None = None,
               max_error_ticks: float | None = None) -> Table:
    """The fewest power-of-two-spaced nodes whose table, through the bit-exact model of kin.c,
    stays within max_error_ticks (default DEFAULT_MAX_ERROR_TICKS) of the float model on every
    sample (UserError if none)."""
    given_bound = max_error_ticks is not None
    max_error_ticks = DEFAULT_MAX_ERROR_TICKS if max_error_ticks is None else max_error_ticks
    rmin = check_radius_min(robot, radius_min_mm)
    if not math.isfinite(max_error_ticks) or max_error_ticks <= ROUNDING_FLOOR_TICKS:
        raise ParamError("max_error_ticks", f"{max_error_ticks:g} cannot be met: rounding to whole "
                         f"ticks alone costs up to {ROUNDING_FLOOR_TICKS} tick (got {max_error_ticks:g}; "
                         f"expected a bound above {ROUNDING_FLOOR_TICKS}, e.g. {DEFAULT_MAX_ERROR_TICKS})",
                         max_error_ticks)
    kappa_max = math.floor(2.0**32 / rmin)
    if kappa_max > KAPPA_Q32_LIMIT:
        raise ParamError("radius_min_mm", f"{rmin:g} mm is beyond the kappa_q32 range (got {rmin:g}; "
                         "expected >= 2 mm, docs/fixedpoint.md)", rmin)
    if kappa_max < 1:       # no curvature step left to tabulate (the layout divides by it)
        raise ParamError("radius_min_mm", f"{rmin:g} mm is beyond the kappa_q32 range: its curvature 2^32/R "
                         f"rounds to 0 (got {rmin:g}; expected at most {2**32} mm, docs/fixedpoint.md)", rmin)
    ev = _Evaluator(robot, kappa_max)

    def candidate(layout, screen=True):
        """(layout, servo, ratio, measurement), or (None, why it cannot be one). Screened, a
        candidate that misses the bound on the subset is measured no further: its "max" is then
        that subset's (a lower bound, flagged "screened")."""
        if layout is None or layout.nodes > MAX_NODES:
            return None, f"more than {MAX_NODES} nodes"
        cols = _columns(robot, layout)
        if cols is None:
            return None, "the float model has no solution at the last node"
        why = _fits(*cols, ev.reach)
        if why:
            return None, why
        if screen:
            low = ev.lower_bound(layout, *cols)
            if low > max_error_ticks:
                return (layout, *cols, {"max": low, "screened": True}), None
        return (layout, *cols, ev.measure(layout, *cols)), None

    # The firmware's layout: power-of-two spacing, widest first (fewest nodes).
    chosen, best, why, tried = None, None, None, []
    for spacing_log2 in range(kappa_max.bit_length(), -1, -1):
        layout = shift_layout(spacing_log2, kappa_max)
        if layout.nodes > MAX_NODES:
            break
        c, why_not = candidate(layout)
        if c is None:
            why = why_not
            continue
        tried.append(layout)
        if best is None or c[3]["max"] < best[3]["max"]:
            best = c
        if c[3]["max"] <= max_error_ticks:
            chosen = c
            break
    if chosen is None and tried:
        # none meets the bound: the message quotes the best one's full measurement
        best = min((candidate(lay, screen=False)[0] for lay in tried), key=lambda c: c[3]["max"])
    if best is None:
        raise UserError(f"{robot.path}: servo: no table of up to {MAX_NODES} nodes fits kin.c's integer "
                        f"format (got {why}; expected servo steps under 128 ticks between nodes, speed "
                        f"ratios below 4 and pulses under 2^16 ticks: a larger radius_min, or see "
                        f"docs/tables.md)")
    if chosen is None and not given_bound:
        # nobody chose the bound: the robot file's turns are what the table cannot follow
        raise UserError(f"{robot.path}: servo: no table of up to {MAX_NODES} nodes keeps within the generator's "
                        f"{max_error_ticks:g} ticks of the float model down to radius_min {rmin:.4g} mm, which "
                        f"{kinematics.radius_min_cause(robot)} sets (got best {best[3]['max']:.3f} ticks with "
                        f"{best[0].nodes} nodes; expected a larger radius_min, from a smaller servo.max_deg or a "
                        "narrower pulse window: `omnigen tables --radius-min-mm R` finds one the table meets, "
                        "docs/tables.md)")
    if chosen is None:
        raise ParamError("max_error_ticks", f"{max_error_ticks:g} not reached with up to {MAX_NODES} "
                         f"nodes (got {max_error_ticks:g}; expected a bound the table can meet: best "
                         f"{best[3]['max']:.3f} ticks with {best[0].nodes} nodes)", max_error_ticks)
    layout, servo, ratio, m = chosen
    clamp_lo, clamp_hi = _clamp_needed(servo, ev.reach, ev.ocr_min, ev.ocr_max)
    # The firmware bounds a segment's wheel speeds by the speed ratios at its two ends: the
    # faster side's ratio must not fall as |kappa| grows.
    faster = np.maximum(ratio[:, 0], ratio[:, 1])
    if np.any(np.diff(faster) < 0):
        raise UserError(f"{robot.path}: geometry: the faster wheel's speed ratio falls somewhere as the "
                        "curvature grows (got a geometry the firmware's wheel-speed check cannot bound; "
                        "expected a ratio growing with |kappa|, docs/tables.md)")
    # For the report: any uniform spacing (a multiply in the index) and free node placement.
    alt_uniform = None
    for n in range(2, layout.nodes + 1):
        c, _ = candidate(mul_layout(n, kappa_max))
        if c is not None and c[3]["max"] <= max_error_ticks:
            alt_uniform = n
            break
    alt_free = _nonuniform_estimate(robot, kappa_max,
                                    max_error_ticks - ROUNDING_FLOOR_TICKS - 3 / 2**(SERVO_FRAC_BITS + 1))
    return Table(
        robot_name=robot.name, robot_sha256=robot.sha256, us_per_deg=robot.servo.us_per_deg,
        radius_min_mm=2.0**32 / kappa_max, radius_min_geometric_mm=kinematics.radius_min_mm(robot),
        radius_min_cause=kinematics.radius_min_cause(robot),
        layout=layout, servo_q8=servo, ratio_q14=ratio, base_q8=dict(ev.base_q8),
        sign=dict(ev.sign), ocr_min=ev.ocr_min, ocr_max=ev.ocr_max, straight_ocr=dict(ev.straight),
        clamp_lo=clamp_lo, clamp_hi=clamp_hi,
        max_error_target_ticks=float(max_error_ticks), max_error_ticks=m["max"],
        mean_error_ticks=m["mean"], worst_kappa_q32=m["worst_kappa_q32"],
        worst_module=m["worst_module"], ratio_max_error_lsb=m["ratio_max"], samples=m["samples"],
        uniform_any_nodes=alt_uniform, free_nodes_estimate=alt_free,
        crab=crab_constants(robot, ev.reach, ev.ocr_min, ev.ocr_max),
        center_q8=ev.center, straight_q8={m: straight_q8(robot, m) for m in MODULES},
        mirror=dict(MODULE_MIRROR), trim_max_q8=ev.trim_max, reversible=dict(ev.reversible))


# ---- what tables.h/.c show (omnigen.gen.sources renders them) -------------------------------------
def tables_context(robot, table: Table, source_name: str | None = None) -> dict:
    """The templates' values for tables.h and tables.c: a pure function of its inputs."""
    source = source_name or robot.path
    lay = table.layout
    nodes = []
    # each row: a column's value and its step to the next node (0 in the last row)
    servo_d = np.diff(table.servo_q8, axis=0, append=table.servo_q8[-1:])
    ratio_d = np.diff(table.ratio_q14, axis=0, append=table.ratio_q14[-1:])
    for i, kappa in enumerate(lay.node_kappa_per_mm()):
        nodes.append({"i": i,
                      "radius": "inf" if i == 0 else f"{1.0 / kappa:.1f}",
                      "servo": [int(v) for v in table.servo_q8[i]],
                      "servo_d": [int(v) for v in servo_d[i]],
                      "ratio": [int(v) for v in table.ratio_q14[i]],
                      "ratio_d": [int(v) for v in ratio_d[i]]})
    modules = [{"name": m, "base_q8": int(table.base_q8[m]), "sign": int(table.sign[m]),
                "straight_ocr": int(table.straight_ocr[m]), "trim_us": robot.modules[m].trim_us,
                "trim_q8": trim_q8(robot.modules[m].trim_us), "straight_q8": int(table.straight_q8[m]),
                "mirror": int(table.mirror[m]),
                "reversed": robot.modules[m].reversed, "clamp_lo": int(table.clamp_lo[m]),
                "clamp_hi": int(table.clamp_hi[m])} for m in MODULES]
    worst = table.worst_radius_mm
    ctx = dict(source=source, robot=robot, t=table, lay=lay, nodes=nodes, modules=modules,
               format_version=FORMAT_VERSION, node_bytes=NODE_BYTES,
               worst_radius="inf (straight)" if worst is None else f"{worst:.1f} mm",
               spacing_per_mm=f"{lay.node_spacing_per_mm:.6e}",
               radius_min=f"{table.radius_min_mm:.3f}",
               radius_min_geometric=f"{table.radius_min_geometric_mm:.3f}",
               radius_min_cause=table.radius_min_cause,
               max_error=f"{table.max_error_ticks:.4f}", max_error_deg=f"{table.max_error_deg:.4f}",
               mean_error=f"{table.mean_error_ticks:.4f}", target=f"{table.max_error_target_ticks:g}",
               ratio_error=f"{table.ratio_max_error_lsb:.3f}",
               alt_uniform="more than that" if table.uniform_any_nodes is None else table.uniform_any_nodes,
               alt_free="?" if table.free_nodes_estimate is None else table.free_nodes_estimate)
    return ctx
