"""The disturbed forward model: the firmware's pins through a real floor, one frame at a time.

omnigen.model.drive_model turns a whole run's commands into a path with the planner's own
contact model, after the run. This module is a second, independent forward model with state,
so that it can step beside the firmware (one frame's commands in, the pose and the sensors'
readings out) and carry the disturbances of a true-robot file's [contact], [wheel_slip], [yaw],
[gyro] and [encoders] (omnigen.model.true_robot.Disturbance, docs/sim.md):

- the contact model's weights (rolling, side slip) in the kinematic least squares, or a
  dynamic tyre: each contact pushes the chassis against its slip (the slip velocity over the
  wheel's speed) with the same stiffness along and across the wheel, the chassis has a mass
  and an inertia;
- each wheel's random slip: its ground speed is its motor's times (1 + n), n an
  Ornstein-Uhlenbeck process of the stated rms and correlation time;
- a steady yaw the floor adds to the chassis' rate (at rest too, or only while a wheel is driven);
- the sensors: a gyro reading (1 + scale error) x the chassis' yaw rate + bias + white noise,
  and each wheel's encoder counting its turns (the motor's rotation, which slip does not see).

Each frame is cut into `substeps` steps; over a step the servos move causally (dead time, deadband,
slew, the robot file's servo model) and the chassis twist is held, integrated as an exact arc.
The random streams are seeded (Disturbance.seed): a run is repeatable.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import drive_model, kinematics, true_robot
from .drive_model import ARRIVAL_TOLERANCE_S, DrivenPath, ServoModel
from ..target import FRAME_S

SUBSTEPS = 10                  # per frame, as drive_model.drive
REST_SPEED_MM_S = 10.0         # a slip's reference speed at least this: a wheel at rest grips, finitely


@dataclass(frozen=True)
class Pose:
    """The robot after one frame: point A's pose and what its sensors read."""
    t_s: float
    x_mm: float
    y_mm: float
    theta_rad: float           # counter-clockwise from +x, unwrapped
    yaw_rate_deg_s: float      # the chassis' true mean yaw rate over the frame
    gyro_deg_s: float          # what the gyro reads for it (bias, noise, scale error)
    wheel_turn_mm: tuple       # each wheel's rotation so far (FL, FR, RL, RR), as rolled distance
    encoder_counts: tuple | None   # each wheel's encoder count so far; None: no encoders stated


class Physics:
    """The true robot's motion, stepped one frame at a time: `step(servo_ocr, counts, forward)`
    takes one frame's pins (4 servo OCRs, 2 sides' duty counts of 256, 4 direction pins) and
    returns the Pose at its end. `frame_t_s`: the frame's start (default: the end of the last);
    `frame_s`: how long a frame lasts (its end is not known when it starts)."""

    def __init__(self, robot, true=true_robot.IDEAL, servo_model: ServoModel | None = None,
                 pose0=(0.0, 0.0, 0.0), t0_s: float = 0.0, substeps: int = SUBSTEPS, frame_s: float = FRAME_S):
        self.robot, self.true = robot, true
        self.d = true.disturbance
        self.servo_model = ServoModel.from_robot(robot) if servo_model is None else servo_model
        self.pose0 = tuple(float(v) for v in pose0)
        self.t0_s = t0_s                       # the battery's clock at t_s = 0
        self.substeps = substeps
        self._rng_slip = np.random.default_rng([self.d.seed, 0])
        self._rng_gyro = np.random.default_rng([self.d.seed, 1])
        self._slip = np.zeros(4)
        self._pending: list[tuple[float, np.ndarray]] = []     # (arrival, target) not yet in force
        self._target = None                    # the command in force (after dead time, deadband)
        self._angle = None                     # the servos' angles now
        self._twist = np.zeros(3)              # dynamic tyre: the chassis' twist (vx, vy, ω)
        self._acc = np.zeros(3)                # x, y, θ travelled from pose0 (world axes)
        self._turn = np.zeros(4)
        self.t_s = None
        self._samples: list = []               # (t, x, y, θ, servo (4,), wheel (4,), slip)
        self._period = frame_s
        self._last_key, self._last_twists = None, None     # the kinematic contact's last frame
        if self.d.tyre == "dynamic":
            self._mass = np.array([self.d.mass_kg / 1000, self.d.mass_kg / 1000, self.d.inertia_kg_m2 * 1000])
            self._c = self.d.stiffness_n       # N per unit slip: N per mm/s of slip at 1 mm/s of speed

    # ---- the servos ---------------------------------------------------------------------------
    def _servo_target(self, t: float) -> np.ndarray:
        m = self.servo_model
        while self._pending and self._pending[0][0] <= t:
            _, cmd = self._pending.pop(0)
            if self._target is None or m.deadband_deg <= 0:
                self._target = cmd
            else:       # the servo holds until a command leaves the band around it
                moved = np.abs(cmd - self._target) > m.deadband_deg
                self._target = np.where(moved, cmd, self._target)
        return self._target

    def _servo_move(self, t: float, h: float) -> tuple[np.ndarray, np.ndarray]:
        """The angles at t (the step's end) and the mean rate over the step of length h."""
        target = self._servo_target(t)
        before = self._angle
        if math.isinf(self.servo_model.slew_deg_per_s):
            after = target.copy()
        else:
            step = self.servo_model.slew_deg_per_s * h
            after = before + np.clip(target - before, -step, step)
        self._angle = after
        return after, (after - before) / h if h > 0 else np.zeros(4)

    # ---- one frame ----------------------------------------------------------------------------
    def step(self, servo_ocr, counts, forward, frame_t_s: float | None = None) -> Pose:
        servo_ocr = np.asarray(servo_ocr, dtype=float).reshape(4, 1)
        cmd = drive_model.servo_physical_deg(self.robot, self.true, (servo_ocr + 1) * 0.5)[:, 0]
        if self.t_s is None:                   # power-on: the servos at the first command
            start = 0.0 if frame_t_s is None else float(frame_t_s)
            self.t_s, self._angle, self._target = start, cmd.copy(), cmd.copy()
            self._record(np.zeros(4), 0.0)
        start = self.t_s if frame_t_s is None else float(frame_t_s)
        self._pending.append((start + self.servo_model.dead_time_s - ARRIVAL_TOLERANCE_S, cmd))
        wheel = drive_model.wheel_speed_mm_s(self.robot, self.true, np.reshape(counts, (2, 1)),
                                             np.reshape(forward, (4, 1)), np.array([self.t0_s + start]))[:, 0]
        end = start + self._period
        theta0 = self._acc[2]
        grid = start + np.arange(1, self.substeps + 1) * (self._period / self.substeps)
        grid[-1] = end
        grid = grid[grid > self.t_s]           # a frame that starts before the last one ended
        if not len(grid):
            return self._pose(0.0)
        h = np.diff(np.concatenate([[self.t_s], grid]))
        # the servos and the slip, step by step (causal); then the contact over all the steps
        angle, rate, noise = np.empty((4, len(h))), np.empty((4, len(h))), np.empty((4, len(h)))
        for k, t in enumerate(grid):
            angle[:, k], rate[:, k] = self._servo_move(t, h[k])
            noise[:, k] = self._slip_noise(h[k])
        mid = angle - rate * h / 2             # the servos' angle at each step's middle
        ground = wheel[:, None] * (1.0 + noise)
        twist, slip = self._twists(mid, rate, ground, h)
        x, y, th = self._advance(twist, h, np.any(ground != 0, axis=0))
        for k, t in enumerate(grid):
            self.t_s = t
            self._samples.append((t, x[k], y[k], th[k], angle[:, k], wheel, float(slip[k])))
        self._turn += wheel * float(np.sum(h))
        rate_deg_s = math.degrees(self._acc[2] - theta0) / (end - start)
        return self._pose(rate_deg_s)

    def _slip_noise(self, h: float) -> np.ndarray:
        d = self.d
        if d.slip_fraction == 0:
            return self._slip
        a = math.exp(-h / d.slip_correlation_s)
        self._slip = a * self._slip + math.sqrt(1 - a * a) * d.slip_fraction * self._rng_slip.standard_normal(4)
        return self._slip

    def _twists(self, servo_deg, rate, ground, h):
        """The chassis twist held over each step (3, n) and the slip (RMS of the contact
        velocities' departures from rolling without sliding, mm/s, (n,))."""
        g = self.robot.geometry
        if self.d.tyre == "kinematic":
            # a frame like the last (a straight row: servos still, the same duty) has its twists
            key = (servo_deg.tobytes(), rate.tobytes(), ground.tobytes())
            if key != self._last_key:
                vx, vy, om, slip = kinematics.forward_batch(g, servo_deg, rate, ground,
                                                            (self.d.rolling_weight, self.d.side_slip_weight))
                self._last_key, self._last_twists = key, (np.stack([vx, vy, om]), slip)
            return self._last_twists
        rows, swing = kinematics.constraint_rows(g, servo_deg, rate)
        b = -swing
        b[:, 0::2] += ground.T
        # a slip is a slip velocity over the wheel's speed (a slip ratio along it, a slip angle
        # across): a slow wheel's tyre pushes harder for the same slip velocity
        c = np.repeat(self._c / np.maximum(np.abs(ground), REST_SPEED_MM_S), 2, axis=0).T    # (n, 8)
        twist, slip = np.empty((3, len(h))), np.empty(len(h))
        for k in range(len(h)):
            twist[:, k], slip[k] = self._tyre_step(rows[k], b[k], c[k], h[k])
        return twist, slip

    def _tyre_step(self, rows, b, c, h):
        # M tw' = -R^T C (R tw - b) - M (ω × v): linear over the step with the turning term held,
        # solved exactly through the symmetric form M^-1/2 (R^T C R) M^-1/2 = V Λ V^T.
        tw0 = self._twist
        turning = self._mass * np.array([-tw0[2] * tw0[1], tw0[2] * tw0[0], 0.0])
        normal = rows.T @ (c[:, None] * rows)
        eq = np.linalg.solve(normal, rows.T @ (c * b) - turning)
        inv_sqrt = 1 / np.sqrt(self._mass)
        lam, vec = np.linalg.eigh(inv_sqrt[:, None] * normal * inv_sqrt[None, :])
        lh = lam * h
        # the deviation's mean over the step: (1 - e^{-λh}) / (λh) per mode; its end: e^{-λh}
        mean_f = np.where(lh > 1e-12, -np.expm1(-lh) / np.where(lh > 1e-12, lh, 1.0), 1.0)
        dev = vec.T @ ((tw0 - eq) * np.sqrt(self._mass))
        self._twist = eq + inv_sqrt * (vec @ (np.exp(-lh) * dev))
        held = eq + inv_sqrt * (vec @ (mean_f * dev))
        return held, float(np.sqrt(np.mean((rows @ held - b) ** 2)))

    def _advance(self, twist, h, driven):
        """Point A's poses after each step of its held twist, the floor's yaw added (in the steps
        a wheel is `driven`, if it does not act at rest): exact arcs. Returns the steps' end poses
        (x, y, θ arrays)."""
        yaw = math.radians(self.d.yaw_deg_s)
        w = twist[2] + (yaw if self.d.yaw_at_rest else yaw * driven)
        t = np.concatenate([[0.0], np.cumsum(h)])
        # the arcs in the frame turned by the heading travelled so far, then by pose0's heading
        x, y, th = drive_model.integrate_pose(t, twist[0], twist[1], w, (0.0, 0.0, self._acc[2]))
        c, s_ = math.cos(self.pose0[2]), math.sin(self.pose0[2])
        wx = self._acc[0] + c * x[1:] - s_ * y[1:]
        wy = self._acc[1] + s_ * x[1:] + c * y[1:]
        self._acc = np.array([wx[-1], wy[-1], th[-1]])
        return self.pose0[0] + wx, self.pose0[1] + wy, self.pose0[2] + th[1:]

    def _record(self, wheel, slip):
        self._samples.append((self.t_s, self.pose0[0] + self._acc[0], self.pose0[1] + self._acc[1],
                              self.pose0[2] + self._acc[2], self._angle.copy(), np.asarray(wheel, float).copy(),
                              slip))

    def _pose(self, rate_deg_s: float) -> Pose:
        d = self.d
        noise = d.gyro_noise_deg_s * self._rng_gyro.standard_normal() if d.gyro_noise_deg_s else 0.0
        gyro = (1 + d.gyro_scale_error) * rate_deg_s + d.gyro_bias_deg_s + noise
        counts = None
        if d.encoder_counts_per_rev is not None:
            per_mm = d.encoder_counts_per_rev / (2 * math.pi * self.robot.geometry.wheel_radius_mm)
            counts = tuple(int(math.floor(v * per_mm)) for v in self._turn)
        _, x, y, th, *_ = self._samples[-1]
        return Pose(float(self.t_s), float(x), float(y), float(th), rate_deg_s, gyro, tuple(float(v) for v in self._turn), counts)

    def path(self) -> DrivenPath:
        """Every step so far as drive_model's DrivenPath (the samples at the steps' ends)."""
        t, x, y, th, servo, wheel, slip = zip(*self._samples)
        return DrivenPath(np.array(t), np.array(x), np.array(y), np.array(th), np.stack(servo, axis=1),
                          np.stack(wheel, axis=1), np.array(slip))


def drive(robot, frame_t_s, servo_ocr, counts, forward, servo_model: ServoModel, true=true_robot.IDEAL,
          pose0=(0.0, 0.0, 0.0), t0_s: float = 0.0) -> tuple[DrivenPath, list[Pose]]:
    """A whole run's frames (servo OCRs (4, F), counts (2, F), direction pins (4, F) at frame
    starts (F,)) stepped through Physics: the path and each frame's Pose."""
    frame_t = np.asarray(frame_t_s, dtype=float)
    # each frame ends where the next starts; the last lasts as long as a typical one
    phys = Physics(robot, true, servo_model, pose0, t0_s,
                   frame_s=float(np.median(np.diff(frame_t))) if len(frame_t) > 1 else FRAME_S)
    poses = [phys.step(servo_ocr[:, j], counts[:, j], forward[:, j], frame_t[j]) for j in range(len(frame_t))]
    return phys.path(), poses
