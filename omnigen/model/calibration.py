"""Motor calibration from distances measured on the floor (`omnigen calibrate motors`; the maths
in docs/bringup.md#the-motor-calibrations-maths).

Three runs: a straight one, a left and a right circle at one radius. Each is `drive R V` for a
number of ticks, then `drive R 0`: the firmware ramps up and down at drive.accel_mm_s2, and the
distance it commands (the chassis centre's, the sum of its per-tick steps) follows from its own
integer arithmetic, reproduced here (`run_speeds`). The host cannot make a run last an exact
number of ticks, so the ticks are found afterwards from the status lines polled during the run
(`reconstruct`): every sample's tick and speed must match.

A motor side whose speed is e times what the firmware commands (e = its true gain over the gain
set) moves the chassis centre f = w_left·e_left + w_right·e_right times the commanded distance,
the weights of the run's steering (`side_weights`): ½ and ½ straight, the inner side lighter on
a circle. Three measured factors give e_left and e_right (`solve`), the new gains being the old
times e.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import footprint, kinematics
from ..twin import kin
from .chassis import LAYOUT
from ..errors import ParamError
from ..twin.fixmul import fixmul_u32_u16_shr16
# the turn bounds live with the defaults the parser states (no numpy there)
from ..generator_defaults import FULL_TURN_DEG, TURN_MAX_DEG, TURN_MIN_DEG  # noqa: F401
from ..target import TICK_HZ

Q16 = 1 << 16
RATIO_ONE_Q14 = 1 << 14
# A run may go this much farther than commanded when the gains are that far off: the room
# check (`space_needed_mm`) allows for it.
RUN_MARGIN = 1.25


# ---- twins of the live drive: firmware/core/line.c line_kappa_q32, control.c step_of, ramp ----------
def kappa_q32(radius_mm: float) -> int:
    """`drive R V`'s κ·2³²: round(2³²/R) as line_kappa_q32 computes it; 0 for inf."""
    if math.isinf(radius_mm):
        return 0
    r = abs(int(radius_mm))
    q = (2**32 + r // 2) // r
    return -q if radius_mm < 0 else q


def step_q16(speed_mm_s: int) -> int:
    """control.c step_of: |V| mm/s as mm/tick·2^16, rounded."""
    v = abs(int(speed_mm_s))
    return ((v << 15) + 12) // 25


def accel_q16(accel_mm_s2: int) -> int:
    """control.c control_set_drive: drive.accel_mm_s2 as a step change per tick, at least 1."""
    return max(1, (int(accel_mm_s2) * 65536 + 1250) // 2500)


def status_v(speed_q16: int) -> int:
    """The status line's `v`: mm/s, truncated toward zero (protocol.c status_line)."""
    return (abs(speed_q16) * TICK_HZ) >> 16


def _ramp(speed: int, target: int, a: int) -> int:
    if target > speed:
        return speed + a if target - speed > a else target
    return speed - a if speed - target > a else target


def run_speeds(step: int, accel: int, drive_ticks: int) -> list[int]:
    """The chassis step (mm/tick·2^16) of every tick of a run: `drive_ticks` ticks toward
    `step` from a standstill, then toward 0 until stopped. Index 0 is the run's first tick."""
    out, speed = [], 0
    for _ in range(drive_ticks):
        speed = _ramp(speed, step, accel)
        out.append(speed)
    while speed:
        speed = _ramp(speed, 0, accel)
        out.append(speed)
    return out


def commanded_mm(speeds) -> float:
    """The distance the motors are commanded over these ticks: each tick's step drives the frame
    after it, but the tick that reaches 0 switches the motors off at once, in the frame that
    carries the last step (control_tick's motor_off): that one is never driven."""
    last = next((s for s in reversed(speeds) if s), 0)
    return (sum(speeds) - last) / Q16


def plan_ticks(step: int, accel: int, distance_mm: float) -> int:
    """The drive ticks whose run commands the distance nearest `distance_mm`."""
    best, best_err, n = 1, math.inf, 1
    while True:
        err = commanded_mm(run_speeds(step, accel, n)) - distance_mm
        if abs(err) < best_err:
            best, best_err = n, abs(err)
        if err > 0:
            return best
        # a tick at full speed adds `step`: jump close, then walk
        n = max(n + 1, n + int(-err * Q16 / step) - 2)


def wheel_ok(table, max_wheel_step_q16: int, kappa: int, speed_mm_s: int) -> bool:
    """control.c control_drive's wheel check: the faster side's step within the wheel limit."""
    _, ratio = kin.kin_lookup(table, [kappa])
    return fixmul_u32_u16_shr16(step_q16(speed_mm_s) << 2, int(ratio[:, 0].max())) <= max_wheel_step_q16


# ---- a run's ticks, from the status lines polled during it -----------------------------------------
@dataclass(frozen=True)
class Run:
    start_tick: int          # the status `t` of the run's first tick
    drive_ticks: int         # ticks toward the speed before `drive R 0` took over
    speeds: tuple            # run_speeds
    commanded_mm: float


def reconstruct(samples, step: int, accel: int, start_ticks, stop_ticks) -> list[Run]:
    """Every run consistent with the samples [(t, v)]: started at a tick of `start_ticks` (the
    first tick after `drive R V` was taken), slowing from a tick of `stop_ticks` (the first
    after `drive R 0`); each sample's v must be the run's at its tick (0 outside it)."""
    found = []
    t = np.array([s[0] for s in samples], dtype=np.int64)
    v = np.array([s[1] for s in samples], dtype=np.int64)
    for t0 in start_ticks:
        for t1 in stop_ticks:
            if t1 <= t0:
                continue
            speeds = run_speeds(step, accel, t1 - t0)
            mm_s = np.array([status_v(s) for s in speeds] + [0], dtype=np.int64)
            k = np.clip(t - t0, -1, len(speeds))
            want = np.where(k < 0, 0, mm_s[np.minimum(k, len(speeds))])
            if np.array_equal(want, v):
                found.append(Run(t0, t1 - t0, tuple(speeds), commanded_mm(speeds)))
    return found


# ---- the chassis speed from the side speeds -----------------------------------------------------------
def side_weights(robot, table, kappa: int) -> tuple[float, float]:
    """(w_left, w_right): the chassis centre's speed over the commanded one is
    w_left·e_left + w_right·e_right when each side runs e times its commanded speed.

    On an arc every wheel rolls about the turn's centre B at distance ρ_i = |R|·r_i (r_i the
    model's speed ratio); a side is commanded V·c_side (c the firmware's ratio) and runs
    V·c·e. The motors push each wheel by the same stiffness times its speed error, so the
    moments about B balance when ω = Σ ρ_i v_i / Σ ρ_i²: the chassis speed ω|R| is
    V·Σ r_i c_i e_i / Σ r_i². Straight: r = c = 1, the weights ½ and ½."""
    if kappa == 0:
        return 0.5, 0.5
    r = kinematics.inverse(robot.geometry, kappa / 2**32).speed_ratio[:, 0]
    _, ratio = kin.kin_lookup(table, [kappa])
    c = {"left": ratio[0, 0] / RATIO_ONE_Q14, "right": ratio[1, 0] / RATIO_ONE_Q14}
    norm = float(np.sum(r**2))
    w = {side: sum(float(r[i]) * c[side] for i, m in enumerate(LAYOUT) if m.side == side) / norm
         for side in ("left", "right")}
    return float(w["left"]), float(w["right"])


@dataclass(frozen=True)
class Solution:
    e_left: float            # each side's true speed over the commanded one
    e_right: float
    scrub: float             # the circles' distance over what e_left, e_right predict (1: none)


def solve(f_straight: float, f_left: float, f_right: float, w_straight, w_left, w_right) -> Solution:
    """The side factors from three runs' measured / commanded distances. The straight run sets
    their mean; the two circles, whose ratio is free of any loss common to both (the wheels'
    scrub on a curve), set their balance:
        u = e_left / e_right:  f_left / f_right = (wl_L·u + wl_R) / (wr_L·u + wr_R)
        e_right = f_straight / (ws_L·u + ws_R),  e_left = u·e_right."""
    for name, f in (("straight", f_straight), ("left", f_left), ("right", f_right)):
        if not (math.isfinite(f) and f > 0):
            raise ParamError("measured_mm", f"the {name} run's measured distance is not positive (got a factor "
                             f"{f:g}; expected the distance the robot travelled)", f)
    q = f_left / f_right
    den = q * w_right[0] - w_left[0]
    num = w_left[1] - q * w_right[1]
    if abs(w_left[0] - w_right[0]) < 1e-3:
        raise ParamError("radius_mm", "too large: a left and a right circle weigh the sides alike (expected a "
                         "radius nearer radius_min)")
    u = num / den if den else math.inf
    if not (math.isfinite(u) and u > 0):
        raise ParamError("measured_mm", f"the circles' distances cannot come from two motor sides (left over "
                         f"right {q:.4f}; expected the left and the right circle's measures in that order)", q)
    e_right = f_straight / (w_straight[0] * u + w_straight[1])
    e_left = u * e_right
    scrub = f_left / (w_left[0] * e_left + w_left[1] * e_right)
    return Solution(float(e_left), float(e_right), float(scrub))


# ---- what the person measures ----------------------------------------------------------------------------
def arc_mm(radius_mm: float, measured_mm: float, turn_deg: float) -> float:
    """The distance the chassis centre A travelled on a circle of |radius_mm| from what the
    person measured between the start and the end mark of A: the chord (turns up to
    TURN_MAX_DEG), or for a full circle the gap, > 0 past the start, < 0 short of it."""
    r = abs(radius_mm)
    if turn_deg == FULL_TURN_DEG:
        if abs(measured_mm) > r:
            raise ParamError("measured_mm", f"a gap of {measured_mm:g} mm after a full circle of radius {r:g} mm "
                             f"(expected under {r:g} mm: the distance from the start mark to the end mark of A)",
                             measured_mm)
        return r * (2 * math.pi + 2 * math.asin(measured_mm / (2 * r)))
    if not 0 < measured_mm <= 2 * r:
        raise ParamError("measured_mm", f"a chord of {measured_mm:g} mm on a circle of radius {r:g} mm (expected "
                         f"0 < chord <= {2 * r:g} mm: the distance from the start mark to the end mark of A)",
                         measured_mm)
    return r * 2 * math.asin(measured_mm / (2 * r))


# ---- the room a run needs -----------------------------------------------------------------------------------
def space_needed_mm(robot, radius_mm: float, length_mm: float) -> float:
    """How far beyond the robot's outline at its start (ahead, behind, to either side) a run of
    the chassis centre along `length_mm` (RUN_MARGIN more, at most a full circle) on a circle of
    `radius_mm` (inf: straight ahead) sweeps the floor."""
    g = robot.geometry
    straight = kinematics.inverse(g, [0.0]).servo_deg
    start = footprint.footprint(robot, straight[:, 0]).bounds
    s = np.linspace(0.0, length_mm * RUN_MARGIN, 400)
    if math.isinf(radius_mm):
        x, y, th = s, np.zeros_like(s), np.zeros_like(s)
        servo = np.repeat(straight, s.size, axis=1)
    else:
        th = np.minimum(s / abs(radius_mm), 2 * math.pi) * np.sign(radius_mm)
        x, y = radius_mm * np.sin(th), radius_mm * (1 - np.cos(th))
        servo = np.repeat(kinematics.inverse(g, [1.0 / radius_mm]).servo_deg, s.size, axis=1)
    # the servos swing in place first, then the run
    x, y, th = np.r_[0.0, x], np.r_[0.0, y], np.r_[0.0, th]
    servo = np.concatenate([straight, servo], axis=1)
    xmin, ymin, xmax, ymax = footprint.swept_area(robot, x, y, th, servo).bounds
    return max(0.0, xmax - start[2], start[0] - xmin, ymax - start[3], start[1] - ymin)
