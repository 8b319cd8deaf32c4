"""Schedules: a planned path -> fixed-point segments the firmware steps through, replayed.

Pipeline (`schedule_for`): path -> planner (omnigen.plan.planner) -> speed envelope -> piecewise-
linear kappa(s) fit (omnigen.plan.fit) -> format-2 segments with their speeds (omnigen.twin.sched) ->
the `schedule.bin` image -> replay through omnigen.twin.sched.Sched, the bit-exact twin of
firmware/core/sched.c, integrating the pose tick by tick -> deviation from the planned path.
Format and semantics: docs/schedule.md; shared units: docs/fixedpoint.md.

Speeds: a segment stores the speed it ramps to; the executor ramps the step toward it by the
robot's acceleration each tick (from rest at the start and after every stop). So a straight is
one segment however fast it starts and ends; where the speed must come down (a tighter curve
where a wheel would exceed its limit, the end), the segments before it are given a speed the
ramp can bring down in time (the speed envelope), and a last segment at creep speed ends the run.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .firmware_config import accel_step_q16, max_wheel_step_q16
from ..model import identity, kinematics
from ..twin import sched, store
from .. import mcu as _mcu
from .. import target
from ..generator_defaults import DEFAULT_TOLERANCE_MM
from ..errors import ParamError, UserError
from .fit import CARRY_LOOK_MM, fit, n_min, start_tick, tick_errors
from ..twin.kin import kin_lookup
from .paths import Path, distance_along, spiral
from .planner import PLANNERS, Plan
from .planner import plan as make_plan
from ..twin.sched import COARSE_SHIFT, Segment
from .compiled import compiled
from ..target import TICK_HZ

GRID_MM = 2.0 ** (COARSE_SHIFT - 16)    # plan nodes (segment boundaries) sit on a 1/16 mm grid
MIN_TOLERANCE_MM = 0.05             # the per-tick sampling alone reaches ~0.03 mm (docs/schedule.md)
FIT_SHARE = 0.5                     # of it for the segments' shape; the rest for per-tick sampling
CREEP_S = 0.1                       # the speed a run ends at: what the acceleration takes away in 0.1 s
SPEED_PASSES = 6                    # the wheel check of the replay: lower what it found by 3 %, this often, then faster
LEAD_MID_Q8 = 128                   # the replay reads the curvature at the middle of each tick's step
LOOK_AHEAD_STEPS = 3                # a speed must suit the lead position and one late tick beyond its segment
MATCH_WINDOW_MM = 50.0              # deviation: the planned path within this of the replay's s
STOP_SNAP_MM = 50.0                 # the slow end may start this much earlier, at a kink of the plan
REFIT_PASSES = 10                   # where the replay strays beyond the tolerance: refit, this often at most
PARTED_MM = 0.002                   # the replay this much further off than the fit expected: refit from there
REFIT_WINDOW_MM = 100.0             # ...with the tolerances halved this far either side of it
MAX_RUN_S = 3600.0                  # the longest run a schedule may describe (an hour)
BRAKING_LOOP_TICKS = 100_000        # braking_mm steps tick by tick up to this many ticks
END_PASSES = 3                      # the run's end moved onto the plan's end, this often at most


def speed_to_step_q12(speed_mm_s: float) -> int:
    return int(round(speed_mm_s / TICK_HZ * 4096))


def step_q12_floor(speed_mm_s: float) -> int:
    """The largest step_q12 not above the speed."""
    return int(math.floor(speed_mm_s / TICK_HZ * 4096 + 1e-9))


# ---- replay --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Replay:
    value: np.ndarray           # per tick: the servos' value (ARC kappa_q32, CRAB phi_cdeg)
    flags: np.ndarray           # per tick: the driven segment's flags
    ds_q16: np.ndarray          # per tick: the advance
    s_q16: np.ndarray           # positions at tick boundaries (ticks + 1), along the schedule
    x_mm: np.ndarray            # poses at tick boundaries (ticks + 1)
    y_mm: np.ndarray
    heading_rad: np.ndarray

    @property
    def ticks(self) -> int:
        return len(self.ds_q16)

    @property
    def kappa_q32(self) -> np.ndarray:
        """The curvature per tick (0 where the servos were in crab)."""
        return np.where((self.flags & sched.KIND_MASK) == sched.KIND_ARC, self.value, 0)


def replay(image: bytes, pose0, lead_q8: int = LEAD_MID_Q8) -> Replay:
    """Step the bit-exact executor from rest tick by tick (no settle, no obstacle) and drive each
    tick as an exact arc (or a straight crab translation): the path the fixed point draws."""
    ex = sched.Sched(image)
    values, flags, ds = [], [], []
    while True:
        state, out = ex.tick(lead_q8)
        values.append(out.a)
        flags.append(out.flags)
        ds.append(out.ds_q16)
        if state == sched.END:
            break
    v = np.array(values, dtype=np.int64)
    f = np.array(flags, dtype=np.int64)
    d = np.array(ds, dtype=np.int64)
    x, y, th = drive_ticks(v, f, d / 65536.0, pose0)
    s = np.concatenate([[0], np.cumsum(d)])
    return Replay(v, f, d, s, x, y, th)


def drive_ticks(value, flags, ds_mm, pose0):
    """Poses at tick boundaries: ARC ticks as exact arcs (backwards when REVERSE: the heading
    turns by -kappa*ds), CRAB ticks as straight translations at the crab angle."""
    value = np.asarray(value)
    flags = np.asarray(flags)
    crab = (flags & sched.KIND_MASK) == sched.KIND_CRAB
    back = np.where(flags & sched.FLAG_REVERSE, -1.0, 1.0)
    kappa = np.where(crab, 0.0, value / 2**32)
    ds = np.asarray(ds_mm, dtype=float) * back          # signed travel along the heading
    dth = kappa * ds
    th = pose0[2] + np.concatenate([[0.0], np.cumsum(dth)])
    chord = ds * np.sinc(dth / (2 * np.pi))
    direction = th[:-1] + dth / 2 + np.where(crab, np.radians(value / 100.0), 0.0)
    x = pose0[0] + np.concatenate([[0.0], np.cumsum(chord * np.cos(direction))])
    y = pose0[1] + np.concatenate([[0.0], np.cumsum(chord * np.sin(direction))])
    return x, y, th


def replay_deviation_mm(rep: Replay, plan: Plan):
    """Distance from the replayed poses (tick boundaries and tick middles) to the planned path in
    float, matched by position along the schedule (within MATCH_WINDOW_MM): a path that comes
    back near itself is never matched to the wrong pass."""
    k = rep.kappa_q32 / 2**32
    h = rep.ds_q16 / 65536.0
    half = h / 2
    dth = k * half
    chord = half * np.sinc(dth / (2 * np.pi))
    mid_x = rep.x_mm[:-1] + chord * np.cos(rep.heading_rad[:-1] + dth / 2)
    mid_y = rep.y_mm[:-1] + chord * np.sin(rep.heading_rad[:-1] + dth / 2)
    s = rep.s_q16 / 65536.0
    px = np.concatenate([rep.x_mm, mid_x])
    py = np.concatenate([rep.y_mm, mid_y])
    ps = np.concatenate([s, s[:-1] + half])
    return distance_along(px, py, ps, plan.x_mm, plan.y_mm, plan.s_mm, MATCH_WINDOW_MM)


# ---- the speed envelope -------------------------------------------------------------------------
def desaturated_speed_mm_s(robot, kappa, cruise_mm_s: float) -> np.ndarray:
    """Chassis speed with no wheel above the motor limit at each curvature."""
    limit = min(robot.motor.max_wheel_speed_mm_s, robot.motor.full_duty_speed_mm_s)
    ratio = kinematics.inverse(robot.geometry, kappa).speed_ratio
    return kinematics.desaturate(np.full(len(kappa), cruise_mm_s), ratio, limit)


def creep_speed_mm_s(robot, cruise_mm_s: float) -> float:
    return min(cruise_mm_s, robot.drive.accel_mm_s2 * CREEP_S)


def envelope_mm_s(s_mm, cap_mm_s, end_mm_s: float, accel_mm_s2: float) -> np.ndarray:
    """The fastest speed at each node from which the robot can still slow down to every later
    cap (and to end_mm_s at the end) at the given deceleration: a backward pass."""
    env = np.minimum(np.asarray(cap_mm_s, dtype=float).copy(), np.inf)
    env[-1] = min(env[-1], end_mm_s)
    # Python floats: the same IEEE operations as on numpy scalars (** 2 is pow() in both), at a
    # fraction of the cost per node
    two_a_ds = (2 * accel_mm_s2 * np.diff(np.asarray(s_mm, dtype=float))).tolist()
    out = env.tolist()
    v = out[-1]
    sqrt = math.sqrt
    for n in range(len(out) - 2, -1, -1):
        v = min(out[n], sqrt(v ** 2 + two_a_ds[n]))
        out[n] = v
    return np.array(out)


def braking_mm(from_mm_s: float, to_mm_s: float, accel_mm_s2: float) -> float:
    """Distance the executor's ramp takes from one speed down to another (a step of
    accel/TICK_HZ per tick, each tick driven at its new speed), plus one tick of travel: a new
    speed takes effect at the first tick inside its segment."""
    dv = accel_mm_s2 / TICK_HZ
    v, d = from_mm_s, from_mm_s / TICK_HZ
    if dv == 0.0:               # an accel_mm_s2 so small its step per tick underflows: it never slows
        return math.inf if from_mm_s > to_mm_s else d
    ticks = (from_mm_s - to_mm_s) / dv
    if ticks > BRAKING_LOOP_TICKS:
        # the same sum in closed form (a tiny drive.accel_mm_s2 makes the loop run for ages):
        # k-1 ticks at from - i dv, i = 1..k-1, then one at to_mm_s
        k = math.ceil(ticks)
        return d + ((k - 1) * from_mm_s - dv * k * (k - 1) / 2 + to_mm_s) / TICK_HZ
    while v > to_mm_s:
        v = max(to_mm_s, v - dv)
        d += v / TICK_HZ
    return d


# ---- the whole pipeline --------------------------------------------------------------------------------
class ScheduleFigures:
    """What every schedule's segments, replay and image give: a path's Schedule and a room's
    CoverSchedule alike."""
    segments: tuple
    image: bytes
    replay: object

    @property
    def length_mm(self) -> float:
        return sum(seg.length_q16 for seg in self.segments) / 65536

    @property
    def duration_s(self) -> float:
        return self.replay.ticks / TICK_HZ

    @property
    def crc(self) -> int:
        return sched.image_crc(self.image)


@dataclass(frozen=True)
class Schedule(ScheduleFigures):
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
    n_min: int = 0              # fit.n_min: the fewest segments any fit within the curvature tolerance has
    refits: int = 0             # how often the check sent the fit back (tolerances halved where it strayed)
    table: object = field(default=None, repr=False, compare=False)   # the tables it was replayed through


    def departure_at(self) -> tuple[float, float, float, float]:
        """(mm, s_mm, x_mm, y_mm): the plan's largest distance from the ideal path, where along
        the plan it is and where the chassis centre is then."""
        pl = self.plan
        i = int(np.argmax(pl.distance_to_ideal_mm))
        return (float(pl.distance_to_ideal_mm[i]), float(pl.s_mm[i]), float(pl.chassis_x_mm[i]),
                float(pl.chassis_y_mm[i]))

    def waypoint_departures_mm(self) -> np.ndarray | None:
        """Per waypoint the user gave: its distance from the planned path of the chassis
        centre (None for a path without waypoints)."""
        w = self.path.waypoints_mm
        if w is None:
            return None
        from .paths import distance_to_polyline
        return np.asarray(distance_to_polyline(w[:, 0], w[:, 1], self.plan.chassis_x_mm, self.plan.chassis_y_mm))

    def waypoint_note(self) -> str | None:
        """One phrase when a waypoint is more than FOLLOW_MM off the plan."""
        d = self.waypoint_departures_mm()
        if d is None or not (d > FOLLOW_MM).any():
            return None
        i = int(np.argmax(d))
        return (f"{int(np.sum(d > FOLLOW_MM))} of {len(d)} waypoints more than {FOLLOW_MM:g} mm off the plan "
                f"(waypoint {i + 1} by {d[i]:.1f} mm)")

    def report(self) -> dict:
        """The `--json` contract of `omnigen schedule`."""
        d = self.waypoint_departures_mm()
        extra = {} if d is None else {
            "waypoint_departure_mm": round(float(np.max(d)), 3),
            "waypoints_off": [int(i) + 1 for i in np.flatnonzero(d > FOLLOW_MM)]}
        return {"planner": self.plan.planner, "segments": len(self.segments), "bytes": len(self.image),
                "length_mm": round(self.length_mm, 3), "duration_s": round(self.duration_s, 3),
                "max_deviation_mm": round(float(np.max(self.deviation_mm)), 4),
                "rms_deviation_mm": round(float(np.sqrt(np.mean(self.deviation_mm ** 2))), 4),
                "infeasible_mm": round(self.plan.infeasible_mm, 3),
                "departure_mm": round(self.plan.departure_mm, 3),
                "departure_at_mm": [round(v, 1) for v in self.departure_at()[1:]],
                "n_min": self.n_min, "refits": self.refits, **extra}


def check_speed(robot, speed_mm_s: float | None) -> float:
    """The cruise speed: `speed_mm_s` (ParamError on it when bad), or the robot's
    drive.max_speed_mm_s when None (an error then names the robot file and that key)."""
    top = robot.drive.max_speed_mm_s
    # the fastest speed that rounds to a step within the format, rounded down for the message
    # (399.99 mm/s: shown as 400.0 it read as if 400 were allowed)
    format_max = math.floor((sched.STEP_Q12_MAX + 0.5) / 4096 * TICK_HZ * 100) / 100
    # and the slowest that does not round to a standstill (a step of 0: nothing to plan)
    format_min = math.ceil(0.5 / 4096 * TICK_HZ * 100) / 100
    if speed_mm_s is None:
        if speed_to_step_q12(top) > sched.STEP_Q12_MAX:
            raise UserError(f"{robot.path}: drive.max_speed_mm_s: beyond the schedule format's speed range "
                            f"(got {top:g}; expected <= {format_max:.2f} mm/s)")
        if speed_to_step_q12(top) < 1:
            raise UserError(f"{robot.path}: drive.max_speed_mm_s: below the schedule format's slowest speed "
                            f"(got {top:g}; expected >= {format_min:.2f} mm/s)")
        return float(top)
    if not (math.isfinite(speed_mm_s) and speed_mm_s > 0):
        raise ParamError("speed_mm_s", f"not a positive speed (got {speed_mm_s!r}; expected > 0 mm/s)", speed_mm_s)
    if speed_mm_s > top * (1 + 1e-12):
        raise ParamError("speed_mm_s", f"above the robot's drive.max_speed_mm_s (got {speed_mm_s:g}; "
                         f"expected <= {top:g} mm/s for robot {robot.name})", speed_mm_s)
    if speed_to_step_q12(speed_mm_s) > sched.STEP_Q12_MAX:
        raise ParamError("speed_mm_s", f"beyond the schedule format's speed range (got {speed_mm_s:g}; "
                         f"expected <= {format_max:.2f} mm/s)", speed_mm_s)
    if speed_to_step_q12(speed_mm_s) < 1:
        raise ParamError("speed_mm_s", f"below the schedule format's slowest speed (got {speed_mm_s:g}; "
                         f"expected >= {format_min:.2f} mm/s)", speed_mm_s)
    return float(speed_mm_s)


def _targets(rb, pl: Plan, pieces, cap_mm_s, creep_mm_s: float) -> list[int]:
    """Each piece's step_q12: the envelope's slowest over its nodes, the last piece at creep, and
    no wheel above its limit at either end in the firmware's own arithmetic."""
    robot, table = rb.robot, rb.table
    env = envelope_mm_s(pl.s_mm, cap_mm_s, creep_mm_s, robot.drive.accel_mm_s2)
    max_wheel = max_wheel_step_q16(robot)
    # The servos are commanded for the lead position (up to two steps ahead) and a new speed takes
    # effect at the first tick inside its segment: a piece's speed must suit a little beyond it.
    spacing = float(pl.s_mm[1] - pl.s_mm[0]) if len(pl.s_mm) > 1 else 1.0
    look = int(np.ceil(LOOK_AHEAD_STEPS * float(np.max(cap_mm_s)) / TICK_HZ / spacing))
    out = []
    for n, p in enumerate(pieces):
        # the last piece brakes to creep within itself (its length is the braking distance): the
        # one before it needs no look into it
        ahead = 0 if n == len(pieces) - 2 else look
        speed = creep_mm_s if n == len(pieces) - 1 else float(np.min(env[p.i:p.j + 1 + ahead]))
        step = max(1, min(sched.STEP_Q12_MAX, step_q12_floor(speed)))
        seg = _seg_of(p)
        ends = (p.kappa0_q32, sched.sched_value_at(seg, seg.len_q16))
        ratio = lambda k: table_ratio(table, k)                 # noqa: E731
        while step > 1 and any(sched.wheel_step_q16(step << 4, ratio(k)) > max_wheel for k in ends):
            step -= 1
        out.append(step)
    return out


def _seg_of(p) -> "sched.Seg":
    """A fitted piece decoded as the executor sees it (its unit in the flags)."""
    return sched.Seg(p.length_u << p.shift, 0, p.kappa0_q32, p.slope, sched.FLAG_COARSE if p.coarse else 0, 0)


def within_table(p, kappa_max_q32: int):
    """A piece whose curvature stays within the tables' range at both ends (kin_lookup saturates
    there anyway, so the servos see the same; the firmware refuses a segment beyond it). The
    planner keeps |kappa| <= 1/radius_min in float: only rounding can reach past it, by a few LSB."""
    seg = _seg_of(p)
    a, end = p.kappa0_q32, sched.sched_value_at(seg, seg.len_q16)
    if max(abs(a), abs(end)) <= kappa_max_q32:
        return p
    a2 = max(-kappa_max_q32, min(kappa_max_q32, a))
    end2 = max(-kappa_max_q32, min(kappa_max_q32, end))
    slope = int((end2 - a2) * 65536 // p.length_u)      # floor: towards a2's side of end2
    while True:
        g = sched.Seg(seg.len_q16, 0, a2, slope, seg.flags, 0)
        if abs(sched.sched_value_at(g, g.len_q16)) <= kappa_max_q32:
            return replace(p, kappa0_q32=a2, slope=slope)
        slope += -1 if slope > 0 else 1


def _wheel_over(rb, image: bytes, worst: dict | None = None) -> list[int]:
    """Segments in which some tick of the firmware's run (its lead, omnigen.twin.control's duty path)
    commands a wheel step beyond motor.max_wheel_speed_mm_s; `worst`, when given, gets each of
    them's largest wheel step over the limit's. `rb`: the compiled robot."""
    cfg_lead = rb.config.lead_q8
    ex = sched.Sched(image)
    ex.start(0)
    ks, ds, idx = [], [], []
    while True:
        index = ex.index
        state, out = ex.tick(cfg_lead)
        if out.flags & sched.KIND_MASK == sched.KIND_ARC:
            ks.append(out.a)
            ds.append(out.ds_q16)
            idx.append(index)
        if state == sched.END:
            break
    _, ratio = kin_lookup(rb.table, ks)
    wheel = (np.asarray(ds, dtype=np.int64) << 2) * np.max(ratio, axis=0) >> 16
    limit = max_wheel_step_q16(rb.robot)
    bad = np.flatnonzero(wheel > limit)
    if worst is not None:
        for i in bad:
            worst[idx[i]] = max(worst.get(idx[i], 0.0), float(wheel[i]) / limit)
    return sorted({idx[i] for i in bad})


def table_ratio(table, kappa_q32: int):
    """kin_lookup's two speed ratios (Q14) at one curvature."""
    return tuple(int(r) for r in kin_lookup(table, [kappa_q32])[1][:, 0])


def check_tolerance(tolerance_mm: float) -> None:
    """The replay's tolerance: MIN_TOLERANCE_MM..100 mm, else a ParamError naming it."""
    if not (math.isfinite(tolerance_mm) and MIN_TOLERANCE_MM <= tolerance_mm <= 100):
        raise ParamError("tolerance_mm", f"out of range (got {tolerance_mm!r}; expected {MIN_TOLERANCE_MM:g}..100 mm: "
                         "below that the 50 Hz tick's own sampling error dominates)", tolerance_mm)


def schedule_for(robot, path: Path, planner: str = "track", speed_mm_s: float | None = None,
                 tolerance_mm: float = DEFAULT_TOLERANCE_MM, table=None) -> Schedule:
    """Plan, fit, encode and replay a path for a robot. Raises UserError on bad input."""
    if planner not in PLANNERS:
        raise ParamError("planner", f"unknown planner (got {planner!r}; expected one of {', '.join(PLANNERS)})",
                         planner)
    check_tolerance(tolerance_mm)
    speed = check_speed(robot, speed_mm_s)
    rb = compiled(robot, table)
    table = rb.table
    pl = make_plan(path, robot, planner, speed, unit_mm=GRID_MM)
    kappa_tol = kappa_tol_plan = pl.limits.kappa_tol_per_mm(pl.kappa_per_mm)
    s = pl.s_mm
    cap = desaturated_speed_mm_s(robot, pl.kappa_per_mm, speed)
    creep = creep_speed_mm_s(robot, speed)
    # the last piece, at creep speed, starts where the ramp down from cruise must begin
    stop_at = pl.length_mm - braking_mm(speed, creep, robot.drive.accel_mm_s2)
    stop_node = int(np.clip(np.searchsorted(s, max(stop_at, pl.length_mm / 2)), 1, len(s) - 1))
    # ...or a little before, at a kink of the plan (slowing down earlier is safe; a break there
    # costs no segment)
    d2 = np.abs(np.diff(pl.kappa_per_mm, 2))
    kinks = np.flatnonzero(d2 > 1e-3 * np.asarray(kappa_tol)[1:-1]) + 1
    kinks = kinks[(kinks <= stop_node) & (s[kinks] >= s[stop_node] - STOP_SNAP_MM) & (s[kinks] >= pl.length_mm / 2)]
    if len(kinks):
        stop_node = int(kinks[-1])
    _check_duration(robot, pl, cap, creep, speed, path)
    jumps = pl.jumps.tolist()
    breaks = [stop_node] + jumps
    # the curvature tolerance binds the segments' lengths, not this: a looser --tolerance-mm
    # buys no fewer segments, so the fit keeps the replay as close as the tightest allows
    tol_nodes = np.full(len(s), FIT_SHARE * MIN_TOLERANCE_MM)
    kappa_tol = np.array(kappa_tol)
    # The check: the replay of what was fitted, against the plan. Where it strays beyond the
    # tolerance, the fit is repeated segment by segment the way that replay's ticks drove it (a
    # tick straddling a joint is then what it is), and then, again, with its tolerances halved
    # around where it strayed. A remaining excess with the track planner is a bug. The clamp
    # planner's curvature steps cannot be sampled at 50 Hz: with steps its first fit is kept,
    # else its closest, and the figure reported.
    refits = 0
    ticks = first = best = restart = None
    repaired_to = -1
    kappa_max = int(table.kappa_max_q32)
    while True:
        if restart is None:
            pieces = [within_table(p, kappa_max)
                      for p in fit(pl, tol_nodes, kappa_tol, breaks, jumps, kappa_max / 2**32, ticks_mm=ticks)]
        else:
            node, pose, k0, prefix = restart
            pieces = prefix + [within_table(p, kappa_max)
                               for p in fit(pl, tol_nodes, kappa_tol, breaks, jumps, kappa_max / 2**32, start=node,
                                            pose=pose, kappa_start=k0, ticks_mm=ticks, before=prefix)]
        segments, image = _speed_profile(rb, pl, pieces, cap, creep, path)
        rep = replay(image, path.pose0)
        pieces, segments, image, rep = _end_on_plan(rb, pl, pieces, segments, image, rep, cap, creep, path)
        dev = replay_deviation_mm(rep, pl)
        over = dev > tolerance_mm
        # the run ends where the plan ends: a miss there (short of it) counts as straying there
        over[len(rep.s_q16) - 1] |= end_miss_mm(rep, pl) > tolerance_mm
        if first is None:
            first = (segments, image, rep, dev, refits)
        if best is None or max(dev.max(), end_miss_mm(rep, pl)) < max(best[3].max(), end_miss_mm(best[2], pl)):
            best = (segments, image, rep, dev, refits)
        if not over.any():
            break
        if planner != "track" and len(jumps):
            # steps: the first fit, and its figure, reported
            segments, image, rep, dev, refits = first
            break
        if planner != "track" and refits == REFIT_PASSES:
            segments, image, rep, dev, refits = best          # its closest, reported
            break
        if refits == REFIT_PASSES:
            # no input reaches this (the property tests, tests/test_schedule_inputs.py, hold it)
            worst = int(np.argmax(dev))
            raise AssertionError(f"{path.option}: the schedule strays {dev[worst]:.4f} mm from the plan at s = "
                                 f"{deviation_s_mm(rep)[worst]:.1f} mm (its end {end_miss_mm(rep, pl):.4f} mm from "
                                 f"the plan's), beyond --tolerance-mm {tolerance_mm:g}, after {REFIT_PASSES} refits "
                                 "(expected it within: a bug to report)")
        restart = None
        ticks_now = rep.s_q16 / 65536.0
        if ticks is not None:
            # where the replay first parts from what the fit expected (a grid the fit drove
            # differs from the run's, or the fit's model of a segment from the executor's):
            # the fit goes on from there, from the replay's own pose, on its ticks; what was
            # before stays as it is, and with it its ticks
            idx = _first_parted(pl, pieces, rep, ticks_now)
            if idx is not None and pieces[idx].i > repaired_to:
                p0 = pieces[idx]
                repaired_to = p0.i
                t0 = start_tick(pl, ticks_now, p0.i)
                pose = (float(rep.x_mm[t0]), float(rep.y_mm[t0]), float(rep.heading_rad[t0]))
                k0 = None if idx == 0 or p0.i in pl.jumps else pieces[idx - 1].kappa_end
                restart = (p0.i, None if idx == 0 else pose, k0, pieces[:idx])
        if ticks is not None and restart is None:   # tick by tick was not enough: tighter where it strayed
            near = np.zeros(len(s), dtype=bool)
            for a in np.unique(np.round(deviation_s_mm(rep)[over] / REFIT_WINDOW_MM)):
                near |= np.abs(s - a * REFIT_WINDOW_MM) <= 1.5 * REFIT_WINDOW_MM
            tol_nodes = np.where(near, tol_nodes / 2, tol_nodes)
            kappa_tol = np.where(near, kappa_tol / 2, kappa_tol)
        ticks = ticks_now
        refits += 1
    image = _encode(robot, segments, rep.ticks, path)
    boundaries = np.concatenate([[0], np.cumsum([seg.length_q16 for seg in segments])]) / 65536
    return Schedule(robot, path, pl, speed, tolerance_mm, tuple(segments), image, rep, dev, boundaries,
                    n_min(pl, kappa_tol_plan, breaks), refits, table)


def _first_parted(pl: Plan, pieces, rep: Replay, ticks_mm) -> int | None:
    """The first piece at whose end the replay is off the plan by more than the fit expected
    (lateral plus heading over CARRY_LOOK_MM, beyond PARTED_MM), or None."""
    lat, head = tick_errors(pl, ticks_mm, rep.x_mm, rep.y_mm, rep.heading_rad)
    for n, p in enumerate(pieces[:-1]):
        t = start_tick(pl, ticks_mm, p.j)
        if t >= len(lat):
            return None
        e_lat, e_head = p.end_error
        if abs(lat[t] - e_lat) + abs(head[t] - e_head) * CARRY_LOOK_MM > PARTED_MM:
            return n
    return None


def end_overrun_mm(rep: Replay, pl: Plan) -> float:
    """How far the replay's last pose is past the plan's end, along the plan's last heading
    (< 0: short of it)."""
    th = float(pl.heading_rad[-1])
    return float((rep.x_mm[-1] - pl.x_mm[-1]) * math.cos(th) + (rep.y_mm[-1] - pl.y_mm[-1]) * math.sin(th))


def end_miss_mm(rep: Replay, pl: Plan) -> float:
    """Distance from the replay's last pose to the plan's end."""
    return float(math.hypot(rep.x_mm[-1] - pl.x_mm[-1], rep.y_mm[-1] - pl.y_mm[-1]))


def _end_on_plan(rb, pl: Plan, pieces, segments, image, rep, cap, creep, path: Path):
    """The run ends where the plan ends: the fit places the end from its model of the ticks;
    what the replay then shows past (or short of) it comes off (or onto) the last segment's
    length, a unit at a time, measured again, END_PASSES times at most. The last segment runs
    at creep speed and ends exactly on its length (the executor clips the last tick), so
    moving its end moves the run's end by as much along the path; the speeds stay."""
    for _ in range(END_PASSES):
        along = end_overrun_mm(rep, pl)
        last = pieces[-1]
        unit_mm = 2.0 ** (last.shift - 16)
        du = int(round(along / unit_mm))
        if du == 0 or not 0 < last.length_u - du <= sched.MAX_SEGMENT_U:
            break
        moved = within_table(replace(last, length_u=last.length_u - du), int(rb.table.kappa_max_q32))
        trial = pieces[:-1] + [moved]
        segs, img = _speed_profile(rb, pl, trial, cap, creep, path)
        r = replay(img, path.pose0)
        if abs(end_overrun_mm(r, pl)) >= abs(along):
            break
        pieces, segments, image, rep = trial, segs, img, r
    return pieces, segments, image, rep


def run_estimate_s(robot, pl: Plan, cap, creep_mm_s: float, speed_mm_s: float) -> float:
    """About how long the run takes: the speed envelope (ramps up from rest and down to creep
    at the robot's acceleration, the wheels' caps), never below the format's slowest step."""
    s = pl.s_mm
    a = robot.drive.accel_mm_s2
    env = envelope_mm_s(s, np.minimum(cap, speed_mm_s), creep_mm_s, a)
    v = np.maximum(np.minimum(env, np.sqrt(2 * a * s) + creep_mm_s), TICK_HZ / 4096)
    return float(np.sum(np.diff(s) / ((v[:-1] + v[1:]) / 2)))


def _check_duration(robot, pl: Plan, cap, creep_mm_s: float, speed_mm_s: float, path: Path) -> None:
    """A run longer than MAX_RUN_S is refused before any fit: its replay alone would take
    minutes, and no robot runs a schedule for hours."""
    t = run_estimate_s(robot, pl, cap, creep_mm_s, speed_mm_s)
    if t > MAX_RUN_S:
        raise UserError(f"{path.option}: the run would take about {t:.0f} s at these speeds ({pl.length_mm:.0f} mm at "
                        f"up to {speed_mm_s:g} mm/s, drive.accel_mm_s2 {robot.drive.accel_mm_s2:g}), beyond the "
                        f"{MAX_RUN_S:g} s a schedule may last (expected a shorter path, or a higher speed or "
                        "acceleration)")


def deviation_s_mm(rep: Replay) -> np.ndarray:
    """Where along the schedule each of replay_deviation_mm's points is (tick boundaries, then
    tick middles)."""
    s = rep.s_q16 / 65536.0
    return np.concatenate([s, s[:-1] + rep.ds_q16 / 65536.0 / 2])


def _speed_profile(rb, pl: Plan, pieces, cap, creep, path: Path):
    """(segments, image): each piece's speed (_targets), then every tick's wheel speed in the
    firmware's arithmetic at the curvature the firmware commands (its lead): where a wheel is
    over its limit, that segment and the one before it slow down, and again."""
    robot = rb.robot
    steps = _targets(rb, pl, pieces, cap, creep)
    n = 0
    while True:
        segments = [Segment(p.length_u, st, p.kappa0_q32, p.slope, coarse=p.coarse) for p, st in zip(pieces, steps)]
        # slowed for the wheels, the run may outgrow MAX_RUN_S (each segment at its step, the
        # ramps left out: at least this long); checked before its ticks are stepped through
        least_s = sum(g.length_q16 / 65536 / (g.step_q12 / 4096) for g in segments) / TICK_HZ
        if n and least_s > MAX_RUN_S:
            raise UserError(f"{path.option}: keeping every wheel within motor.max_wheel_speed_mm_s "
                            f"({robot.motor.max_wheel_speed_mm_s:g} mm/s) slows the run to over {least_s:.0f} s, "
                            f"beyond the {MAX_RUN_S:g} s a schedule may last (expected a larger "
                            f"motor.max_wheel_speed_mm_s in {robot.path}, or a shorter path)")
        image = _encode(robot, segments, 0, path)
        over = _wheel_over(rb, image)
        if not over:
            return segments, image
        if all(steps[k] == 1 for m in over for k in (m - 1, m) if 0 <= k < len(steps)):
            # the slowest step the format has is still too fast for a wheel there
            raise UserError(f"{path.option}: even at the format's slowest speed ({TICK_HZ / 4096:.4f} mm/s) a wheel "
                            f"exceeds motor.max_wheel_speed_mm_s ({robot.motor.max_wheel_speed_mm_s:g}) on segment "
                            f"{over[0]} (expected a larger motor.max_wheel_speed_mm_s in {robot.path})")
        # a little at first (the first passes settle the lead's look into the next segment),
        # then by a quarter a pass: a bounded number of passes reaches the slowest step
        num, den = (97, 100) if n < SPEED_PASSES else (3, 4)
        n += 1
        for m in over:
            for k in (m - 1, m):
                if 0 <= k < len(steps):
                    steps[k] = max(1, steps[k] * num // den)


# ---- what the schedule asks of the robot and the chip ----------------------------------------------
FOLLOW_MM = 1.0                     # a plan further than this from the path somewhere is worth a warning


def departure_note(sch: Schedule) -> str | None:
    """One sentence when the plan strays more than FOLLOW_MM from the path: where and by how
    much, and why (an infeasible stretch, else the modules' swing)."""
    mm, s, x, y = sch.departure_at()
    if mm <= FOLLOW_MM:
        return None
    pl = sch.plan
    at = float(pl.ideal_s_mm[min(int(np.searchsorted(pl.s_mm, s)), len(pl.s_mm) - 1)])
    approach = 0.5 / pl.limits.kappa_max_per_mm          # the follower's approach distance
    cause = None
    for rj in pl.rejoins:                                  # a stretch, up to where it is rejoined
        st = rj.stretch
        end = math.inf if rj.after_mm is None else st.start_mm + st.length_mm + rj.after_mm
        if st.start_mm - approach <= at <= end:
            cause = st
    if cause is not None and cause.kind == "curvature":
        radius = 1 / cause.limit
        why = (f"curvature beyond 1/radius_min (radius {radius:.1f} mm) from s = {cause.start_mm:.0f} mm of the "
               f"path for {cause.length_mm:.0f} mm")
        if cause.start_mm == 0 and sch.path.description.startswith("Archimedean spiral"):
            fix = ("a spiral's centre is always tighter than the robot turns: the plan cuts it and rejoins the "
                   "spiral after it, nothing to change unless the centre itself must be driven")
        else:
            fix = f"to follow it, keep the path's radius >= {radius:.1f} mm there"
    elif cause is not None:
        why = (f"a curvature change faster than the servos' slew from s = {cause.start_mm:.0f} mm of the path for "
               f"{cause.length_mm:.0f} mm")
        fix = "to follow it, a lower --speed-mm-s, or a faster servo.slew_deg_per_s if the servos have it"
    else:
        why = "the steering's slide of the chassis (the modules' swing) where the curvature changes"
        fix = "a gentler curvature change there follows it closer"
    return (f"the robot cannot follow this path within {FOLLOW_MM:g} mm: the plan is {mm:.1f} mm off it at "
            f"s = {s:.0f} mm (x {x:.1f}, y {y:.1f} mm), from {why}: {fix}")


def scale_note(robot, path: Path) -> str | None:
    """One sentence when the path is shorter than the robot (a path in metres looks like that)."""
    wheelbase = kinematics.wheelbase_mm(robot.geometry)
    if path.length_mm >= wheelbase:
        return None
    return (f"the path is {path.length_mm:.1f} mm long, shorter than the robot (wheelbase {wheelbase:.1f} mm): "
            "lengths are in mm (a path in metres?)")


# avr-gcc's largest object: sizeof and pointer differences are 16-bit signed (PTRDIFF_MAX), so one
# array, the built-in schedule's among them, holds at most 32,767 bytes on every AVR part.
ARRAY_MAX_BYTES = 32_767


def builtin_room_bytes(part=None) -> tuple[int, str]:
    """(bytes, why) of the largest schedule image a firmware for `part` (the default part when
    None) can build in: the tightest of avr-gcc's one-array limit, what `lpm` reads (the first
    64 KiB) beside a firmware at its flash budget, and the part's flash beside the same."""
    part = part or _mcu.default()
    budget = target.FLASH_BUDGET_BYTES
    return min(
        (ARRAY_MAX_BYTES, f"the {ARRAY_MAX_BYTES} B one array holds (avr-gcc's largest object)"),
        (part.lpm_limit_bytes - budget, f"the {part.lpm_limit_bytes - budget} B of the {part.title}'s first "
         f"{part.lpm_limit_bytes // 1024} KiB (what lpm reads) beside the firmware's {budget} B budget"),
        (part.flash_bytes - budget, f"the {part.flash_bytes - budget} B of the {part.title}'s flash "
         f"({part.flash_bytes} B) beside the firmware's {budget} B budget"),
        key=lambda room: room[0])


def size_notes(image: bytes, part=None) -> tuple[list[str], str | None]:
    """(warnings, error) for where the image fits: the EEPROM's schedule area (an upload), and
    built into the firmware for `part` (builtin_room_bytes); the error when it fits neither."""
    n = len(image)
    warn = []
    room, why = builtin_room_bytes(part)
    if n > store.AREA_BYTES:            # the EEPROM area is far below any built-in room
        if n > room:
            return warn, (f"the schedule image is {n} B: over {why}, so it cannot be built in, and over the "
                          f"EEPROM schedule area ({store.AREA_BYTES} B) omnigen upload writes")
        warn.append(f"the schedule image is {n} B, over the EEPROM schedule area ({store.AREA_BYTES} B): it can "
                    "be built in (omnigen generate), not uploaded")
    return warn, None


def _encode(robot, segments, ticks: int, path: Path) -> bytes:
    try:
        return sched.encode(segments, accel_step_q16(robot), ticks, robot.drive.max_speed_mm_s,
                            robot.motor.max_wheel_speed_mm_s, identity.plan_hash(robot), robot.name)
    except sched.FormatRangeError as e:
        raise UserError(f"{path.option}: the schedule leaves the format's range ({e}; expected a shorter "
                        "or simpler path, or a larger --tolerance-mm)") from None


# ---- rendering -------------------------------------------------------------------------------------------
def _fmt(value: float, spec: str) -> str:
    return format(value, spec)


KIND_NAMES = {sched.KIND_ARC: "arc", sched.KIND_CRAB: "crab"}


def schedule_context(sch: Schedule, source_name: str | None = None) -> dict:
    """The templates' values for schedule.h and schedule.c (omnigen.gen.sources renders them,
    with schedule.bin the image itself): a pure function of its inputs."""

    robot, pl, rep = sch.robot, sch.plan, sch.replay
    image = sch.image
    report = sch.report()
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
    at = sched.HEADER_BYTES
    n = 0                               # the segment driven next (a REPEAT's passes counted)
    for i, seg in enumerate(getattr(sch, "image_records", sch.segments)):
        if seg.is_repeat:
            end = n + seg.period * seg.passes
            segs.append({"i": i, "repeat": True, "period": seg.period, "passes": seg.passes,
                         "s0": _fmt(sch.segment_s_mm[n], ".3f"), "s1": _fmt(sch.segment_s_mm[end], ".3f"),
                         "bytes": list(image[at:at + sched.SEGMENT_BYTES])})
            n = end
            at += sched.SEGMENT_BYTES
            continue
        i_s, n = n, n + 1
        g = sched.sched_decode(seg.pack())
        desc = (f"kappa {seg.a / 2**32:.6e} -> {sched.sched_value_at(g, g.len_q16) / 2**32:.6e} /mm"
                if seg.kind == sched.KIND_ARC else f"crab {seg.a / 100:.2f} deg"
                + (f", plan heading {seg.b / 100:.2f} deg" if seg.heading else ""))
        segs.append({"i": i, "s0": _fmt(sch.segment_s_mm[i_s], ".3f"), "s1": _fmt(sch.segment_s_mm[i_s + 1], ".3f"),
                     "what": desc + (", reverse" if seg.reverse else "") + (f", cusp ({seg.settle} ticks)" if seg.cusp else ""),
                     "speed": _fmt(seg.step_q12 / 4096 * TICK_HZ, ".2f"), "unit": "1/16" if seg.coarse else "1/256",
                     "bytes": list(image[at:at + sched.SEGMENT_BYTES])})
        at += sched.SEGMENT_BYTES
    ctx = dict(
        source=source_name or robot.path, robot=robot, format_version=sched.FORMAT_VERSION,
        image_format=image[2],
        path_description=sch.path.description, planner=pl.planner,
        speed=_fmt(sch.speed_mm_s, "g"), accel=_fmt(robot.drive.accel_mm_s2, "g"),
        creep=_fmt(creep_speed_mm_s(robot, sch.speed_mm_s), "g"), tolerance=("none (legs encoded exactly)" if sch.tolerance_mm is None
                                                                 else _fmt(sch.tolerance_mm, "g") + " mm"),
        radius_min=_fmt(1.0 / pl.limits.kappa_max_per_mm, ".3f"), slew=_fmt(robot.servo.slew_deg_per_s, "g"),
        wheel_limit=_fmt(min(robot.motor.max_wheel_speed_mm_s, robot.motor.full_duty_speed_mm_s), "g"),
        tick_hz=TICK_HZ, max_dev=_fmt(report["max_deviation_mm"], ".4f"),
        rms_dev=_fmt(report["rms_deviation_mm"], ".4f"), image_bytes=len(image),
        length=_fmt(sch.length_mm, ".3f"), duration=_fmt(sch.duration_s, ".2f"), ticks=rep.ticks,
        departure=_fmt(report["departure_mm"], ".1f"), infeasible=_fmt(report["infeasible_mm"], ".1f"),
        stretches=stretches, segments=segs, segment_bytes=sched.SEGMENT_BYTES, header_bytes_n=sched.HEADER_BYTES,
        plan_id=identity.plan_id(robot), crc=sch.crc,
        header_bytes=list(image[:sched.HEADER_BYTES]), crc_bytes=list(image[-sched.CRC_BYTES:]))
    return ctx


def default_path(robot) -> Path:
    """The product's default run: the paper's Archimedean spiral, 5 turns, spaced by the robot's
    width over the wheels (the floor covered once)."""
    return spiral(kinematics.width_over_wheels_mm(robot.geometry), 5)


def default_schedule(robot) -> Schedule:
    """The default run's schedule (spiral, 5 turns, track planner, the robot's max speed)."""
    return schedule_for(robot, default_path(robot))


# ---- the planned poses, exported ------------------------------------------------------------------------
EXPORT_STEP_MM = 10.0
EXPORT_COLUMNS = ("s_mm", "x_mm", "y_mm", "heading_deg", "kappa_per_mm", "speed_mm_s", "t_s")


def export_poses(sch: Schedule, step_mm: float = EXPORT_STEP_MM) -> dict[str, np.ndarray]:
    """The planned poses every step_mm along the plan (and at its end): the chassis centre's
    position, the heading, the planned curvature, and the speed and time of the replay there
    (the schedule's s is the plan's to a fraction of a mm)."""
    pl, rep = sch.plan, sch.replay
    s = np.arange(0.0, pl.length_mm, step_mm)
    s = np.append(s, pl.length_mm) if len(s) == 0 or s[-1] < pl.length_mm else s
    s_rep = rep.s_q16 / 65536.0
    t_rep = np.arange(len(s_rep)) / TICK_HZ
    speed_tick = np.concatenate([rep.ds_q16 / 65536.0 * TICK_HZ, [0.0]])    # per tick boundary: the next tick's
    at = np.clip(np.searchsorted(s_rep, s, side="right") - 1, 0, len(s_rep) - 1)
    return {"s_mm": s,
            "x_mm": np.interp(s, pl.s_mm, pl.chassis_x_mm), "y_mm": np.interp(s, pl.s_mm, pl.chassis_y_mm),
            "heading_deg": np.degrees(np.interp(s, pl.s_mm, pl.heading_rad)),
            "kappa_per_mm": np.interp(s, pl.s_mm, pl.kappa_per_mm),
            "speed_mm_s": speed_tick[at], "t_s": np.interp(s, s_rep, t_rep)}


def export_text(sch: Schedule, suffix: str) -> str:
    """export_poses as CSV (a header of EXPORT_COLUMNS) or GeoJSON (a FeatureCollection: the
    path as a LineString, each pose a Point with the rest as properties; coordinates in mm)."""
    import json
    cols = export_poses(sch)
    rows = list(zip(*(cols[c] for c in EXPORT_COLUMNS)))
    if suffix == ".csv":
        lines = [",".join(EXPORT_COLUMNS)]
        lines += [",".join(f"{v:.6g}" if c in ("kappa_per_mm",) else f"{v:.3f}" for c, v in zip(EXPORT_COLUMNS, r))
                  for r in rows]
        return "\n".join(lines) + "\n"
    line = {"type": "Feature", "geometry": {"type": "LineString",
                                            "coordinates": [[round(r[1], 3), round(r[2], 3)] for r in rows]},
            "properties": {"name": sch.path.description, "units": "mm", "step_mm": EXPORT_STEP_MM}}
    points = [{"type": "Feature", "geometry": {"type": "Point", "coordinates": [round(r[1], 3), round(r[2], 3)]},
               "properties": {c: (float(f"{v:.6g}") if c == "kappa_per_mm" else round(float(v), 3))
                              for c, v in zip(EXPORT_COLUMNS, r) if c not in ("x_mm", "y_mm")}}
              for r in rows]
    return json.dumps({"type": "FeatureCollection", "features": [line, *points]}, allow_nan=False) + "\n"
