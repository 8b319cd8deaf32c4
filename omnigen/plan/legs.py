"""Legs: the coverage planner's unit of motion, and where a sequence of them takes the robot.

A plan is a sequence of `Leg`s, each an ARC (robot-frame curvature linear in the chassis' arc
length s) or a CRAB (all four wheels parallel at a heading phi relative to the chassis, the
chassis translating), forward or reverse. Between two legs the robot stops and steers (a cusp)
when the direction or the kind changes or the steering differs at the joint; otherwise it
drives on.

The motion model follows omnigen.model.drive_model's physics (the forward model, weighted least
squares, integrated into a pose), so a plan's poses are those the simulator gives for ideal
commands:

- arc: A moves along its heading (backwards in reverse), theta' = +kappa (reverse: -kappa), and
  slides sideways by kinematics.swing_offset_mm as the curvature changes
  (planner.chassis_path);
- crab: the chassis translates at world angle theta + phi (+ pi reversed), no rotation;
- a cusp's steering swing: the servos move towards their new angles at servo.slew_deg_per_s
  each (after the dead time), the wheels not driven; the offset modules' contact points swing
  about their servo axes and, since the wheels do not slide sideways, move the chassis. Into a
  crab at phi that is a yaw of about -0.394 phi (paper robot), no translation; it returns when
  phi returns to 0 (`crab_yaw_rad`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model import kinematics
from ..model.drive_model import integrate_pose
from .planner import Limits, chassis_path

KINDS = ("arc", "crab")
ARC_SAMPLE_MM = 10.0            # sample spacing along arcs (straight legs need only their ends)
ARC_SAMPLE_RAD = math.radians(2.0)  # ...and at most this much heading change per sample
SWING_STEP_DEG = 0.05           # servo motion per integration step of a swing
SWING_SAMPLE_DEG = 1.0          # ...and per output sample (for the sweep)
SAME_STEERING_DEG = 1e-6        # servo angles closer than this need no swing


@dataclass(frozen=True)
class Leg:
    kind: str                 # "arc" or "crab"
    reverse: bool             # motors run backwards
    length_mm: float          # > 0: arc: the schedule's arc length s (chassis speed at A, integrated); crab: translation distance
    kappa0_per_mm: float = 0.  # arc: robot-frame curvature at the start (1/mm; > 0: centre on the robot's left)
    kappa1_per_mm: float = 0.  # arc: at the end; linear in s in between
    phi_deg: float = 0.       # crab: wheel heading relative to the chassis x axis, CCW positive

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"leg kind {self.kind!r} (expected one of {KINDS})")
        if not (math.isfinite(self.length_mm) and self.length_mm > 0):
            raise ValueError(f"leg length {self.length_mm!r} (expected > 0 mm)")

    @property
    def straight(self) -> bool:
        return self.kind == "arc" and self.kappa0_per_mm == 0.0 and self.kappa1_per_mm == 0.0


def arc(length_mm: float, kappa0_per_mm: float = 0.0, kappa1_per_mm: float | None = None,
        reverse: bool = False) -> Leg:
    return Leg("arc", reverse, float(length_mm), float(kappa0_per_mm),
               float(kappa0_per_mm if kappa1_per_mm is None else kappa1_per_mm))


def crab(length_mm: float, phi_deg: float, reverse: bool = False) -> Leg:
    return Leg("crab", reverse, float(length_mm), phi_deg=float(phi_deg))


# ---- steering ---------------------------------------------------------------------------------
def straight_servo_deg(robot) -> np.ndarray:
    """The four servo angles (FL, FR, RL, RR) at straight ahead."""
    return kinematics.inverse(robot.geometry, [0.0]).servo_deg[:, 0].copy()


def crab_servo_deg(robot, phi_deg: float) -> np.ndarray:
    """Servo angles with every wheel at heading phi: straight ahead + phi for every module
    (servo angles are counter-clockwise for all four, and a wheel's heading is its servo
    angle minus its straight-ahead angle)."""
    return straight_servo_deg(robot) + float(phi_deg)


def crab_range_deg(robot) -> tuple[float, float]:
    """The crab headings phi (deg, lo < 0 < hi) every module reaches: each servo within its
    window (kinematics.servo_window_deg: ±servo.max_deg of servo zero, and its pulse within the
    pulse limits for any trim the firmware accepts). The module whose straight-ahead angle is
    positive bounds +phi first (FL and RR of the paper robot: 36° - 12° = 24°), the others -phi."""
    lo, hi = -math.inf, math.inf
    for m, s0 in zip(kinematics.MODULES, straight_servo_deg(robot)):
        w_lo, w_hi = kinematics.servo_window_deg(robot, m)
        lo, hi = max(lo, w_lo - s0), min(hi, w_hi - s0)
    return float(lo), float(hi)


def leg_servo_deg(robot, leg: Leg, at: str = "start") -> np.ndarray:
    """The servo angles a leg steers at its start or end (4,)."""
    if leg.kind == "crab":
        return crab_servo_deg(robot, leg.phi_deg)
    k = leg.kappa0_per_mm if at == "start" else leg.kappa1_per_mm
    return kinematics.inverse(robot.geometry, [k]).servo_deg[:, 0]


def is_cusp(robot, prev: Leg | None, nxt: Leg) -> bool:
    """Does the robot stop between these legs? (direction, kind or steering changes)"""
    if prev is None:
        return True
    if prev.reverse != nxt.reverse or prev.kind != nxt.kind:
        return True
    if nxt.kind == "crab":
        return abs(prev.phi_deg - nxt.phi_deg) > SAME_STEERING_DEG
    return bool(np.max(np.abs(leg_servo_deg(robot, prev, "end") - leg_servo_deg(robot, nxt, "start")))
                > SAME_STEERING_DEG)


# ---- the swing of a cusp ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Swing:
    """Chassis poses while the servos slew from one steering to another, wheels not driven."""
    t_s: np.ndarray             # from the start of the motion (after the dead time)
    x_mm: np.ndarray
    y_mm: np.ndarray
    theta_rad: np.ndarray
    servo_deg: np.ndarray       # (4, M)
    slip_mm_s: np.ndarray       # forward model residual per step (M - 1,)


def swing(robot, servo_from, servo_to, pose=(0.0, 0.0, 0.0), step_deg: float = SWING_STEP_DEG,
          sample_deg: float = SWING_SAMPLE_DEG,
          weights=(kinematics.ROLLING_WEIGHT, kinematics.SLIDING_WEIGHT)) -> Swing:
    """Integrate the forward model over a servo swing: every servo moves towards its target at
    servo.slew_deg_per_s (as drive_model.servo_response does), the wheel speeds are zero. The
    twist is evaluated at each step's middle with that step's (constant) servo rates; poses
    are returned every sample_deg of the largest servo's motion (and at the end). `weights`:
    the contact model (rolling, side slip), the planner's unless given."""
    a0 = np.asarray(servo_from, dtype=float)
    d = np.asarray(servo_to, dtype=float) - a0
    slew = robot.servo.slew_deg_per_s
    big = float(np.max(np.abs(d)))
    if big <= SAME_STEERING_DEG:
        th = np.array([pose[2]])
        return Swing(np.zeros(1), np.array([pose[0]]), np.array([pose[1]]), th, a0[:, None], np.zeros(0))
    t_end = big / slew
    # each servo's rate is constant between the moments the servos finish: put those on the grid
    finish = np.abs(d) / slew
    t = np.unique(np.concatenate([np.linspace(0.0, t_end, max(2, math.ceil(big / step_deg)) + 1),
                                  finish[finish > 0]]))

    def angle(tt):
        return a0[:, None] + np.sign(d)[:, None] * np.minimum(slew * tt[None, :], np.abs(d)[:, None])

    mid = (t[:-1] + t[1:]) / 2
    rate = np.sign(d)[:, None] * slew * (slew * mid[None, :] < np.abs(d)[:, None])
    vx, vy, om, slip = kinematics.forward_batch(robot.geometry, angle(mid), rate, np.zeros((4, len(mid))), weights)
    x, y, th = integrate_pose(t, vx, vy, om, pose)
    keep = np.unique(np.concatenate([np.searchsorted(t, np.linspace(0.0, t_end, max(2, math.ceil(big / sample_deg)) + 1)),
                                     [len(t) - 1]]))
    keep = keep[keep < len(t)]
    return Swing(t[keep], x[keep], y[keep], th[keep], angle(t[keep]), slip)


def crab_yaw_rad(robot, phi_deg: float, weights=(kinematics.ROLLING_WEIGHT, kinematics.SLIDING_WEIGHT)) -> float:
    """Chassis rotation from straight ahead into a crab at phi (the forward model over the
    swing, with the contact `weights`; all four servos turn by phi at the same rate)."""
    s0 = straight_servo_deg(robot)
    return float(swing(robot, s0, s0 + phi_deg, weights=weights).theta_rad[-1])


def _robot_key(robot):
    """Robots are not hashable (their module table is a dict): key caches by what matters."""
    return (robot.sha256, robot.geometry, robot.servo, robot.drive, tuple(robot.modules.items()))


_YAW_TABLES: dict = {}
_LIMITS: dict = {}


def _yaw_table(robot):
    key = _robot_key(robot)
    if key not in _YAW_TABLES:
        _YAW_TABLES[key] = _build_yaw_table(robot)
    return _YAW_TABLES[key]


def _build_yaw_table(robot):
    lo, hi = crab_range_deg(robot)
    phi = np.linspace(lo, hi, 97)
    return phi, np.array([crab_yaw_rad(robot, p) for p in phi])


def crab_phi_for_travel_deg(robot, travel_deg: float) -> float:
    """The crab heading phi whose travel direction (relative to the heading before the switch
    from straight ahead) is travel_deg: phi + yaw(phi) = travel_deg. Clipped to the crab range."""
    phi, yaw = _yaw_table(robot)
    travel = phi + np.degrees(yaw)
    return float(np.interp(travel_deg, travel, phi))


def crab_travel_for_phi_deg(robot, phi_deg: float) -> float:
    """The travel direction of a crab at phi from straight ahead (phi + yaw(phi)), the inverse of
    crab_phi_for_travel_deg on the same table."""
    phi, yaw = _yaw_table(robot)
    return float(np.interp(phi_deg, phi, phi + np.degrees(yaw)))


def crab_travel_range_deg(robot) -> tuple[float, float]:
    """The travel directions a crab from straight ahead reaches (phi + yaw at the crab range)."""
    phi, yaw = _yaw_table(robot)
    travel = phi + np.degrees(yaw)
    return float(travel[0]), float(travel[-1])


# ---- a plan's motion ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Trajectory:
    """Where a plan takes the robot: samples of the chassis pose and the servo angles, swings
    included. Sweeping consecutive samples (footprint hulls) gives the covered area."""
    x_mm: np.ndarray
    y_mm: np.ndarray
    theta_rad: np.ndarray
    servo_deg: np.ndarray        # (4, N)
    leg: np.ndarray              # index of the leg each sample belongs to (its swing too)
    leg_end_pose: tuple          # (x, y, theta) at the end of each leg
    legs: tuple
    cusps: int                   # stops between legs (the start from rest is not one)
    length_mm: float             # driven: sum of the legs' lengths
    time_s: float                # drive ramps at cusps + servo swing time (see leg_time_s)
    s_mm: np.ndarray | None = None  # the schedule's arc length at each sample (constant over a swing)

    @property
    def end_pose(self) -> tuple[float, float, float]:
        return float(self.x_mm[-1]), float(self.y_mm[-1]), float(self.theta_rad[-1])

    @property
    def end_servo_deg(self) -> np.ndarray:
        return self.servo_deg[:, -1]


def limits_for(robot) -> Limits:
    """The planner's limits at the cruise speed (cached per robot)."""
    key = _robot_key(robot)
    if key not in _LIMITS:
        _LIMITS[key] = Limits.from_robot(robot, robot.drive.max_speed_mm_s)
    return _LIMITS[key]


def leg_speed_mm_s(robot, leg: Leg) -> float:
    """Cruise speed at A: drive.max_speed_mm_s, desaturated so no wheel exceeds its limit."""
    v = robot.drive.max_speed_mm_s
    wheel_max = min(robot.motor.max_wheel_speed_mm_s, robot.motor.full_duty_speed_mm_s)
    if leg.kind == "crab":
        return min(v, wheel_max)
    ratio = kinematics.inverse(robot.geometry, [leg.kappa0_per_mm, leg.kappa1_per_mm]).speed_ratio
    return float(min(v, wheel_max / float(np.max(ratio))))


def run_time_s(length_mm: float, speed_mm_s: float, accel_mm_s2: float) -> float:
    """From rest to rest over a distance: accelerate, cruise, brake (a triangle if too short)."""
    ramp = speed_mm_s ** 2 / accel_mm_s2
    if length_mm >= ramp:
        return length_mm / speed_mm_s + speed_mm_s / accel_mm_s2
    return 2.0 * math.sqrt(length_mm / accel_mm_s2)


def swing_time_s(robot, servo_from, servo_to) -> float:
    """Dead time plus the largest servo change over the slew rate."""
    big = float(np.max(np.abs(np.asarray(servo_to) - np.asarray(servo_from))))
    return robot.servo.dead_time_ms / 1000.0 + big / robot.servo.slew_deg_per_s


def _arc_samples(robot, leg: Leg, pose):
    """Poses along an arc leg from the actual start pose of A (servos already at kappa0)."""
    lim = limits_for(robot)
    k0, k1, L = leg.kappa0_per_mm, leg.kappa1_per_mm, leg.length_mm
    if k0 == 0.0 and k1 == 0.0:
        n = 1
    else:
        turn = (abs(k0) + abs(k1)) / 2 * L
        n = max(2, math.ceil(L / ARC_SAMPLE_MM), math.ceil(turn / ARC_SAMPLE_RAD))
    s = np.linspace(0.0, L, n + 1)
    k_nodes = k0 + (k1 - k0) * s / L
    k_step = (k_nodes[:-1] + k_nodes[1:]) / 2
    h = np.diff(s)
    sign = -1.0 if leg.reverse else 1.0
    # Reverse: the same motion seen from a frame turned by pi (theta_r = theta + pi, curvature
    # -kappa, swing offset Y(-kappa) = -Y(kappa)) is a forward one.
    th_r0 = pose[2] + (math.pi if leg.reverse else 0.0)
    kr_nodes, kr_step = sign * k_nodes, sign * k_step
    y0 = float(lim.swing_offset_mm(kr_nodes[0]))
    v0 = (pose[0] + math.sin(th_r0) * y0, pose[1] - math.cos(th_r0) * y0, th_r0)
    ax, ay = chassis_path(h, kr_step, kr_nodes, v0, lim)
    th = th_r0 + np.concatenate([[0.0], np.cumsum(kr_step * h)]) - (math.pi if leg.reverse else 0.0)
    servo = kinematics.inverse(robot.geometry, k_nodes).servo_deg
    return ax, ay, th, servo, s


def _crab_samples(robot, leg: Leg, pose):
    d = math.radians(leg.phi_deg) + pose[2] + (math.pi if leg.reverse else 0.0)
    x = pose[0] + np.array([0.0, leg.length_mm * math.cos(d)])
    y = pose[1] + np.array([0.0, leg.length_mm * math.sin(d)])
    servo = np.repeat(crab_servo_deg(robot, leg.phi_deg)[:, None], 2, axis=1)
    return x, y, np.full(2, pose[2]), servo, np.array([0.0, leg.length_mm])


def simulate(robot, legs, pose0=(0.0, 0.0, 0.0), servo0=None) -> Trajectory:
    """Drive a sequence of legs from rest at pose0 with the servos at servo0 (default: straight
    ahead). Before each leg whose steering differs from the servos' angles the servos swing
    (the chassis moves with them); consecutive legs without a cusp join continuously."""
    legs = tuple(legs)
    servo = straight_servo_deg(robot) if servo0 is None else np.asarray(servo0, dtype=float)
    pose = tuple(float(v) for v in pose0)
    xs, ys, ths, sv, idx = [np.array([pose[0]])], [np.array([pose[1]])], [np.array([pose[2]])], \
        [servo[:, None]], [np.array([0])]
    ss, s_done = [np.zeros(1)], 0.0
    ends = []
    cusps = 0
    time_s = 0.0
    run_mm, run_speed = 0.0, math.inf
    prev = None
    accel = robot.drive.accel_mm_s2
    for i, leg in enumerate(legs):
        stop = is_cusp(robot, prev, leg)
        if stop:
            if prev is not None:
                cusps += 1
            time_s += run_time_s(run_mm, run_speed, accel) if run_mm > 0 else 0.0
            run_mm, run_speed = 0.0, math.inf
            target = leg_servo_deg(robot, leg, "start")
            if np.max(np.abs(target - servo)) > SAME_STEERING_DEG or prev is not None:
                time_s += swing_time_s(robot, servo, target)
            sw = swing(robot, servo, target, pose)
            if len(sw.t_s) > 1:
                xs.append(sw.x_mm[1:]); ys.append(sw.y_mm[1:]); ths.append(sw.theta_rad[1:])
                sv.append(sw.servo_deg[:, 1:]); idx.append(np.full(len(sw.t_s) - 1, i))
                ss.append(np.full(len(sw.t_s) - 1, s_done))
                pose = (float(sw.x_mm[-1]), float(sw.y_mm[-1]), float(sw.theta_rad[-1]))
            servo = target
        x, y, th, s, along = (_crab_samples if leg.kind == "crab" else _arc_samples)(robot, leg, pose)
        xs.append(x[1:]); ys.append(y[1:]); ths.append(th[1:]); sv.append(s[:, 1:])
        idx.append(np.full(len(x) - 1, i))
        ss.append(s_done + along[1:])
        s_done += leg.length_mm
        pose = (float(x[-1]), float(y[-1]), float(th[-1]))
        servo = s[:, -1]
        ends.append(pose)
        run_mm += leg.length_mm
        run_speed = min(run_speed, leg_speed_mm_s(robot, leg))
        prev = leg
    if run_mm > 0:
        time_s += run_time_s(run_mm, run_speed, accel)
    return Trajectory(np.concatenate(xs), np.concatenate(ys), np.concatenate(ths), np.concatenate(sv, axis=1),
                      np.concatenate(idx), tuple(ends), legs, cusps, float(sum(lg.length_mm for lg in legs)),
                      float(time_s), np.concatenate(ss))
