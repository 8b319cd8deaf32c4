"""Coverage plans as schedules the firmware drives, and what a driven coverage run achieved.

    room + strategy -> coverage.plan -> legs -> format-2 segments (speeds, cusps, settles)
        -> schedule image -> the twin's replay (the cusps' swings included) -> deviation

A plan's legs are already what format 2 holds: an arc leg's curvature is linear in s, a crab
leg has one wheel heading, either may run backwards. So legs are encoded directly, not fitted:

- **runs**: the legs between two cusps (`legs.is_cusp`: direction, kind or steering changes)
  form a run, driven from rest to rest; its last segment carries the CUSP flag and a settle
  long enough for the servos' swing to the next run's steering (dead time + the largest servo
  change over the slew rate, in whole ticks, plus SETTLE_MARGIN_TICKS);
- **speeds**: a leg's cap is the cruise speed with no wheel above its limit at either end (in
  the firmware's own arithmetic); a backward pass over each run puts the part of a leg that
  must brake for a slower one (and the run's end, which stops from creep speed as every
  schedule does) in a segment of its own at the lower speed; then the replay's wheel check of
  every tick (schedule._wheel_over) lowers a segment by 3 % where a wheel is over, as for
  fitted schedules;
- **positions**: segment boundaries are cumulative lengths rounded to 1/256 mm, so rounding
  never accumulates along the schedule; a segment longer than a fine one holds is coarse
  (1/16 mm, slopes below the coarse limit), its remainder going into the next one;
- **what the servo pulses realize**: every servo command is a whole 0.5 µs tick (0.045°), so
  the four wheels of a straight or a crab are a few hundredths of a degree from parallel and
  from the value commanded. Planned with the firmware's own OCRs (realized_servo_deg) and the
  forward model: a crab's value is chosen among its neighbours for its travel direction (the
  swing's yaw included) and for a yaw that returns when the servos straighten, the errors left
  diffused over the crabs (_crab_values); two crabs in a row (a crab pair: one crab swings
  straight into the other) are chosen together, their lengths solved so that the pair ends
  where the plan does (_chained_crab_values); a straight or a crab leg is made longer by its
  steering's scrub (steering_speed_factor: 99.93 % straight ahead), the schedule's s mapped back
  onto the plan's (CoverSchedule.plan_s_mm).

- **compact images**: when every segment written out would not fit the EEPROM's schedule area
  (or always, on request), a cell's alike row pairs become one period and a REPEAT record
  (compact_records; schedule format 3), kept when no wheel goes over and its replay is at most
  COMPACT_EXTRA_DEVIATION_MM further from the plan than the plain image's.

The spiral strategy is a path, not legs: it goes through `schedule.schedule_for` (the track
planner and the fitter) like any other path.

Replay (`replay_legs`): the bit-exact executor (omnigen.twin.sched) stepped tick by tick, each tick
driven as the legs' motion model drives an arc (the chassis sliding sideways with the swing
offset) or a crab (at the direction and scrub its OCRs give), and at every cusp — and at the start, from straight ahead, and at the end,
where the firmware steers straight again — the servos' swing (`legs.swing`), which yaws the
chassis into a crab and back. Deviation is measured by arc length s (paths.distance_along): a
point at s is compared with the plan within MATCH_WINDOW_MM of s only, so a path that retraces
itself at a cusp is never matched to the wrong pass.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import firmware_config as board  # the firmware's step units (config.h states them)
from . import coverage
from ..model import footprint, identity, kinematics
from ..twin import sched, store
from ..run import sim
from .. import progress
from . import legs as L
from . import schedule as S
from ..twin.control import CONTROL_STEER_CRAB as STEER_CRAB
from ..twin.control import run_frames
from ..errors import UserError
from ..twin.kin import kin_crab, kin_lookup
from .paths import distance_along, distance_to_polyline
from .planner import chassis_path
from .room import Room
from .schedule import MATCH_WINDOW_MM, TICK_HZ, braking_mm, check_speed, creep_speed_mm_s, step_q12_floor, table_ratio
from ..run.sim import FRAME_S, SimResult
from .compiled import compiled
from .tables import TICK_US, ideal_ocr

LANE_STRAIGHT_MM = 100.0        # crab_lane_change: straight ahead before and after the crab
SETTLE_MARGIN_TICKS = 1         # on top of dead time + swing: real servos slow down into their target
# a frame's gyro read is in the firmware's heading after the tick two later (omnigen.run.twin_loop);
# with [imu], a cusp into an arc run waits that long more (_segments)
GYRO_LAG_TICKS = 2
MIN_PIECE_MM = 1.0              # a braking split closer than this to a leg's start takes the whole leg
FINE_MAX_U = sched.MAX_SEGMENT_U                 # 1/256 mm units
COARSE_RATIO = 1 << (sched.COARSE_SHIFT - sched.FINE_SHIFT)   # fine units per coarse unit (16)
# an arc segment's slope field: 2^-48 /mm per 1/256 mm, below 2^31, so a ramp below 2^-9 /mm²
# (a millionth inside it: the ends' curvature is rounded before the slope is taken)
ARC_SLOPE_MAX_PER_MM2 = 2.0**-9 * (1 - 1e-6)
CRAB_SEARCH_CDEG = coverage.CRAB_SEARCH_CDEG   # crab values tried either side of the nearest (crab_candidates)
SWEEP_MM = 10.0                 # a driven path's samples for the sweep: this far apart,
SWEEP_DEG = 1.0                 # ... or this much servo motion or heading change


# ---- runs and speeds ------------------------------------------------------------------------------
def runs_of(robot, legs) -> list[list[int]]:
    """Indices of the legs, grouped into runs between cusps."""
    out, prev = [], None
    for i, leg in enumerate(legs):
        if L.is_cusp(robot, prev, leg):
            out.append([])
        out[-1].append(i)
        prev = leg
    return out


def leg_step_q12(rb, leg, cruise_mm_s: float) -> int:
    """The fastest step_q12 for a leg: the cruise speed with no wheel above
    min(motor.max_wheel_speed_mm_s, motor.full_duty_speed_mm_s) at either end (float model),
    then within the firmware's own wheel check (kin_lookup's ratios) at both ends."""
    robot, table = rb.robot, rb.table
    wheel_max = min(robot.motor.max_wheel_speed_mm_s, robot.motor.full_duty_speed_mm_s)
    if leg.kind == "crab":
        v = min(cruise_mm_s, wheel_max)
    else:
        ratio = kinematics.inverse(robot.geometry, [leg.kappa0_per_mm, leg.kappa1_per_mm]).speed_ratio
        v = min(cruise_mm_s, wheel_max / float(np.max(ratio)))
    step = max(1, min(sched.STEP_Q12_MAX, step_q12_floor(v)))
    limit = board.max_wheel_step_q16(robot)
    if leg.kind == "crab":
        while step > 1 and step << 4 > limit:
            step -= 1
        return step
    ends = [int(round(k * 2**32)) for k in (leg.kappa0_per_mm, leg.kappa1_per_mm)]
    while step > 1 and any(sched.wheel_step_q16(step << 4, table_ratio(table, k)) > limit for k in ends):
        step -= 1
    return step


def _speed_mm_s(step_q12: int) -> float:
    return step_q12 / 4096 * TICK_HZ


def _entry_speed_mm_s(to_mm_s: float, length_mm: float, accel: float, top_mm_s: float) -> float:
    """The fastest speed (<= top) from which the executor's ramp comes down to `to` within length."""
    if braking_mm(top_mm_s, to_mm_s, accel) <= length_mm:
        return top_mm_s
    lo, hi = to_mm_s, top_mm_s
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if braking_mm(mid, to_mm_s, accel) <= length_mm else (lo, mid)
    return lo


@dataclass(frozen=True)
class Piece:
    """A stretch of one leg at one target speed: from s0 to s1 (mm, along the whole plan)."""
    leg: int
    s0_mm: float
    s1_mm: float
    step_q12: int


def speed_pieces(rb, legs, cruise_mm_s: float) -> list[Piece]:
    """Legs split where the speed must come down: per run, backwards from the run's end (creep
    speed), each leg at its cap up to where it must brake for what follows."""
    robot = rb.robot
    accel = robot.drive.accel_mm_s2
    starts = np.concatenate([[0.0], np.cumsum([lg.length_mm for lg in legs])])
    creep_q12 = max(1, step_q12_floor(creep_speed_mm_s(robot, cruise_mm_s)))
    out: list[Piece] = []
    for run in runs_of(robot, legs):
        pieces = []
        required = creep_q12                       # the speed the run's end must be reached at
        for i in reversed(run):
            leg, s0 = legs[i], float(starts[i])
            cap = leg_step_q12(rb, leg, cruise_mm_s)
            if cap <= required:
                pieces.append(Piece(i, s0, s0 + leg.length_mm, cap))
                required = cap
                continue
            d = braking_mm(_speed_mm_s(cap), _speed_mm_s(required), accel)
            if d < leg.length_mm - MIN_PIECE_MM:
                pieces.append(Piece(i, s0 + leg.length_mm - d, s0 + leg.length_mm, required))
                pieces.append(Piece(i, s0, s0 + leg.length_mm - d, cap))
                required = cap
            else:
                pieces.append(Piece(i, s0, s0 + leg.length_mm, required))
                entry = _entry_speed_mm_s(_speed_mm_s(required), leg.length_mm, accel, _speed_mm_s(cap))
                required = max(required, min(cap, step_q12_floor(entry)))
        out.extend(reversed(pieces))
    return out


# ---- segments ---------------------------------------------------------------------------------------
def _value_q32(kappa_per_mm: float) -> int:
    return int(round(kappa_per_mm * 2**32))


def _arc_segments(leg, span_mm, b0: int, b1: int, step: int, reverse: bool, kappa_max_q32: int,
                  may_shorten: bool):
    """Segments for the part [b0, b1) (1/256 mm, along the schedule) of an arc leg that spans
    span_mm = (start, length) of the schedule: fine when they fit, else coarse with a fine
    remainder; the curvature linear as the leg's."""
    ramp = (leg.kappa1_per_mm - leg.kappa0_per_mm) / leg.length_mm if leg.length_mm > 0 else 0.0
    if abs(ramp) >= ARC_SLOPE_MAX_PER_MM2:
        raise UserError(f"coverage: a leg's curvature ramp of {abs(ramp):.3g} /mm² is beyond the schedule format's "
                        f"{ARC_SLOPE_MAX_PER_MM2:.3g} /mm² (a slope of 2^31 in 2^-48 /mm per 1/256 mm) (expected "
                        f"a ramp over a longer leg: {abs(leg.kappa1_per_mm - leg.kappa0_per_mm):.3g} /mm over at least "
                        f"{abs(leg.kappa1_per_mm - leg.kappa0_per_mm) / ARC_SLOPE_MAX_PER_MM2:.1f} mm)")

    def kappa_at(b):
        u = min(max((b / 256 - span_mm[0]) / span_mm[1], 0.0), 1.0)
        return leg.kappa0_per_mm + (leg.kappa1_per_mm - leg.kappa0_per_mm) * u

    def seg(ba, bb, coarse):
        units = (bb - ba) // (COARSE_RATIO if coarse else 1)
        ka, kb = kappa_at(ba), kappa_at(bb)
        slope = int(round((kb - ka) * 2**32 / units * 65536))
        if not -(1 << 31) <= slope < (1 << 31):
            return None
        a = int(round(ka * 2**32 + slope / 131072))   # half a unit of slope ahead (docs/schedule.md)
        a = max(-kappa_max_q32, min(kappa_max_q32, a))
        g = sched.Seg(units << (sched.COARSE_SHIFT if coarse else sched.FINE_SHIFT), 0, a, slope,
                      sched.FLAG_COARSE if coarse else 0, 0)
        while abs(sched.sched_value_at(g, g.len_q16)) > kappa_max_q32:      # rounding past the table's end
            slope += -1 if slope > 0 else 1
            g = sched.Seg(g.len_q16, 0, a, slope, g.flags, 0)
        return sched.Segment(units, step, a, slope, sched.KIND_ARC, reverse, coarse)

    return _chunks(b0, b1, seg, may_shorten)


def crab_candidates(rb, phi_deg: float, before, after):
    """Crab values (0.01°) near phi_deg, and for each the errors its commands — kin_crab's OCRs,
    each servo a whole 0.5 µs tick — leave against the plan's crab at phi_deg: the travel
    direction relative to the heading before the swing into it (the swing's yaw plus the
    direction the four quantised wheels give), and the heading after the swing out (the four
    servos do not move by the same amounts, so the yaw need not return). `before`/`after`:
    (plan, realized) servo angles of the steering before and after the crab. Radians."""
    robot, table = rb.robot, rb.table
    plan_in = L.swing(robot, before[0], L.crab_servo_deg(robot, phi_deg)).theta_rad[-1]
    plan_out = L.swing(robot, L.crab_servo_deg(robot, phi_deg), after[0]).theta_rad[-1]
    near = int(round(phi_deg * 100))
    lim = int(table.crab.max_cdeg)
    cand = np.arange(max(-lim, near - CRAB_SEARCH_CDEG), min(lim, near + CRAB_SEARCH_CDEG) + 1)
    direction = np.radians(crab_direction_deg(rb, cand))
    travel, heading = [], []
    for c, d in zip(cand, direction):
        crab = realized_servo_deg(rb, sched.KIND_CRAB, int(c))
        yaw_in = L.swing(robot, before[1], crab).theta_rad[-1]
        yaw_out = L.swing(robot, crab, after[1]).theta_rad[-1]
        travel.append(yaw_in + d - plan_in - math.radians(phi_deg))
        heading.append(yaw_in + yaw_out - plan_in - plan_out)
    return cand, np.array(travel), np.array(heading), float(plan_in)


def realized_servo_deg(rb, kind: int, value: int) -> np.ndarray:
    """The servo angles (4,) the firmware's commands for a value give: its OCRs (kin_lookup for
    an arc's curvature, kin_crab for a crab) read back through the servo calibration."""
    robot, table = rb.robot, rb.table
    ocr, _ = (kin_crab if kind == sched.KIND_CRAB else kin_lookup)(table, [int(value)])
    return np.array([float(kinematics.servo_deg_from_pulse_us(robot, m, (ocr[i, 0] + 1) * 0.5))
                     for i, m in enumerate(kinematics.MODULES)])


def crab_direction_deg(rb, phi_cdeg) -> np.ndarray:
    """The direction (relative to the chassis) the chassis translates at for crab values: the
    servo angles of kin_crab's OCRs, equal wheel speeds, the forward model."""
    robot, table = rb.robot, rb.table
    ocr, _ = kin_crab(table, np.atleast_1d(phi_cdeg))
    deg = np.stack([kinematics.servo_deg_from_pulse_us(robot, m, (ocr[i] + 1) * 0.5)
                    for i, m in enumerate(kinematics.MODULES)])
    vx, vy, _, _ = kinematics.forward_batch(robot.geometry, deg, np.zeros_like(deg), np.ones_like(deg))
    return np.degrees(np.arctan2(vy, vx))


def _crab_segments(leg, b0: int, b1: int, step: int, reverse: bool, may_shorten: bool, phi: int):

    def seg(ba, bb, coarse):
        units = (bb - ba) // (COARSE_RATIO if coarse else 1)
        return sched.Segment(units, step, phi, 0, sched.KIND_CRAB, reverse, coarse)
    return _chunks(b0, b1, seg, may_shorten)


def _chunks(b0: int, b1: int, make, may_shorten: bool):
    """[b0, b1) in as few segments as the units hold: one fine one when it fits; else coarse
    ones (when the slope fits them) and a fine remainder of under 1/16 mm, which the next piece
    takes instead when `may_shorten`; else equal fine ones. Returns (segments, where they end)."""
    n = b1 - b0
    if n <= FINE_MAX_U:
        return [make(b0, b1, False)], b1
    coarse_u = n // COARSE_RATIO * COARSE_RATIO
    if coarse_u == n and not may_shorten:
        coarse_u -= COARSE_RATIO                 # end with a fine segment all the same: exact
    k = math.ceil(coarse_u / (FINE_MAX_U * COARSE_RATIO))
    cuts = [b0 + (coarse_u * j // k) // COARSE_RATIO * COARSE_RATIO for j in range(k + 1)]
    coarse = [make(a, b, True) for a, b in zip(cuts[:-1], cuts[1:])]
    if all(c is not None for c in coarse):
        if cuts[-1] == b1 or may_shorten:
            return coarse, cuts[-1]
        return coarse + [make(cuts[-1], b1, False)], b1
    k = math.ceil(n / FINE_MAX_U)
    cuts = [b0 + n * j // k for j in range(k + 1)]
    out = [make(a, b, False) for a, b in zip(cuts[:-1], cuts[1:])]
    # fine segments hold any ramp below ARC_SLOPE_MAX_PER_MM2, which _arc_segments checks first
    assert all(c is not None for c in out), "a fine segment's slope beyond the format below its limit"
    return out, b1


def servo_of_value(robot, kind: int, value: int) -> np.ndarray:
    """Float-model servo angles (4,) for a segment value (ARC kappa_q32, CRAB phi in 0.01°)."""
    if kind == sched.KIND_CRAB:
        return L.crab_servo_deg(robot, value / 100.0)
    return kinematics.inverse(robot.geometry, [value / 2**32]).servo_deg[:, 0]


def settle_ticks(robot, servo_from, servo_to) -> int:
    """Ticks the servos need between a cusp and the next run: dead time + the largest change
    over the slew rate, whole ticks, + SETTLE_MARGIN_TICKS."""
    big = float(np.max(np.abs(np.asarray(servo_to) - np.asarray(servo_from))))
    t = robot.servo.dead_time_ms / 1000 + big / robot.servo.slew_deg_per_s
    n = math.ceil(t * TICK_HZ - 1e-9) + SETTLE_MARGIN_TICKS
    if n > 255:
        raise UserError(f"{robot.path}: servo.slew_deg_per_s: a cusp's swing takes {t:.2f} s (got more than "
                        f"255 ticks; expected a servo fast enough for the schedule format's settle byte)")
    return max(1, n)


def encode_legs(rb, legs, cruise_mm_s: float):
    """Format-2 segments for a sequence of legs (speeds from speed_pieces), and the legs' ends
    along the plan and along the schedule (mm, from 0): where they differ, the schedule asks the
    wheels for more than the plan's length (steering_speed_factor)."""
    return _segments(rb, legs, speed_pieces(rb, legs, cruise_mm_s))


def steering_speed_factor(rb, kind: int, value: int) -> float:
    """Chassis speed per wheel speed for a steering the firmware holds: the forward model at the
    servo angles its commands give (realized_servo_deg), all wheels at one speed: straight
    ahead (kappa 0) and crabs. Each servo's whole-tick pulse leaves the wheels a few hundredths of
    a degree from parallel, and wheels that are not parallel scrub: at the paper robot's straight
    ahead (±0.015° toe) the chassis makes 99.93 % of the wheels' travel. Arcs with a curvature
    (unequal wheel speeds, the tables' domain) are taken at 1."""
    robot = rb.robot
    if kind == sched.KIND_ARC and value != 0:
        return 1.0
    key = (L._robot_key(robot), kind, int(value))
    if key not in _FACTORS:
        deg = realized_servo_deg(rb, kind, value)[:, None]
        vx, vy, _, _ = kinematics.forward_batch(robot.geometry, deg, np.zeros_like(deg), np.ones_like(deg))
        _FACTORS[key] = float(np.hypot(vx[0], vy[0]))
    return _FACTORS[key]


_FACTORS: dict = {}



def _crab_values(rb, legs) -> dict:
    """Each crab run's value (its legs share it; crab_candidates), from the steering the run before
    it ends with (straight ahead at the start) and the one after it starts with (straight ahead
    at the end: the firmware straightens the servos). The choice weighs the sideways error it
    leaves: a heading error over everything that follows, a direction error over the crab —
    diffused, the error each crab leaves in the plane carried into the next one's choice, so the
    quantisation's errors cancel instead of adding up over the rows."""
    robot, table = rb.robot, rb.table
    kmax = int(table.kappa_max_q32)

    def steering(leg, at, value=None):
        if leg is None:
            return L.straight_servo_deg(robot), realized_servo_deg(rb, sched.KIND_ARC, 0)
        if leg.kind == "crab":
            return L.crab_servo_deg(robot, leg.phi_deg), realized_servo_deg(rb, sched.KIND_CRAB, value)
        k = leg.kappa0_per_mm if at == "start" else leg.kappa1_per_mm
        return (L.leg_servo_deg(robot, leg, at),
                realized_servo_deg(rb, sched.KIND_ARC, max(-kmax, min(kmax, _value_q32(k)))))

    runs = runs_of(robot, legs)
    if _chained(legs, runs):
        return _chained_crab_values(rb, legs, runs)
    lengths = [sum(legs[i].length_mm for i in run) for run in runs]
    heading_before = [0.0] + [p[2] for p in L.simulate(robot, legs).leg_end_pose]   # swings included
    out: dict = {}
    carried = np.zeros(2)               # the sideways error the crabs so far leave, plan frame (mm)
    for r, run in enumerate(runs):
        first = legs[run[0]]
        if first.kind != "crab":
            continue
        prev = legs[runs[r - 1][-1]] if r else None
        nxt = legs[runs[r + 1][0]] if r + 1 < len(runs) else None
        if nxt is not None and nxt.kind == "crab":
            nxt = None          # crab to crab: judged against straight ahead (its own value is not known yet)
        cand, travel, heading, yaw_in = crab_candidates(rb, first.phi_deg,
                                                        steering(prev, "end", out.get(id(prev))),
                                                        steering(nxt, "start"))
        w = heading_before[run[0]] + yaw_in + math.radians(first.phi_deg) + (math.pi if first.reverse else 0.0)
        step = lengths[r] * np.stack([np.cos(w + travel) - math.cos(w), np.sin(w + travel) - math.sin(w)], axis=1)
        cost = np.hypot(*(carried + step).T) + np.abs(heading) * sum(lengths[r + 1:])
        best = np.flatnonzero(cost <= cost.min() + 1e-9)
        k = best[np.argmin(np.abs(cand[best] - first.phi_deg * 100))]
        carried = carried + step[k]
        for i in run:
            out[id(legs[i])] = int(cand[k])
    return out


class CrabValues(dict):
    """Crab values by leg (id), and `stretch`: the factor each crab pair's leg is stretched by."""
    stretch: dict = {}


# ---- crab pairs: crab runs one after the other -------------------------------------------------------
PAIR_SEARCH_CDEG = 5            # a pair's values are chosen together: this far either side of each
PAIR_MAX_STRETCH = 0.01         # a pair's lengths may change by this share to end where the plan does


def _chained(legs, runs) -> bool:
    """A plan of straights and crabs with a crab run right after another (crab pairs)."""
    if any(lg.kind == "arc" and not lg.straight for lg in legs):
        return False
    kinds = [legs[run[0]].kind for run in runs]
    return any(a == b == "crab" for a, b in zip(kinds, kinds[1:]))


def _compose(pose, d):
    """pose (x, y, theta) followed by a displacement d (dx, dy, dtheta) in pose's frame."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return (pose[0] + c * d[0] - s * d[1], pose[1] + s * d[0] + c * d[1], pose[2] + d[2])


def _chained_crab_values(rb, legs, runs):
    """Crab values for a plan with crab pairs (CrabValues: with the length each crab run is
    stretched by).

    A crab that follows a crab swings from one crab's commands straight into the other's, so
    the yaw each leaves is not that of a swing back to straight ahead: the plan's pose and the
    pose the firmware's commands give (realized_servo_deg, crab_direction_deg, the swings from
    realized angle to realized angle) are carried side by side over the whole plan, straights
    included, where a heading error drifts the rows sideways. Two crabs in a row are chosen
    together among each one's neighbours, their lengths solved (within PAIR_MAX_STRETCH) so that
    the pair ends where the plan does, whatever error came before; of those the pair whose
    heading error, added to the one carried, leaves the least drift over the straights up to the
    next crab. A crab on its own takes the value whose end error, position and that drift, is
    the least (the carried errors diffused as in _crab_values)."""
    robot, table = rb.robot, rb.table
    straight_plan = L.straight_servo_deg(robot)
    straight_real = realized_servo_deg(rb, sched.KIND_ARC, 0)
    real_cache: dict = {}
    swing_cache: dict = {}
    dir_cache: dict = {}

    def real(value):                       # None: straight ahead
        if value not in real_cache:
            real_cache[value] = straight_real if value is None else \
                realized_servo_deg(rb, sched.KIND_CRAB, int(value))
        return real_cache[value]

    def direction(value):
        if value not in dir_cache:
            dir_cache[value] = math.radians(float(crab_direction_deg(rb, [int(value)])[0]))
        return dir_cache[value]

    def swing_d(key_from, key_to, a, b):
        key = (key_from, key_to)
        if key not in swing_cache:
            sw = L.swing(robot, a, b)
            swing_cache[key] = (float(sw.x_mm[-1]), float(sw.y_mm[-1]), float(sw.theta_rad[-1]))
        return swing_cache[key]

    def plan_swing(phi_from, phi_to):       # None: straight ahead
        a = straight_plan if phi_from is None else L.crab_servo_deg(robot, phi_from)
        b = straight_plan if phi_to is None else L.crab_servo_deg(robot, phi_to)
        return swing_d(("p", phi_from), ("p", phi_to), a, b)

    def real_swing(v_from, v_to):
        return swing_d(("r", v_from), ("r", v_to), real(v_from), real(v_to))

    def move(pose, length, angle):
        return (pose[0] + length * math.cos(angle), pose[1] + length * math.sin(angle), pose[2])

    kinds = [legs[run[0]].kind for run in runs]
    lengths = [sum(legs[i].length_mm for i in run) for run in runs]
    # the straights after each run up to the next crab: the lever of a heading error
    lever = [0.0] * len(runs)
    acc = 0.0
    for r in range(len(runs) - 1, -1, -1):
        lever[r] = acc
        acc = 0.0 if kinds[r] == "crab" else acc + lengths[r]
    values = CrabValues()
    stretch: dict = {}
    values.stretch = stretch
    plan_pose = real_pose = (0.0, 0.0, 0.0)
    plan_at, real_at = None, None           # the steering held: a crab's phi / value, None straight
    r = 0
    while r < len(runs):
        if kinds[r] != "crab":
            plan_pose = _compose(plan_pose, plan_swing(plan_at, None))
            real_pose = _compose(real_pose, real_swing(real_at, None))
            plan_at = real_at = None
            sign = -1.0 if legs[runs[r][0]].reverse else 1.0
            plan_pose = move(plan_pose, sign * lengths[r], plan_pose[2])
            real_pose = move(real_pose, sign * lengths[r], real_pose[2])
            r += 1
            continue
        pair = r + 1 < len(runs) and kinds[r + 1] == "crab"
        chunk = [r, r + 1] if pair else [r]
        last = chunk[-1] + 1 >= len(runs) or kinds[chunk[-1] + 1] != "crab"
        legs0 = [legs[runs[k][0]] for k in chunk]
        # the plan's poses over the chunk
        p = plan_pose
        p_at = plan_at
        plan_dirs = []
        for k, lg in zip(chunk, legs0):
            p = _compose(p, plan_swing(p_at, lg.phi_deg))
            p_at = lg.phi_deg
            ang = p[2] + math.radians(lg.phi_deg) + (math.pi if lg.reverse else 0.0)
            p = move(p, lengths[k], ang)
            if k == chunk[0]:
                plan_mid = p
        plan_end = _compose(p, plan_swing(p_at, None)) if last else p
        search = PAIR_SEARCH_CDEG if pair else CRAB_SEARCH_CDEG
        lim = int(table.crab.max_cdeg)
        cands = []
        for lg in legs0:
            near = int(round(lg.phi_deg * 100))
            cands.append(range(max(-lim, near - search), min(lim, near + search) + 1))
        best = None
        lever_end = lever[chunk[-1]]
        combos = ([(a, b) for a in cands[0] for b in cands[1]] if pair else [(a,) for a in cands[0]])
        for combo in combos:
            q, at = real_pose, real_at
            dirs = []
            for k, lg, v in zip(chunk, legs0, combo):
                q = _compose(q, real_swing(at, v))
                at = v
                dirs.append(q[2] + direction(v) + (math.pi if lg.reverse else 0.0))
                q = move(q, lengths[k], dirs[-1])
                if len(dirs) == 1:
                    mid = q
            end = _compose(q, real_swing(at, None)) if last else q
            lens = [lengths[k] for k in chunk]
            if pair:        # solve the two lengths for the plan's end point
                ex, ey = plan_end[0] - end[0], plan_end[1] - end[1]
                u = [(math.cos(d), math.sin(d)) for d in dirs]
                det = u[0][0] * u[1][1] - u[0][1] * u[1][0]
                if abs(det) > 1e-6:
                    d1 = (ex * u[1][1] - ey * u[1][0]) / det
                    d2 = (u[0][0] * ey - u[0][1] * ex) / det
                    if abs(d1) <= PAIR_MAX_STRETCH * lens[0] and abs(d2) <= PAIR_MAX_STRETCH * lens[1]:
                        lens = [lens[0] + d1, lens[1] + d2]
                        end = (end[0] + d1 * u[0][0] + d2 * u[1][0], end[1] + d1 * u[0][1] + d2 * u[1][1], end[2])
                        mid = (mid[0] + d1 * u[0][0], mid[1] + d1 * u[0][1], mid[2])
            h = end[2] - plan_end[2]
            # the pair's corner counts as much as its end: the replay is compared all along
            err = math.hypot(end[0] - plan_end[0], end[1] - plan_end[1])
            if pair:
                err = max(err, math.hypot(mid[0] - plan_mid[0], mid[1] - plan_mid[1]))
            cost = err + abs(h) * lever_end
            off = sum(abs(v - lg.phi_deg * 100) for v, lg in zip(combo, legs0))
            key = (round(cost, 9), off)
            if best is None or key < best[0]:
                best = (key, combo, lens, end, at)
        _, combo, lens, end, at = best
        for k, v, ln in zip(chunk, combo, lens):
            for i in runs[k]:
                values[id(legs[i])] = int(v)
                stretch[id(legs[i])] = ln / lengths[k]
        plan_pose, real_pose = plan_end, end
        plan_at, real_at = (None, None) if last else (legs0[-1].phi_deg, at)
        r = chunk[-1] + 1
    return values


def _segments(rb, legs, pieces):
    robot, table = rb.robot, rb.table
    kmax = int(table.kappa_max_q32)
    starts = np.concatenate([[0.0], np.cumsum([lg.length_mm for lg in legs])])
    run_of = {i: r for r, run in enumerate(runs_of(robot, legs)) for i in run}
    crab_value = _crab_values(rb, legs)
    stretch = getattr(crab_value, "stretch", {})
    # along the schedule each constant steering's leg is longer by its scrub (steering_speed_factor),
    # and a crab pair's by what makes it end where the plan does (_chained_crab_values)
    factor = [steering_speed_factor(rb, sched.KIND_CRAB, crab_value[id(lg)]) / stretch.get(id(lg), 1.0)
              if lg.kind == "crab" else
              steering_speed_factor(rb, sched.KIND_ARC, 0) if lg.straight else 1.0 for lg in legs]
    sched_starts = np.concatenate([[0.0], np.cumsum([lg.length_mm / f for lg, f in zip(legs, factor)])])
    segs: list[sched.Segment] = []
    run_ends: list[int] = []             # index of each run's last segment
    b_prev = 0
    for n, p in enumerate(pieces):
        leg = legs[p.leg]
        span = (float(sched_starts[p.leg]), float(sched_starts[p.leg + 1] - sched_starts[p.leg]))
        b1 = int(round((span[0] + (p.s1_mm - starts[p.leg]) / factor[p.leg]) * 256))
        if b1 <= b_prev:
            continue                      # nothing left after rounding
        last_of_run = n + 1 == len(pieces) or run_of[pieces[n + 1].leg] != run_of[p.leg]
        # within a run the next piece may start up to 1/16 mm early (a coarse segment's unit)
        made, b_prev = (_crab_segments(leg, b_prev, b1, p.step_q12, leg.reverse, not last_of_run,
                                       crab_value[id(leg)])
                        if leg.kind == "crab" else
                        _arc_segments(leg, span, b_prev, b1, p.step_q12, leg.reverse, kmax, not last_of_run))
        segs.extend(made)
        if last_of_run:
            run_ends.append(len(segs) - 1)
    # a cusp at each run's end but the last, with the settle its swing needs
    for r, i in enumerate(run_ends[:-1]):
        a, b = segs[i], segs[i + 1]
        end_value = a.a if a.kind == sched.KIND_CRAB else sched.sched_value_at(sched.sched_decode(a.pack()),
                                                                                  a.length_q16)
        servo_from, servo_to = servo_of_value(robot, a.kind, end_value), servo_of_value(robot, b.kind, b.a)
        n = settle_ticks(robot, servo_from, servo_to)
        if robot.imu is not None and b.kind == sched.KIND_ARC and np.max(np.abs(servo_to - servo_from)) > 0.01:
            # the heading hold's arc law acts once the wheels roll, on a gyro heading that shows
            # the swing's last ticks GYRO_LAG_TICKS late: the wheels wait for it, or the first
            # ticks would steer against a yaw the swing has already given (a 2 mm jerk aside)
            n = min(255, n + GYRO_LAG_TICKS)
        segs[i] = sched.Segment(a.length_u, a.step_q12, a.a, a.b, a.kind, a.reverse, a.coarse, True, n)
    return segs, starts, sched_starts


# ---- compact images: a cell's alike rows as one REPEAT record ------------------------------------------
COMPACT_MAX_PERIOD = 40         # segments a REPEAT's period may span (a row pair is 14 for crab rows)
# ...or more where the rows are long: a row's run is a segment per 4.1 m (the format's longest)
# and its creep end, so a pair of 60 m rows and their shifts is 44 segments; the period then
# holds two of the longest runs and this many segments of each shift (the back-off, a crab
# pair with their creep ends, the re-cover: 6, and slack).
COMPACT_SHIFT_SEGMENTS = 8
COMPACT_LENGTH_TOL_U = 16       # 1/256 mm: how far a repeated segment's length may be from the period's
# A crab's value may differ by this much from the period's: the quantisation's error diffusion
# (_crab_values) alternates neighbouring values, which a REPEAT cannot; its passes drive the
# period's value, and the replay says what that costs (one quantum: 1.2 mm in a 4 x 3 m room).
COMPACT_CRAB_TOL_CDEG = 4
# A crab's length likewise: a crab pair's lengths are solved per pass to end where the plan does
# (_chained_crab_values), a few tenths of a mm apart; the passes drive the mean.
COMPACT_CRAB_LENGTH_TOL_U = 128
COMPACT_EXTRA_DEVIATION_MM = 2.0   # a compact image's replay further from the plan than the plain
                                   # one's by more than this: the plain image


def _alike(a: sched.Segment, b: sched.Segment, tol_u: int, crab_tol_cdeg: int = 0) -> bool:
    """b may be driven as a: the same record but for a length within tol_u fine units (and a
    crab's value within crab_tol_cdeg)."""
    if (a.kind, a.reverse, a.coarse, a.cusp, a.settle, a.step_q12, a.b) != \
            (b.kind, b.reverse, b.coarse, b.cusp, b.settle, b.step_q12, b.b):
        return False
    if a.a != b.a and not (a.kind == sched.KIND_CRAB and abs(a.a - b.a) <= crab_tol_cdeg):
        return False
    if a.kind == sched.KIND_CRAB and crab_tol_cdeg:
        tol_u = max(tol_u, COMPACT_CRAB_LENGTH_TOL_U)
    return abs(a.length_u - b.length_u) * (COARSE_RATIO if a.coarse else 1) <= tol_u


def compact_period(segments) -> int:
    """The longest period compact_records looks for in `segments`: COMPACT_MAX_PERIOD, or two
    of their longest runs (cusp to cusp) and two shifts' COMPACT_SHIFT_SEGMENTS where that is
    more (rows over about 45 m)."""
    longest = run = 0
    for g in segments:
        run += 1
        if g.cusp:
            longest, run = max(longest, run), 0
    return max(COMPACT_MAX_PERIOD, 2 * (max(longest, run) + COMPACT_SHIFT_SEGMENTS))


def compact_records(segments, tol_u: int = COMPACT_LENGTH_TOL_U, max_period: int | None = None,
                    crab_tol_cdeg: int = 0):
    """Records for a sequence of segments: where a period of segments ending with a cusp comes
    again (K more times) with every record alike (_alike: the same kind, speed, steering, cusp
    and settle; lengths within tol_u), the period once — each length the mean of its passes,
    so the rows' ends do not creep — and a REPEAT record. Greedy, left to right, the period that
    saves most records at each place. Everything else stays as it is; with no repeat at all the
    result is `segments` itself. max_period: the longest period (None: compact_period's)."""
    segs = list(segments)
    max_period = compact_period(segs) if max_period is None else max_period
    out: list[sched.Segment] = []
    i, n = 0, len(segs)
    while i < n:
        best = (0, 0, 0)                    # (records saved, period, passes)
        for p in range(1, min(max_period, (n - i) // 2) + 1):
            if not segs[i + p - 1].cusp:
                continue
            k = 0
            while i + (k + 2) * p <= n and all(_alike(segs[i + j], segs[i + (k + 1) * p + j], tol_u,
                                                      crab_tol_cdeg) for j in range(p)):
                k += 1
            if k and k * p - 1 > best[0]:
                best = (k * p - 1, p, min(k, 0xFFFF))
        saved, p, k = best
        if saved <= 0:
            out.append(segs[i])
            i += 1
            continue
        for j in range(p):
            g = segs[i + j]
            mean = round(sum(segs[i + m * p + j].length_u for m in range(k + 1)) / (k + 1))
            out.append(sched.Segment(mean, g.step_q12, g.a, g.b, g.kind, g.reverse, g.coarse, g.cusp, g.settle))
        out.append(sched.repeat(p, k))
        i += (k + 1) * p
    return out if len(out) < len(segs) else segs


def _encode_image(robot, segments, ticks: int) -> bytes:
    try:
        return sched.encode(segments, board.accel_step_q16(robot), ticks, robot.drive.max_speed_mm_s,
                            robot.motor.max_wheel_speed_mm_s, identity.plan_hash(robot), robot.name)
    except sched.FormatRangeError as e:
        raise UserError(f"coverage: the plan leaves the schedule format's range ({e}; expected a smaller room)") \
            from None


# ---- the replay ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LegsReplay:
    """The twin's run of an image: per tick what it commanded, and the chassis poses (tick
    boundaries while driving, the swings' samples at the cusps) with their s."""
    value: np.ndarray           # per tick
    flags: np.ndarray
    ds_q16: np.ndarray
    ticks: int                  # settle ticks included (the start's too)
    trajectory: L.Trajectory    # poses, servo angles and s of the replayed motion
    theta_after_rad: np.ndarray | None = None   # per tick: the heading after it (NaN: not driven)

    @property
    def x_mm(self):
        return self.trajectory.x_mm

    @property
    def y_mm(self):
        return self.trajectory.y_mm

    @property
    def kappa_q32(self) -> np.ndarray:
        return np.where((self.flags & sched.KIND_MASK) == sched.KIND_ARC, self.value, 0)


def _drive_run(rb, kind, reverse, values, ds_mm, start_value, pose):
    """Poses (x, y, theta) and servo angles at the tick boundaries of one run from `pose` (A,
    the servos already at start_value): an arc run as legs' motion model drives an arc (A slides
    sideways by the swing offset as kappa changes; reverse: the forward motion seen from a
    frame turned by pi, curvature -kappa), a crab run as a translation at theta plus the
    direction its servo commands give (crab_direction_deg); straight and crab ticks make their
    steering's share of the wheels' travel (steering_speed_factor)."""
    robot = rb.robot
    n = len(ds_mm)
    u, inv = np.unique(np.asarray(values), return_inverse=True)
    ds_mm = ds_mm * np.array([steering_speed_factor(rb, kind, int(v)) for v in u])[inv]
    if kind == sched.KIND_CRAB:
        d = pose[2] + np.radians(crab_direction_deg(rb, u)[inv]) + (math.pi if reverse else 0.0)
        x = pose[0] + np.concatenate([[0.0], np.cumsum(ds_mm * np.cos(d))])
        y = pose[1] + np.concatenate([[0.0], np.cumsum(ds_mm * np.sin(d))])
        servo = L.crab_servo_deg(robot, 0.0)[:, None] + np.concatenate([[start_value], values])[None, :] / 100.0
        return x, y, np.full(n + 1, pose[2]), servo
    lim = L.limits_for(robot)
    sign = -1.0 if reverse else 1.0
    k_step = np.asarray(values, dtype=float) / 2**32
    # at a tick boundary the servos are between the two ticks' values (each is read mid-step)
    k_nodes = np.concatenate([[start_value / 2**32], (k_step[:-1] + k_step[1:]) / 2, k_step[-1:]])
    th_r0 = pose[2] + (math.pi if reverse else 0.0)
    y0 = float(lim.swing_offset_mm(sign * k_nodes[0]))
    v0 = (pose[0] + math.sin(th_r0) * y0, pose[1] - math.cos(th_r0) * y0, th_r0)
    ax, ay = chassis_path(ds_mm, sign * k_step, sign * k_nodes, v0, lim)
    th = th_r0 + np.concatenate([[0.0], np.cumsum(sign * k_step * ds_mm)]) - (math.pi if reverse else 0.0)
    servo = kinematics.inverse(robot.geometry, k_nodes).servo_deg
    return ax, ay, th, servo


def replay_legs(rb, image: bytes, pose0, lead_q8: int = 128) -> LegsReplay:
    """Step the bit-exact executor from the run's start and drive every tick (module doc)."""
    robot = rb.robot
    ex = sched.Sched(image)
    ex.start(0)                    # the start's settle is the swing below, from straight ahead
    values, flags, ds, states = [], [], [], []
    start_value = sched.sched_value_at(ex.seg, 0)
    while True:
        state, out = ex.tick(lead_q8)
        values.append(out.a)
        flags.append(out.flags)
        ds.append(out.ds_q16)
        states.append(state)
        if state == sched.END:
            break
    values, flags, ds, states = (np.array(a, dtype=np.int64) for a in (values, flags, ds, states))
    # runs: driven ticks up to the one that reaches a cusp (its state SETTLE) or the end
    ends = np.flatnonzero((states == sched.SETTLE) & (ds > 0) | (states == sched.END))
    pose = tuple(float(v) for v in pose0)
    servo = realized_servo_deg(rb, sched.KIND_ARC, 0)
    xs, ys, ths, svs, ss, seg_of = [[pose[0]]], [[pose[1]]], [[pose[2]]], [servo[:, None]], [[0.0]], [[0]]
    s_done = 0.0
    i0 = 0
    theta_after = np.full(len(values), np.nan)
    for e in ends:
        drive = np.arange(i0, e + 1)
        drive = drive[ds[drive] > 0]            # not the settle ticks before it
        kind = int(flags[drive[0]] & sched.KIND_MASK)
        reverse = bool(flags[drive[0]] & sched.FLAG_REVERSE)
        target = realized_servo_deg(rb, kind, start_value)
        sw = L.swing(robot, servo, target, pose)
        if len(sw.t_s) > 1:
            xs.append(sw.x_mm[1:]); ys.append(sw.y_mm[1:]); ths.append(sw.theta_rad[1:])
            svs.append(sw.servo_deg[:, 1:]); ss.append(np.full(len(sw.t_s) - 1, s_done))
            seg_of.append(np.full(len(sw.t_s) - 1, drive[0]))
            pose = (float(sw.x_mm[-1]), float(sw.y_mm[-1]), float(sw.theta_rad[-1]))
        h = ds[drive] / 65536.0
        x, y, th, sv = _drive_run(rb, kind, reverse, values[drive], h, start_value, pose)
        xs.append(x[1:]); ys.append(y[1:]); ths.append(th[1:]); svs.append(sv[:, 1:])
        theta_after[drive] = th[1:]
        ss.append(s_done + np.cumsum(h)); seg_of.append(drive)
        s_done += float(np.sum(h))
        pose = (float(x[-1]), float(y[-1]), float(th[-1]))
        servo = realized_servo_deg(rb, kind, int(values[drive[-1]]))
        i0 = e + 1
        if i0 < len(values):           # the next run's start: what its settle ticks command
            start_value = int(values[i0])
    # at its end the firmware steers straight again
    sw = L.swing(robot, servo, realized_servo_deg(rb, sched.KIND_ARC, 0), pose)
    if len(sw.t_s) > 1:
        xs.append(sw.x_mm[1:]); ys.append(sw.y_mm[1:]); ths.append(sw.theta_rad[1:])
        svs.append(sw.servo_deg[:, 1:]); ss.append(np.full(len(sw.t_s) - 1, s_done))
        seg_of.append(np.full(len(sw.t_s) - 1, len(values) - 1))
    cat = lambda parts: np.concatenate([np.asarray(p, dtype=float) for p in parts])   # noqa: E731
    traj = L.Trajectory(cat(xs), cat(ys), cat(ths), np.concatenate(svs, axis=1),
                        np.concatenate([np.asarray(p, dtype=int) for p in seg_of]), (), (), len(ends) - 1,
                        s_done, len(values) / TICK_HZ, cat(ss))
    return LegsReplay(values, flags, ds, len(values), traj, theta_after)


def plan_headings_cdeg(records, image: bytes, rep: LegsReplay, pose0) -> dict[int, list[int]]:
    """Per crab record of `image` (replayed: rep), the replay's chassis heading on each pass driven (0.01 deg from pose0's,
    counter-clockwise, not wrapped): the plan's heading once the swing into the crab is over,
    which is what the crab holds (its wheels are parallel and do not turn the chassis)."""
    rec_of = []                     # the record of each segment driven, in order (REPEATs expanded)
    since = []
    for r, g in enumerate(records):
        if g.is_repeat:
            rec_of.extend(since[-g.period:] * g.passes)
            since = []
        else:
            rec_of.append(r)
            since.append(r)
    ex = sched.Sched(image)
    ex.start(0)
    seg_at = []                     # per tick: the driven segment it started in
    while True:
        seg_at.append(ex.index)
        state, _ = ex.tick(128)
        if state == sched.END:
            break
    out: dict[int, list[int]] = {}
    seen = set()
    for t, (flags, ds) in enumerate(zip(rep.flags, rep.ds_q16)):
        if flags & sched.KIND_MASK != sched.KIND_CRAB or ds <= 0:
            continue
        n = seg_at[t]
        if n in seen:
            continue
        seen.add(n)
        theta = float(rep.theta_after_rad[t]) - float(pose0[2])
        out.setdefault(rec_of[n], []).append(int(round(math.degrees(theta) * 100)))
    return out


def with_plan_headings(records, image: bytes, rep: LegsReplay, pose0):
    """The records with each crab's plan heading (HEADING flag, b in 0.01 deg from the start): a
    record driven on several passes (a REPEAT) carries its first pass's (the rows' ends are held
    where the plan has them, so the passes agree: to the 0.01 deg in the rooms measured)."""
    headings = plan_headings_cdeg(records, image, rep, pose0)
    return [sched.Segment(g.length_u, g.step_q12, g.a, headings[r][0], g.kind, g.reverse, g.coarse, g.cusp,
                          g.settle, True) if r in headings else g for r, g in enumerate(records)]


def with_end_swing(robot, traj: L.Trajectory) -> L.Trajectory:
    """A planned trajectory followed by the firmware's straightening of the servos at the end."""
    sw = L.swing(robot, traj.end_servo_deg, L.straight_servo_deg(robot), traj.end_pose)
    if len(sw.t_s) < 2:
        return traj
    n = len(sw.t_s) - 1
    return L.Trajectory(np.concatenate([traj.x_mm, sw.x_mm[1:]]), np.concatenate([traj.y_mm, sw.y_mm[1:]]),
                        np.concatenate([traj.theta_rad, sw.theta_rad[1:]]),
                        np.concatenate([traj.servo_deg, sw.servo_deg[:, 1:]], axis=1),
                        np.concatenate([traj.leg, np.full(n, traj.leg[-1])]), traj.leg_end_pose, traj.legs,
                        traj.cusps, traj.length_mm, traj.time_s, np.concatenate([traj.s_mm, np.full(n, traj.s_mm[-1])]))


# ---- the schedule of a room --------------------------------------------------------------------------
@dataclass(frozen=True)
class RoomPath:
    """What the schedule's banners and messages say of the plan's source."""
    description: str
    option: str
    pose0: tuple
    length_mm: float


@dataclass(frozen=True)
class LegsPlan:
    """The plan of a legs schedule as render_schedule reads a planner.Plan: no planner, no
    infeasible stretch (legs keep the limits by construction)."""
    planner: str
    limits: object
    length_mm: float
    stretches: tuple = ()
    rejoins: tuple = ()
    infeasible_mm: float = 0.0
    departure_mm: float = 0.0


@dataclass(frozen=True)
class CoverSchedule(S.ScheduleFigures):
    """A room's coverage plan as a schedule: what render_schedule, `omnigen sim` and the
    reports need. `base` is the spiral's schedule.Schedule (None for legs)."""
    robot: object
    room: object
    cover: object                       # coverage.CoveragePlan
    path: RoomPath
    plan: object                        # LegsPlan, or the spiral's planner.Plan
    speed_mm_s: float
    tolerance_mm: float | None          # the spiral's fit; None: legs, encoded exactly
    segments: tuple
    image: bytes
    replay: object = field(repr=False)  # LegsReplay, or the spiral's schedule.Replay
    deviation_mm: np.ndarray = field(repr=False)
    segment_s_mm: np.ndarray = field(repr=False)
    reference: L.Trajectory = field(repr=False)   # the planned chassis path by s (swings included)
    base: object = None
    s_map: tuple | None = field(default=None, repr=False)   # legs' ends along (the schedule, the plan)
    records: tuple | None = field(default=None, repr=False)  # the image's records (REPEATs); None: `segments`

    @property
    def image_records(self) -> tuple:
        """What the image holds: `segments`, or fewer records with REPEATs among them."""
        return self.records if self.records is not None else self.segments

    @property
    def repeats(self) -> int:
        return sum(1 for r in self.image_records if r.is_repeat)

    def plan_s_mm(self, s_mm):
        """Positions along the schedule as positions along the plan (a straight or a crab leg is
        longer in the schedule by its scrub: steering_speed_factor)."""
        return np.asarray(s_mm, dtype=float) if self.s_map is None else np.interp(s_mm, *self.s_map)


    @property
    def cusps(self) -> int:
        return sum(1 for seg in self.segments if seg.cusp)

    @property
    def pose0(self) -> tuple:
        return self.path.pose0

    @property
    def tail_frames(self) -> int:
        """Frames a simulation looks at after the run's end: the servos' straightening."""
        return settle_ticks(self.robot, self.cover.trajectory.end_servo_deg, L.straight_servo_deg(self.robot)) + 2

    def compare_driven(self, robot, sched_, cmds, kappa_q32, servo_model, source, stops, trace=None,
                       finished=True, servo_deg=None, true=None, t0_s: float = 0.0):
        """omnigen.run.sim's comparison for this schedule (sim._comparison): compare_driven below."""
        return compare_driven(robot, self, cmds, servo_model, source, stops, trace, finished, servo_deg, true, t0_s)

    def report(self) -> dict:
        """`omnigen schedule --json` with a room: the schedule's keys, and the plan's coverage."""
        c = self.cover.coverage
        return {"planner": self.plan.planner, "segments": len(self.segments), "bytes": len(self.image),
                "records": len(self.image_records), "repeats": self.repeats,
                "length_mm": round(self.length_mm, 3), "duration_s": round(self.duration_s, 3),
                "max_deviation_mm": round(float(np.max(self.deviation_mm)), 4),
                "rms_deviation_mm": round(float(np.sqrt(np.mean(self.deviation_mm ** 2))), 4),
                "infeasible_mm": round(self.plan.infeasible_mm, 3), "departure_mm": round(self.plan.departure_mm, 3),
                "strategy": self.cover.strategy, "coverage_pct": round(c.coverage_pct, 2),
                "collision_mm2": round(c.collision_mm2, 3), "cusps": self.cusps,
                **({"hull_coverage_pct": round(c.hull_coverage_pct, 2)} if c.hull_coverage_pct is not None else {}),
                **(self.cover.reach.summary(c.covering) if self.cover.reach is not None else {}),
                **({"row_directions_deg": list(self.cover.directions)} if self.cover.directions else {})}


def reference_of_plan(robot, cover) -> L.Trajectory:
    """The planned chassis path with its s, the firmware's straightening at the end included.
    Legs: legs.simulate; the spiral: the track plan's chassis path from the start pose (servos
    straight) to the end, where straightening slides A back by the swing offset."""
    if cover.legs:
        return with_end_swing(robot, L.simulate(robot, cover.legs, cover.pose0))
    pl = cover.plan
    x0, y0, th0 = pl.ideal.pose0
    th, back = pl.heading_rad[-1], float(pl.limits.swing_offset_mm(pl.kappa_per_mm[-1]))
    x = np.concatenate([[x0], pl.chassis_x_mm, [pl.chassis_x_mm[-1] + math.sin(th) * back]])
    y = np.concatenate([[y0], pl.chassis_y_mm, [pl.chassis_y_mm[-1] - math.cos(th) * back]])
    k = np.concatenate([[0.0], pl.kappa_per_mm, [0.0]])
    servo = kinematics.inverse(robot.geometry, k).servo_deg
    s = np.concatenate([[0.0], pl.s_mm, [pl.s_mm[-1]]])
    th_all = np.concatenate([[th0], pl.heading_rad, [th]])
    return L.Trajectory(x, y, th_all, servo, np.zeros(len(x), dtype=int), (), (), 0, pl.length_mm,
                        cover.time_s, s)


def run_split_mm(rb, cruise_mm_s: float) -> float | None:
    """The length above which a run of straights or crabs ends in a creep segment of its own
    (speed_pieces: the ramp down from its cap, and MIN_PIECE_MM); None where a run's cap is the
    creep speed itself (one segment whatever its length)."""
    robot = rb.robot
    creep_q12 = max(1, step_q12_floor(creep_speed_mm_s(robot, cruise_mm_s)))
    caps = [leg_step_q12(rb, leg, cruise_mm_s) for leg in (L.arc(1000.0), L.crab(1000.0, L.crab_range_deg(robot)[1]))]
    if min(caps) <= creep_q12:
        return None
    return braking_mm(_speed_mm_s(max(caps)), _speed_mm_s(creep_q12), robot.drive.accel_mm_s2) + MIN_PIECE_MM


def cover_schedule_for(robot, room, strategy: str = "best", speed_mm_s: float | None = None,
                       tolerance_mm: float | None = None, table=None, compact: str = "auto",
                       crab_tol_cdeg: int | None = None, cell_directions: str = "auto",
                       plan_headings: bool | None = None) -> CoverSchedule:
    """Plan a room's coverage (coverage.plan) and make it a schedule. UserError on bad input.
    compact: alike rows as REPEAT records (compact_records): "auto" when the plain image does
    not fit the EEPROM's schedule area, "always", "never". cell_directions: coverage.plan's.
    plan_headings: each crab record carries the plan's heading (None: when the robot has [imu])."""
    if strategy not in (*coverage.STRATEGIES, "best"):
        raise UserError(f"--coverage: unknown strategy (got {strategy!r}; expected one of "
                        f"{', '.join(coverage.STRATEGIES)}, best)")
    speed = check_speed(robot, speed_mm_s)
    if tolerance_mm is not None:    # legs are encoded exactly, but a bad value is still refused
        S.check_tolerance(tolerance_mm)
    rb = compiled(robot, table)
    table = rb.table
    if compact not in COMPACT_CHOICES:
        raise UserError(f"--compact: unknown choice (got {compact!r}; expected one of {', '.join(COMPACT_CHOICES)})")
    # written out only, a floor's rows may already be over the format's size: refused before planning
    # the rest (compact images have no such bound: REPEAT records hold alike rows once)
    size = {"plain_image_bytes": sched.MAX_IMAGE_BYTES, "run_split_mm": run_split_mm(rb, speed)} \
        if compact == "never" else {}
    cover = coverage.plan(room, robot, strategy, cell_directions=cell_directions, **size)
    what = f"{cover.strategy} coverage of {room.name}"
    if not cover.legs:                                  # the spiral: a path through the track planner
        base = S.schedule_for(robot, cover.path, "track", speed,
                              S.DEFAULT_TOLERANCE_MM if tolerance_mm is None else tolerance_mm, table)
        ref = reference_of_plan(robot, cover)
        return CoverSchedule(robot, room, cover, RoomPath(f"{what}: {cover.path.description}", "--room",
                                                           cover.path.pose0, cover.path.length_mm),
                             base.plan, speed, base.tolerance_mm, base.segments, base.image, base.replay,
                             base.deviation_mm, base.segment_s_mm, ref, base)
    out = _legs_schedule(rb, room, cover, speed, compact, crab_tol_cdeg, plan_headings)
    if compact != "never" and len(out.image) > store.AREA_BYTES and cover.strategy == "crab-rows":
        # an image that fits the EEPROM beats a slightly shorter plan's that does not: the cells
        # from the lowest cell's first row, not from the start chosen for their order
        alt = coverage.plan(room, robot, strategy, order_start=False, cell_directions=cell_directions)
        if alt.strategy == "crab-rows" and alt.legs != cover.legs:
            alt_out = _legs_schedule(rb, room, alt, speed, compact, crab_tol_cdeg, plan_headings)
            if len(alt_out.image) <= store.AREA_BYTES:
                return alt_out
    return out


def legs_schedule_for(robot, legs, pose0=(0.0, 0.0, 0.0), room=None, name: str = "legs",
                      speed_mm_s: float | None = None, table=None,
                      plan_headings: bool | None = None) -> CoverSchedule:
    """A schedule for hand-made legs (a crab lane change, tests): evaluated in `room` when given,
    else in the box around the plan's sweep."""
    import shapely
    rb = compiled(robot, table)
    traj = L.simulate(robot, legs, pose0)
    if room is None:
        x0, y0, x1, y1 = footprint.trajectory_sweep(robot, with_end_swing(robot, traj)).bounds
        box = shapely.box(x0 - 1, y0 - 1, x1 + 1, y1 + 1)
        room = Room("the box around its sweep", box, (), box)
    cover = coverage.CoveragePlan(name, tuple(pose0), tuple(legs), traj,
                                  coverage=coverage.evaluate(room, robot, traj))
    return _legs_schedule(rb, room, cover, check_speed(robot, speed_mm_s), plan_headings=plan_headings)


def crab_lane_change(robot, offset_mm: float, length_mm: float, straight_mm: float = LANE_STRAIGHT_MM):
    """A lane change by crabbing: straight ahead, a crab that moves offset_mm sideways (> 0: to the
    left) over length_mm along the heading, straight ahead again. The swing into the crab yaws the
    chassis (legs.crab_yaw_rad), so the crab's angle is the one whose travel, yaw included, is
    atan(offset / length) (legs.crab_phi_for_travel_deg); the swing out turns the yaw back."""
    travel = math.degrees(math.atan2(offset_mm, length_mm))
    lo, hi = L.crab_travel_range_deg(robot)
    if not lo <= travel <= hi:
        raise UserError(f"lane change: {offset_mm:g} mm over {length_mm:g} mm needs a crab travelling at "
                        f"{travel:.2f}° (got more than the robot's {lo:.2f}..{hi:.2f}°; expected a longer lane "
                        "change)")
    phi = L.crab_phi_for_travel_deg(robot, travel)
    legs = [L.crab(math.hypot(offset_mm, length_mm), phi)]
    if straight_mm > 0:
        legs = [L.arc(straight_mm)] + legs + [L.arc(straight_mm)]
    return legs


COMPACT_CHOICES = ("auto", "always", "never")


def _legs_schedule(rb, room, cover, speed: float, compact: str = "auto",
                   crab_tol_cdeg: int | None = None, plan_headings: bool | None = None,
                   max_image_bytes: int = sched.MAX_IMAGE_BYTES) -> CoverSchedule:
    """Encode a legs plan, check every tick's wheel speeds, replay it, measure the deviation.
    compact: "auto" (REPEAT records only when the plain image is larger than the EEPROM's
    schedule area), "always" (wherever rows are alike), "never". plan_headings: each crab
    carries the plan's heading (docs/schedule.md) — None: when the robot has a gyro ([imu]),
    whose heading hold reads it (a firmware without one refuses the flag). max_image_bytes: the
    largest image the format holds (smaller in tests)."""
    what = f"{cover.strategy} coverage of {room.name}"
    if compact not in COMPACT_CHOICES:
        raise UserError(f"--compact: unknown choice (got {compact!r}; expected one of {', '.join(COMPACT_CHOICES)})")
    crab_tol_cdeg = COMPACT_CRAB_TOL_CDEG if crab_tol_cdeg is None else crab_tol_cdeg
    with progress.bar("encoding the plan", total=4, unit="step") as bar:
        return _legs_schedule_steps(rb, room, cover, speed, compact, crab_tol_cdeg, what, bar,
                                    bool(rb.robot.imu) if plan_headings is None else plan_headings,
                                    max_image_bytes)


def image_bytes(records) -> int:
    """The size of the image that holds `records`."""
    return sched.HEADER_BYTES + sched.SEGMENT_BYTES * len(records) + sched.CRC_BYTES


def _checked_records(segments, compact, crab_tol_cdeg, what, max_image_bytes):
    """(records, exact): an image of `records` is what the wheel check and the replay run on.
    The segments themselves when their image fits the format; over it, their exact repeats
    (compact_records with no tolerance: each pass the same to the bit, so the firmware drives
    the very same ticks); where even those do not fit, the compact records (exact False: the
    passes drive means, and the replay says what that costs)."""
    if image_bytes(segments) <= max_image_bytes:
        return segments, True
    if compact == "never":
        raise UserError(f"{what}: the schedule image written out is {image_bytes(segments)} B ({len(segments)} "
                        f"segments), over the format's {max_image_bytes} B (expected --compact auto or always, "
                        "whose REPEAT records hold alike rows once, or a smaller floor)")
    exact = compact_records(segments, tol_u=0)
    if image_bytes(exact) <= max_image_bytes:
        return exact, True
    found = compact_records(segments, crab_tol_cdeg=crab_tol_cdeg)
    if image_bytes(found) > max_image_bytes:
        raise UserError(f"{what}: the schedule image is {image_bytes(found)} B even with its alike rows as REPEAT "
                        f"records ({image_bytes(segments)} B written out), over the format's {max_image_bytes} B "
                        "(expected a smaller floor, or one of fewer cells)")
    return found, False


def _legs_schedule_steps(rb, room, cover, speed, compact, crab_tol_cdeg, what, bar, plan_headings,
                         max_image_bytes=sched.MAX_IMAGE_BYTES) -> CoverSchedule:
    robot = rb.robot
    segments, plan_ends, sched_ends = encode_legs(rb, cover.legs, speed)
    bar.update(1)
    # Slow the segments whose ticks (their own, or the next one's through the lead) command a
    # wheel over its limit, by what the worst tick needs and at least 3 %: every pass lowers a
    # step or ends, so this ends; at the slowest step the format holds it is the motor's limit.
    # The check runs on an image the format holds (_checked_records): its segment indices are
    # those of `segments`, REPEATs expanded.
    while True:
        checked, exact = _checked_records(segments, compact, crab_tol_cdeg, what, max_image_bytes)
        image = _encode_image(robot, checked, 0)
        worst: dict[int, float] = {}
        over = S._wheel_over(rb, image, worst)
        if not over:
            break
        factor: dict[int, float] = {}
        for n in over:
            for k in (n - 1, n):
                if 0 <= k < len(segments):
                    factor[k] = max(factor.get(k, 1.0), worst[n])
        if all(segments[k].step_q12 <= 1 for k in factor):
            top = max(worst.values())
            raise UserError(f"{what}: a wheel would turn {top:.2f} x motor.max_wheel_speed_mm_s "
                            f"({robot.motor.max_wheel_speed_mm_s:g} mm/s) even at the slowest speed a schedule "
                            f"holds (got --speed-mm-s {speed:g}; expected a robot whose wheel limit allows "
                            "its turns at creep speed)")
        segments = [sched.Segment(g.length_u, max(1, min(g.step_q12 * 97 // 100, int(g.step_q12 / factor[i]))),
                                  g.a, g.b, g.kind, g.reverse, g.coarse, g.cusp, g.settle) if i in factor else g
                    for i, g in enumerate(segments)]
    ref = reference_of_plan(robot, cover)
    s_map = (sched_ends, plan_ends)

    def replayed(image):
        rep = replay_legs(rb, image, cover.pose0)
        t = rep.trajectory
        return rep, distance_along(t.x_mm, t.y_mm, np.interp(t.s_mm, *s_map), ref.x_mm, ref.y_mm, ref.s_mm,
                                   MATCH_WINDOW_MM)

    bar.update(1)
    records = checked
    rep, dev = replayed(image)
    bar.update(1)
    if exact:
        wanted = compact == "always" or compact == "auto" and image_bytes(segments) > store.AREA_BYTES
        found = compact_records(segments, crab_tol_cdeg=crab_tol_cdeg) if wanted else segments
        if found is not segments and found != checked:
            cimage = _encode_image(robot, found, 0)
            # the mean lengths may not put a wheel over, nor the REPEATed crab values stray
            if not S._wheel_over(rb, cimage):
                crep, cdev = replayed(cimage)
                if float(np.max(cdev)) <= float(np.max(dev)) + COMPACT_EXTRA_DEVIATION_MM:
                    records, segments, image, rep, dev = found, sched.expand(found), cimage, crep, cdev
    else:       # no image drives the segments themselves: the compact one, if its replay keeps to the plan
        if float(np.max(dev)) > COMPACT_EXTRA_DEVIATION_MM:
            raise UserError(f"{what}: the schedule image written out is {image_bytes(segments)} B, over the "
                            f"format's {max_image_bytes} B, and its compact image's replay strays "
                            f"{float(np.max(dev)):.2f} mm from the plan (over {COMPACT_EXTRA_DEVIATION_MM:g} mm; "
                            "expected a smaller floor)")
        segments = sched.expand(records)
    bar.update(1)
    if plan_headings:               # a heading hold reads the plan's heading at each crab
        records = with_plan_headings(records, image, rep, cover.pose0)
        segments = sched.expand(records)
    image = _encode_image(robot, records, rep.ticks)
    bounds = np.concatenate([[0], np.cumsum([g.length_q16 for g in segments])]) / 65536
    path = RoomPath(f"{what}: {len(cover.legs)} legs, {cover.cusps} cusps, from ({cover.pose0[0]:.1f}, "
                    f"{cover.pose0[1]:.1f}) mm heading {math.degrees(cover.pose0[2]):.1f} deg",
                    "--room", cover.pose0, cover.length_mm)
    plan = LegsPlan("legs", L.limits_for(robot), cover.length_mm)
    return CoverSchedule(robot, room, cover, path, plan, speed, None, tuple(segments), image, rep, dev, bounds, ref,
                         s_map=s_map, records=tuple(records))


# ---- a driven run: by arc length, and its swept area ---------------------------------------------------
@dataclass(frozen=True)
class DrivenCoverage:
    """What a run (firmware in simavr, or the twin) achieved in the room."""
    s_mm: np.ndarray            # the plan position (CoverSchedule.plan_s_mm) at each driven sample
    coverage: object            # coverage.Coverage of the driven path's sweep
    heading_deg: np.ndarray     # the driven heading at each sample


def thin(x, y, theta, servo, moving=None, step_mm: float = SWEEP_MM, step_deg: float = SWEEP_DEG) -> np.ndarray:
    """Indices of samples no more than step_mm of travel, step_deg of any servo or step_deg of
    heading apart, the ends kept and, with `moving` (per sample), every stop and start — the
    footprint's hull between two samples is its sweep only if the motion between them does not
    turn back (a cusp)."""
    travel = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))]) / step_mm
    turn = np.concatenate([[0.0], np.cumsum(np.abs(np.degrees(np.diff(theta))))]) / step_deg
    steer = np.concatenate([[0.0], np.cumsum(np.max(np.abs(np.diff(servo, axis=1)), axis=0))]) / step_deg
    mark = np.floor(travel + turn + steer)
    keep = np.flatnonzero(np.diff(mark) > 0) + 1
    edges = np.flatnonzero(np.diff(np.asarray(moving, dtype=int))) if moving is not None else np.zeros(0, int)
    return np.unique(np.concatenate([[0], keep, keep - 1, edges, edges + 1, [len(x) - 1]]))


def driven_s_mm(rb, csched, path) -> tuple[np.ndarray, object]:
    """The schedule position at each drive-model sample, from the twin's ticks (frame j carries
    tick j-1's step: linear within it), and the twin's frames. `rb`: the compiled robot (a
    Robot is compiled)."""
    fr = run_frames(rb, csched.image)
    end = np.concatenate([[0.0], fr.s_q8[:-1] / 256.0])     # s at the end of frame j
    start = np.concatenate([[0.0], end[:-1]])
    j = np.clip(np.floor(path.t_s / FRAME_S + 1e-9).astype(int), 0, len(end) - 1)
    frac = np.clip(path.t_s / FRAME_S - j, 0.0, 1.0)
    return start[j] + frac * (end[j] - start[j]), fr


def _servo_error_ticks(robot, cmds, fr) -> np.ndarray:
    """|OCR - float model| per frame, for the steering (arc or crab) each frame was looked up for."""
    n = min(cmds.servo_ocr.shape[1], len(fr.steer))
    steer, value = fr.steer[:n], fr.value[:n]
    ideal, _ = ideal_ocr(robot, np.where(steer == STEER_CRAB, 0, value))
    crab = steer == STEER_CRAB
    if np.any(crab):
        for i, m in enumerate(kinematics.MODULES):
            deg = L.straight_servo_deg(robot)[i] + value[crab] / 100.0
            pulse = np.clip(kinematics.servo_pulse_us(robot, m, deg), robot.servo.pulse_min_us,
                            robot.servo.pulse_max_us)
            ideal[i, crab] = pulse / TICK_US - 1.0
    return np.abs(cmds.servo_ocr[:, :n] - ideal)


@dataclass(frozen=True)
class CoverSimResult(SimResult):
    """sim.SimResult with what the run covered; its deviation is by arc length."""
    driven: DrivenCoverage | None = None
    schedule: object = field(default=None, repr=False)

    def report(self) -> dict:
        rep = super().report()
        c = self.driven.coverage
        rep.update(strategy=self.schedule.cover.strategy, coverage_pct=round(c.coverage_pct, 2),
                   collision_mm2=round(c.collision_mm2, 3), cusps=self.schedule.cusps)
        if c.hull_coverage_pct is not None:
            rep.update(hull_coverage_pct=round(c.hull_coverage_pct, 2))
        reach = self.schedule.cover.reach
        if reach is not None:       # the driven sweep against the plan's reachable floor
            rep.update(reach.summary(c.covering))
        return rep


def compare_driven(robot, csched: CoverSchedule, cmds, servo_model, source, stops, trace=None, finished=True,
                   servo_deg=None, true=None, t0_s: float = 0.0):
    """The driven path (sim.drive_commands from the run's start pose, on the true robot `true`,
    default the robot file's) against the plan by arc length, its swept area in the room, and
    the servo pulses against the float model."""
    kw = {} if true is None else {"true": true, "t0_s": t0_s}
    path = sim.drive_commands(robot, cmds, servo_model, csched.pose0, servo_deg=servo_deg, **kw)
    s, fr = driven_s_mm(robot, csched, path)
    s = csched.plan_s_mm(s)
    ref = csched.reference
    dev = distance_along(path.x_mm, path.y_mm, s, ref.x_mm, ref.y_mm, ref.s_mm, MATCH_WINDOW_MM)
    if csched.base is not None:         # the spiral: departure from the ideal spiral, as sim does
        ideal = csched.plan.ideal
        departure = float(distance_to_polyline(path.x_mm, path.y_mm, ideal.x_mm, ideal.y_mm).max())
    else:                               # legs: the plan is the ideal path
        departure = float(dev.max())
    idx = thin(path.x_mm, path.y_mm, path.theta_rad, path.servo_deg, np.any(path.wheel_speed_mm_s != 0, axis=0))
    swept = footprint.swept_area(robot, path.x_mm[idx], path.y_mm[idx], path.theta_rad[idx], path.servo_deg[:, idx])
    cov = coverage.evaluate_swept(csched.room, swept, cleaned=footprint.stripe_sweep(
        robot, path.x_mm[idx], path.y_mm[idx], path.theta_rad[idx]))
    err = _servo_error_ticks(robot, cmds, fr)
    return CoverSimResult(source, cmds, path, dev, departure, err, stops, float(cmds.t_s[-1] + sim.FRAME_S),
                          trace, finished, driven=DrivenCoverage(s, cov, np.degrees(path.theta_rad)),
                          schedule=csched, end_error=sim.end_error(path, float(ref.x_mm[-1]), float(ref.y_mm[-1]),
                                                                   float(ref.theta_rad[-1])))
