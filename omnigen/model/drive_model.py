"""From what the firmware commands to where the robot goes.

The simulator reads servo pulses and motor duties off the compiled firmware's pins; this module
turns those per-frame commands into a chassis path: the pulses decoded with the robot file's
calibration and then put where the true robot's servos really point (omnigen.model.true_robot:
horn offsets, reversed servos), a servo model (dead time, then a slew-limited move towards
that angle), a motor model (wheel speed proportional to duty, open loop, times the true
robot's gain of its side and battery factor), and the forward kinematics (weighted least
squares, residual = slip), integrated into a pose. The bit-exact model executor feeds the same
functions, so firmware and model runs are compared through identical physics.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kinematics, true_robot
from .chassis import BY_NAME, MODULES, SIDES

ARRIVAL_TOLERANCE_S = 1e-9     # a command's arrival and a sample time that coincide (servo_response)


@dataclass(frozen=True)
class ServoModel:
    slew_deg_per_s: float      # inf = ideal servo
    dead_time_s: float
    # a command within this of where the servo stopped does not move it (0: none)
    deadband_deg: float = 0.0

    @classmethod
    def from_robot(cls, robot) -> "ServoModel":
        return cls(robot.servo.slew_deg_per_s, robot.servo.dead_time_ms / 1000.0,
                   robot.servo.deadband_us / robot.servo.us_per_deg)

    @classmethod
    def ideal(cls) -> "ServoModel":
        return cls(float("inf"), 0.0)


@dataclass(frozen=True)
class DrivenPath:
    t_s: np.ndarray            # (M,)
    x_mm: np.ndarray
    y_mm: np.ndarray
    theta_rad: np.ndarray
    servo_deg: np.ndarray      # (4, M) actual (modelled) servo angles
    wheel_speed_mm_s: np.ndarray  # (4, M)
    slip_mm_s: np.ndarray      # (M,)


def servo_response(frame_t_s, cmd_deg, model: ServoModel, t_s):
    """Actual servo angles at times t_s for commands cmd_deg (4, F) issued at frame_t_s (F,).

    Each command reaches the servo after the dead time; the servo then moves towards it at no
    more than the slew rate. Starts at the first command (power-on straight ahead).
    """
    cmd = np.asarray(cmd_deg, dtype=float)
    frame_t = np.asarray(frame_t_s, dtype=float)
    # A sample at a command's arrival sees it. Arrivals fall on sample times by construction
    # (dead time 20 ms, frames cut into substeps), so compare within a nanosecond: the frame
    # times read off the trace and the twin's differ in their last bits.
    arrival = frame_t + model.dead_time_s - ARRIVAL_TOLERANCE_S
    idx = np.clip(np.searchsorted(arrival, t_s, side="right") - 1, 0, len(frame_t) - 1)
    target = cmd[:, idx]
    if model.deadband_deg > 0:
        # the servo holds where it stopped until a command leaves the band around it, then
        # goes all the way to it (the slew below limits how fast)
        held = np.empty_like(target)
        held[:, 0] = target[:, 0]
        for k in range(1, target.shape[1]):
            moved = np.abs(target[:, k] - held[:, k - 1]) > model.deadband_deg
            held[:, k] = np.where(moved, target[:, k], held[:, k - 1])
        target = held
    if np.isinf(model.slew_deg_per_s):
        # An ideal servo jumps; the rate below spreads each jump over the sample steps around
        # it, so the contact point's swing still moves the chassis by the right amount.
        angle = target
    else:
        angle = np.empty_like(target)
        angle[:, 0] = cmd[:, 0]
        dt = np.diff(t_s, prepend=t_s[0])
        for k in range(1, len(t_s)):
            step = model.slew_deg_per_s * dt[k]
            angle[:, k] = angle[:, k - 1] + np.clip(target[:, k] - angle[:, k - 1], -step, step)
    rate = np.gradient(angle, t_s, axis=1) if len(t_s) > 1 else np.zeros_like(angle)
    return angle, rate


def servo_physical_deg(robot, true: true_robot.TrueRobot, pulse_us) -> np.ndarray:
    """Where the servos really point (4, F) for pulses (4, F). The true robot's horn offset is
    absolute, its angle at the untrimmed centre pulse: s * (pulse - centre) / µs-per-° + offset
    (s = -1 for a servo mounted the other way). A servo it says nothing of points as the robot
    file's calibration says (its trim, its mounting): the angle the firmware meant."""
    pulse = np.asarray(pulse_us, dtype=float)
    centre, per_deg = robot.servo.center_pulse_us, robot.servo.us_per_deg
    out = []
    for i, m in enumerate(MODULES):
        sign = -1.0 if true_robot.servo_reversed(robot, true, m) else 1.0
        offset = true.servo_offset_deg[m]
        if offset is None:        # the robot file's trim centres it (the same sum as its inverse)
            out.append(sign * (pulse[i] - robot.modules[m].trim_us - centre) / per_deg)
        else:
            out.append(sign * (pulse[i] - centre) / per_deg + offset)
    return np.stack(out)


def wheel_speed_mm_s(robot, true: true_robot.TrueRobot, counts, forward, t_s) -> np.ndarray:
    """Signed wheel speeds (4, F) for each side's duty counts of 256 (2, F) and the direction
    pins (4, F) at simulated times t_s (F,): the robot file's full-duty speed, times the physical
    gain of the module's side (the true robot's, else the robot file's motor.SIDE_gain) and the
    battery's V(t) / nominal; a wheel turns forward for a high pin unless its motor is mounted
    the other way (the true robot's motor_reversed, else the robot file's, which the firmware
    inverts the pin for)."""
    side = np.array([SIDES.index(BY_NAME[m].side) for m in MODULES])
    gain = np.array([true_robot.motor_gain(robot, true, s) for s in SIDES])[side, None]
    wired = np.array([true_robot.motor_reversed(robot, true, m) for m in MODULES])
    sign = np.where(np.asarray(forward, dtype=bool), 1.0, -1.0) * np.where(wired, -1.0, 1.0)[:, None]
    duty = np.asarray(counts, dtype=float)[side] / 256.0
    battery = true_robot.speed_factor(robot, true, t_s)[None, :]
    return robot.motor.full_duty_speed_mm_s * duty * sign * gain * battery


def integrate_pose(t_s, vx, vy, omega, pose0=(0.0, 0.0, 0.0)):
    """Integrate a robot-frame twist (held over each step) into world poses, exactly per step."""
    h = np.diff(t_s)
    vx, vy, w = (np.asarray(a, dtype=float)[:len(h)] for a in (vx, vy, omega))
    dth = w * h
    th = pose0[2] + np.concatenate([[0.0], np.cumsum(dth)])
    # Exact arc of a constant twist over a step: the robot-frame displacement (fx, fy), with
    # the small-angle series where dθ → 0 (sin(dθ)/w and (1 - cos dθ)/w are both ~h).
    small = np.abs(dth) < 1e-7
    safe_w = np.where(small, 1.0, w)
    sin_w = np.where(small, h * (1 - dth**2 / 6), np.sin(dth) / safe_w)
    cos_w = np.where(small, h * dth / 2, (1 - np.cos(dth)) / safe_w)
    fx = vx * sin_w - vy * cos_w
    fy = vx * cos_w + vy * sin_w
    c0, s0 = np.cos(th[:-1]), np.sin(th[:-1])
    x = pose0[0] + np.concatenate([[0.0], np.cumsum(c0 * fx - s0 * fy)])
    y = pose0[1] + np.concatenate([[0.0], np.cumsum(s0 * fx + c0 * fy)])
    return x, y, th


def drive(robot, frame_t_s, servo_cmd_deg, wheel_speed_mm_s, servo_model: ServoModel,
          substeps: int = 10, pose0=(0.0, 0.0, 0.0)) -> DrivenPath:
    """Chassis path for per-frame servo commands (4, F) and wheel speeds (4, F, signed).

    Each frame (20 ms) is cut into `substeps` steps so the servo's slew shows in the path.
    """
    frame_t = np.asarray(frame_t_s, dtype=float)
    period = float(np.median(np.diff(frame_t))) if len(frame_t) > 1 else 0.02
    t = (frame_t[:, None] + np.arange(substeps)[None, :] * (period / substeps)).ravel()
    t = np.append(t, frame_t[-1] + period)
    angle, rate = servo_response(frame_t, servo_cmd_deg, servo_model, t)
    frame_of = np.clip(np.searchsorted(frame_t, t, side="right") - 1, 0, len(frame_t) - 1)
    wheel = np.asarray(wheel_speed_mm_s, dtype=float)[:, frame_of]
    vx, vy, om, slip = kinematics.forward_batch(robot.geometry, angle, rate, wheel)
    x, y, th = integrate_pose(t, vx, vy, om, pose0)
    return DrivenPath(t, x, y, th, angle, wheel, slip)
