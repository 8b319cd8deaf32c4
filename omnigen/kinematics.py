"""Float kinematic model of the four steered, driven wheel modules.

Frames and signs (docs/kinematics.md): robot frame x forward, y left, origin at the chassis
centre A; a signed radius R > 0 puts the centre of curvature B at (0, R); curvature
kappa = 1/R (1/mm), 0 = straight. Module order FL, FR, RL, RR.

The inverse model is the paper's triangle construction (Zheng 2013 §2.3.2) with the errata of
NOTES §1 fixed, written once in sympy for the front-left module (inner wheel when R > 0, outer
when R < 0) and carried to the other modules by the chassis' mirror symmetries:

    FR(kappa) = mirror_y FL(-kappa),  RL(kappa) = mirror_x FL(kappa),  RR(kappa) = FL(-kappa)

(a mirror turns counter-clockwise servo angles into clockwise ones: the sign flips).
`solve_general` is an independent check: root bracketing on "B lies on the wheel's axle line
through its contact point D", module by module, with no symmetry used.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp
from scipy.optimize import brentq

from .errors import UserError

MODULES = ("FL", "FR", "RL", "RR")
# Front (+1) / rear (-1) and left (+1) / right (-1) of each module.
SIDE_X = {"FL": 1, "FR": 1, "RL": -1, "RR": -1}
SIDE_Y = {"FL": 1, "FR": -1, "RL": 1, "RR": -1}

# ---- the closed form, once, in sympy ---------------------------------------------------------
r, L, alpha, l, gamma = sp.symbols("r L alpha l gamma", positive=True)


def _triangle_chain(angle_at_a, angle_at_d):
    """Paper §2.3.2 for one wheel kind. r = |R|; angles in radians.

    Returns (servo angle ∠DCG, BD). atan2 forms replace the paper's arcsines, whose branch
    flips (NOTES §1 items 4 and 8).
    """
    bc = sp.sqrt(L**2 + r**2 - 2 * L * r * sp.cos(angle_at_a))          # erratum 2
    abc = sp.atan2(L * sp.sin(angle_at_a), r - L * sp.cos(angle_at_a))   # ∠ABC
    # BD² - 2·BD·CD·cos∠BDC + CD² = BC², positive root (erratum 4).
    bd = l * sp.cos(angle_at_d) + sp.sqrt(bc**2 - l**2 * sp.sin(angle_at_d) ** 2)
    cbd = sp.atan2(l * sp.sin(angle_at_d), bd - l * sp.cos(angle_at_d))  # ∠CBD, acute
    bcd = sp.pi - angle_at_d - cbd                                        # ∠BCD
    return angle_at_a + abc - bcd, bd


# Inner wheel (B on the module's side): ∠BDC = 90° + ∠CDF (erratum 3).
SERVO_INNER, BD_INNER = _triangle_chain(alpha, sp.pi / 2 + gamma)
# Outer wheel: B across the chassis, so the angle at A is 180° - ∠BAC and ∠BDC = 90° - ∠CDF;
# the triangle is mirrored about AC, so the servo angle (counter-clockwise) changes sign.
_servo_outer, BD_OUTER = _triangle_chain(sp.pi - alpha, sp.pi / 2 - gamma)
SERVO_OUTER = -_servo_outer

_ARGS = (r, L, alpha, l, gamma)
_servo_inner_f = sp.lambdify(_ARGS, SERVO_INNER, "numpy")
_servo_outer_f = sp.lambdify(_ARGS, SERVO_OUTER, "numpy")
_bd_inner_f = sp.lambdify(_ARGS, BD_INNER, "numpy")
_bd_outer_f = sp.lambdify(_ARGS, BD_OUTER, "numpy")


def straight_servo_deg(geometry) -> float:
    """FL servo angle at straight ahead: ∠CDF - (90° - ∠BAC) (NOTES §1 item 5)."""
    return geometry.link_wheel_angle_deg - (90.0 - geometry.pivot_angle_deg)


def _params(geometry):
    return (geometry.pivot_distance_mm, math.radians(geometry.pivot_angle_deg),
            geometry.link_mm, math.radians(geometry.link_wheel_angle_deg))


def _fl(geometry, kappa):
    """FL servo angle (deg) and BD (mm; inf when straight) for an array of curvatures."""
    kappa = np.asarray(kappa, dtype=float)
    p = _params(geometry)
    servo = np.full(kappa.shape, straight_servo_deg(geometry))
    bd = np.full(kappa.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        radius = 1.0 / np.abs(kappa)
        inner, outer = kappa > 0, kappa < 0
        servo[inner] = np.degrees(_servo_inner_f(radius[inner], *p))
        servo[outer] = np.degrees(_servo_outer_f(radius[outer], *p))
        bd[inner] = _bd_inner_f(radius[inner], *p)
        bd[outer] = _bd_outer_f(radius[outer], *p)
    return servo, bd


def _wrap_heading(deg):
    """Wheel-plane direction into (-90°, 90°]."""
    h = np.mod(np.asarray(deg) + 90.0, 180.0) - 90.0
    return np.where(h == -90.0, 90.0, h)


@dataclass(frozen=True)
class ModuleStates:
    """Per-module arrays, shape (4, N) in MODULES order."""
    kappa_per_mm: np.ndarray
    servo_deg: np.ndarray
    heading_deg: np.ndarray
    speed_ratio: np.ndarray


def inverse(geometry, kappa_per_mm) -> ModuleStates:
    """Servo angles, wheel headings and speed ratios for each curvature (1/mm, signed)."""
    kappa = np.atleast_1d(np.asarray(kappa_per_mm, dtype=float))
    fl_s, fl_bd = _fl(geometry, kappa)
    fr_s, fr_bd = _fl(geometry, -kappa)
    servo = np.stack([fl_s, -fr_s, -fl_s, fr_s])
    bd = np.stack([fl_bd, fr_bd, fl_bd, fr_bd])
    with np.errstate(invalid="ignore"):
        ratio = np.where(kappa == 0, 1.0, bd * np.abs(kappa))
    # Wheel plane: link direction (polar angle of C plus servo) turned by ∓∠CDF.
    a = 90.0 - geometry.pivot_angle_deg
    g = geometry.link_wheel_angle_deg
    heading = np.stack([
        _wrap_heading(_pivot_polar_deg(a, m) + servo[i] - SIDE_X[m] * SIDE_Y[m] * g)
        for i, m in enumerate(MODULES)])
    return ModuleStates(kappa, servo, heading, ratio)


def _pivot_polar_deg(a_deg: float, module: str) -> float:
    x, y = SIDE_X[module] * math.cos(math.radians(a_deg)), SIDE_Y[module] * math.sin(math.radians(a_deg))
    return math.degrees(math.atan2(y, x))


def pivot_xy_mm(geometry, module: str) -> tuple[float, float]:
    a = math.radians(90.0 - geometry.pivot_angle_deg)
    d = geometry.pivot_distance_mm
    return SIDE_X[module] * d * math.cos(a), SIDE_Y[module] * d * math.sin(a)


def contact_xy_mm(geometry, module: str, servo_deg: float) -> tuple[float, float]:
    """Wheel contact point D for a servo angle."""
    cx, cy = pivot_xy_mm(geometry, module)
    t = math.radians(math.degrees(math.atan2(cy, cx)) + servo_deg)
    return cx + geometry.link_mm * math.cos(t), cy + geometry.link_mm * math.sin(t)


def width_over_wheels_mm(geometry) -> float:
    """Track at straight ahead (contact points) plus one wheel width: the swept width."""
    _, dy = contact_xy_mm(geometry, "FL", straight_servo_deg(geometry))
    return 2.0 * dy + geometry.wheel_width_mm


# ---- the independent general solver -----------------------------------------------------------
def _axle_miss_mm(geometry, module: str, servo_deg: float, radius_mm: float) -> float:
    """Signed distance of B = (0, R) from the axle line through D (zero when it lies on it)."""
    cx, cy = pivot_xy_mm(geometry, module)
    link = math.atan2(cy, cx) + math.radians(servo_deg)
    dx, dy = cx + geometry.link_mm * math.cos(link), cy + geometry.link_mm * math.sin(link)
    psi = link - SIDE_X[module] * SIDE_Y[module] * math.radians(geometry.link_wheel_angle_deg)
    # B - D projected on the rolling direction: zero iff B is on the axle (normal) line.
    return (0.0 - dx) * math.cos(psi) + (radius_mm - dy) * math.sin(psi)


def solve_general(geometry, module: str, radius_mm: float, xtol_deg: float = 1e-13) -> float:
    """Servo angle (deg) by root bracketing, the root continuous with straight ahead.

    Scans outward from the straight-ahead angle in 0.5° steps for the first sign change of the
    axle miss, then refines it with Brent's method.
    """
    zero = straight_servo_deg(geometry) * (1 if SIDE_X[module] * SIDE_Y[module] > 0 else -1)
    if math.isinf(radius_mm):
        return zero
    f = lambda s: _axle_miss_mm(geometry, module, s, radius_mm)  # noqa: E731
    f0 = f(zero)
    if f0 == 0.0:
        return zero
    for k in range(1, 360):
        for s in (zero + 0.5 * k, zero - 0.5 * k):
            if np.sign(f(s)) != np.sign(f0):
                lo, hi = sorted((s, s - 0.5 if s > zero else s + 0.5))
                return brentq(f, lo, hi, xtol=xtol_deg, rtol=4 * np.finfo(float).eps)
    raise ValueError(f"no steering solution for {module} at R = {radius_mm} mm")


# ---- limits ------------------------------------------------------------------------------------
def check_straight_ahead(robot) -> None:
    """A geometry whose wheels cannot point straight ahead within the servo range is an error."""
    s0 = straight_servo_deg(robot.geometry)
    if abs(s0) >= robot.servo.max_deg:
        raise UserError(
            f"{robot.path}: geometry.link_wheel_angle_deg: no straight-ahead solution within the servo "
            f"range (got straight ahead at servo {s0:.2f}° = link_wheel_angle_deg - (90° - "
            f"pivot_angle_deg); expected |that| < servo.max_deg = {robot.servo.max_deg:g}°)")
    for m in MODULES:
        pulse = servo_pulse_us(robot, m, s0 * (1 if SIDE_X[m] * SIDE_Y[m] > 0 else -1))
        if not robot.servo.pulse_min_us <= pulse <= robot.servo.pulse_max_us:
            raise UserError(
                f"{robot.path}: modules.{m}.trim_us: straight ahead is outside the servo pulse limits "
                f"(got {pulse:.1f} µs; expected {robot.servo.pulse_min_us:g}..{robot.servo.pulse_max_us:g} µs)")


def servo_pulse_us(robot, module: str, servo_deg):
    """Servo calibration: pulse width for a servo angle, reversal and trim applied."""
    sign = -1.0 if robot.modules[module].reversed else 1.0
    return robot.servo.center_pulse_us + sign * np.asarray(servo_deg) * robot.servo.us_per_deg \
        + robot.modules[module].trim_us


def servo_deg_from_pulse_us(robot, module: str, pulse_us):
    """Inverse servo calibration (the simulator reads pulses back into angles)."""
    sign = -1.0 if robot.modules[module].reversed else 1.0
    return sign * (np.asarray(pulse_us) - robot.modules[module].trim_us
                   - robot.servo.center_pulse_us) / robot.servo.us_per_deg


def _max_abs_servo(geometry, kappa) -> float:
    return float(np.max(np.abs(inverse(geometry, [kappa]).servo_deg)))


@lru_cache(maxsize=64)
def _radius_min_cached(geometry, max_deg: float) -> float:
    # Scan curvature upward from straight on a fine log grid; the first curvature where some
    # servo reaches its limit brackets the root.
    prev = 0.0
    for kappa in np.geomspace(1e-6, 1.0 / (geometry.pivot_distance_mm * 0.05), 4000):
        if _max_abs_servo(geometry, kappa) >= max_deg:
            k = brentq(lambda q: _max_abs_servo(geometry, q) - max_deg, prev, kappa,
                       xtol=1e-16, rtol=4 * np.finfo(float).eps)
            return 1.0 / k
        prev = kappa
    raise ValueError("no servo limit reached")


def radius_min_mm(robot) -> float:
    """Smallest |R| with every servo within ±max_deg (the same for both signs by symmetry)."""
    return _radius_min_cached(robot.geometry, robot.servo.max_deg)


def half_tick_deg(robot) -> float:
    """Half a servo PWM tick (0.5 µs ticks) expressed as servo angle."""
    return 0.25 / robot.servo.us_per_deg


def radius_straight_mm(robot) -> float:
    """Above this |R| every servo is within half a PWM tick of straight: command straight."""
    if robot.drive.radius_straight_mm > 0:
        return robot.drive.radius_straight_mm
    g = robot.geometry
    zero = inverse(g, [0.0]).servo_deg[:, 0]
    miss = lambda k: float(np.max(np.abs(inverse(g, [k]).servo_deg[:, 0] - zero))) - half_tick_deg(robot)  # noqa: E731
    k_hi = 1.0 / radius_min_mm(robot)
    return 1.0 / brentq(miss, 1e-12, k_hi, xtol=1e-18, rtol=4 * np.finfo(float).eps)


# ---- wheel speeds and desaturation --------------------------------------------------------------
def desaturate(speed_mm_s, speed_ratio, max_wheel_speed_mm_s):
    """Scale the chassis speed so no wheel exceeds its limit (WPILib's desaturateWheelSpeeds)."""
    speed = np.asarray(speed_mm_s, dtype=float)
    peak = np.abs(speed) * np.max(np.atleast_2d(speed_ratio), axis=0)
    scale = np.where(peak > max_wheel_speed_mm_s, max_wheel_speed_mm_s / np.maximum(peak, 1e-300), 1.0)
    return speed * scale


# ---- forward kinematics ---------------------------------------------------------------------------
# Weights of the least squares: a wheel skids along its rolling direction (open-loop motors,
# no encoders) long before it slides sideways, so the no-side-slip rows weigh far more.
ROLLING_WEIGHT = 1.0
SLIDING_WEIGHT = 100.0


@dataclass(frozen=True)
class Twist:
    vx_mm_s: float
    vy_mm_s: float
    omega_rad_s: float
    slip_mm_s: float     # RMS residual of the 8 constraints, unweighted


def _constraint_rows(geometry, servo_deg, servo_rate_deg_s):
    """Per module the rolling and no-side-slip rows: velocity = rows @ twist + swing.

    The contact point D = C + CD·u(link) moves with the chassis twist (vx, vy, ω) plus the
    link's own swing CD·β̇·u⊥(link): v_D = (vx - ω·Dy, vy + ω·Dx) + swing. Its component along
    the wheel's rolling direction u(ψ) is the wheel speed; across it, zero unless the wheel
    slides. (NOTES §1 item 10: the paper's eq. 1-2, corrected, with the offset terms.)
    servo_deg, servo_rate_deg_s: shape (4, N). Returns rows (N, 8, 3) and swing (N, 8), rows in
    the order FL roll, FL slide, FR roll, ...
    """
    servo = np.radians(np.atleast_2d(np.asarray(servo_deg, dtype=float).T).T)
    rate = np.radians(np.atleast_2d(np.asarray(servo_rate_deg_s, dtype=float).T).T)
    n = servo.shape[1]
    rows = np.empty((n, 8, 3))
    swing_terms = np.empty((n, 8))
    for i, m in enumerate(MODULES):
        cx, cy = pivot_xy_mm(geometry, m)
        link = math.atan2(cy, cx) + servo[i]
        dx = cx + geometry.link_mm * np.cos(link)
        dy = cy + geometry.link_mm * np.sin(link)
        psi = np.radians(_wrap_heading(
            np.degrees(link) - SIDE_X[m] * SIDE_Y[m] * geometry.link_wheel_angle_deg))
        swing = geometry.link_mm * rate[i]
        sx, sy = -swing * np.sin(link), swing * np.cos(link)
        for j, (ux, uy) in enumerate(((np.cos(psi), np.sin(psi)), (-np.sin(psi), np.cos(psi)))):
            rows[:, 2 * i + j] = np.stack([ux, uy, dx * uy - dy * ux], axis=-1)
            swing_terms[:, 2 * i + j] = sx * ux + sy * uy
    return rows, swing_terms


def contact_velocity(geometry, servo_deg, servo_rate_deg_s, twist) -> np.ndarray:
    """(rolling, sliding) velocity of each contact point, shape (4, 2), for one chassis twist."""
    rows, swing = _constraint_rows(geometry, np.reshape(servo_deg, (4, 1)),
                                   np.reshape(servo_rate_deg_s, (4, 1)))
    return (rows[0] @ np.asarray(twist, dtype=float) + swing[0]).reshape(4, 2)


def forward_batch(geometry, servo_deg, servo_rate_deg_s, wheel_speed_mm_s):
    """Chassis twists for N samples: arrays (4, N) in, (vx, vy, ω, slip) arrays (N,) out.

    Weighted least squares over the 8 rolling and no-side-slip constraints per sample, solved
    through the 3x3 normal equations; the slip is the RMS residual (mm/s), unweighted.
    """
    rows, swing = _constraint_rows(geometry, servo_deg, servo_rate_deg_s)
    target = np.zeros_like(swing)
    target[:, 0::2] = np.asarray(wheel_speed_mm_s, dtype=float).T
    b = target - swing
    w2 = np.tile([ROLLING_WEIGHT, SLIDING_WEIGHT], 4) ** 2
    normal = np.einsum("nki,k,nkj->nij", rows, w2, rows)
    sol = np.linalg.solve(normal, np.einsum("nki,k,nk->ni", rows, w2, b)[..., None])[..., 0]
    residual = np.einsum("nki,ni->nk", rows, sol) - b
    return sol[:, 0], sol[:, 1], sol[:, 2], np.sqrt(np.mean(residual**2, axis=1))


def forward(geometry, servo_deg, servo_rate_deg_s, wheel_speed_mm_s) -> Twist:
    """Chassis twist from four (servo angle, servo rate, wheel speed); see forward_batch."""
    vx, vy, om, slip = forward_batch(geometry, np.reshape(servo_deg, (4, 1)),
                                     np.reshape(servo_rate_deg_s, (4, 1)),
                                     np.reshape(wheel_speed_mm_s, (4, 1)))
    return Twist(float(vx[0]), float(vy[0]), float(om[0]), float(slip[0]))


def swing_gain(geometry, kappa_per_mm, dkappa: float = 1e-7) -> np.ndarray:
    """Chassis displacement per unit change of curvature from the wheels' own swing, (3, N):
    (dx_mm, dy_mm, dθ_rad) per 1/mm of Δκ, in the robot frame.

    Steering an offset module moves its contact point D around the servo axis C, across the
    wheel as well as along it; the wheels, which do not slide sideways, push the chassis. The
    forward model with zero wheel speeds and the servo rates of a unit curvature rate gives
    that motion; it is linear in the curvature change and does not depend on the speed, so a
    path planner adds G(κ)·Δκ to each step's arc.
    """
    kappa = np.atleast_1d(np.asarray(kappa_per_mm, dtype=float))
    rate = (inverse(geometry, kappa + dkappa / 2).servo_deg
            - inverse(geometry, kappa - dkappa / 2).servo_deg) / dkappa     # deg per (1/mm)
    vx, vy, om, _ = forward_batch(geometry, inverse(geometry, kappa).servo_deg, rate, np.zeros_like(rate))
    return np.stack([vx, vy, om])


@lru_cache(maxsize=16)
def _swing_offset_table(geometry, kappa_max: float):
    grid = np.linspace(-kappa_max, kappa_max, 2001)
    gy = swing_gain(geometry, grid)[1]
    offset = np.concatenate([[0.0], np.cumsum((gy[1:] + gy[:-1]) / 2 * np.diff(grid))])
    return grid, offset - np.interp(0.0, grid, offset)


def swing_offset_mm(geometry, kappa_per_mm, kappa_max_per_mm: float) -> np.ndarray:
    """Lateral offset (mm, + = left) of the chassis centre A from the point that follows the
    curvature's arcs, once the servos have been steered from straight ahead to κ.

    swing_gain has no forward and no turning part (the modules' mirror symmetry cancels them),
    so steering only slides the chassis sideways, by ∫₀^κ G_y dκ — a function of κ alone,
    whatever the speed or the way κ got there. A planner that wants A on a path plans the arc
    point, offset by this. Valid for |κ| <= kappa_max_per_mm (the table's range).
    """
    grid, offset = _swing_offset_table(geometry, float(kappa_max_per_mm))
    return np.interp(kappa_per_mm, grid, offset)


def check_radius(robot, radius_mm: float) -> None:
    """A radius tighter than radius_min is refused, naming the module and servo it would need."""
    if math.isinf(radius_mm):
        return
    rmin = radius_min_mm(robot)
    if radius_mm == 0 or abs(radius_mm) < rmin * (1 - 1e-12):
        if radius_mm == 0:
            raise UserError(f"--radius: 0 is turning on the spot, which this model cannot do "
                            f"(got 0; expected |R| >= radius_min_mm = {rmin:.1f} or inf)")
        st = inverse(robot.geometry, [1.0 / radius_mm])
        i = int(np.argmax(np.abs(st.servo_deg[:, 0])))
        raise UserError(
            f"--radius: {radius_mm:g} mm needs servo {MODULES[i]} at {st.servo_deg[i, 0]:+.2f}°, beyond "
            f"±{robot.servo.max_deg:g}° (got {radius_mm:g}; expected |R| >= radius_min_mm = {rmin:.1f} "
            f"for robot {robot.name})")
