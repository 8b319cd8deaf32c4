"""The gyro's scale from two commanded circles measured by the wheel encoders: the maths of
`omnigen calibrate gyro --turn` (omnigen/commands/calibrate.py), described in
docs/bringup.md#the-scale-from-a-commanded-turn.

The robot drives a circle to the left and one to the right (`drive R V`, the heading hold off),
each from rest to rest. For each, the encoders' counts give each side's rolled distance, and the
steering's geometry gives the chassis' turn from them: the servo angles the firmware commands
for the curvature (its tables, the trims in force) and the planner's contact model
(omnigen.model.kinematics.forward: the wheels roll, they do not slide across), which is linear in
the distances. The gyro's heading over the same stretch, from the same version lines, is its
reading. The scale is the ratio of the two over both circles together: a steady yaw of the floor
and an error of the gyro's bias add to both circles alike and cancel in the difference of a left
and a right turn.

What limits it: the encoders' resolution (each side's count is read to a count at each end) and
the floor. Slip the two sides see differently shows as the sides' distances disagreeing with a
turn of the steering (refused beyond SIDES_AGREE_MAX); slip they see alike (the wheels spinning
on a smooth floor) is in neither count.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

TURN_DEG = 360.0             # each circle: a full turn
TURN_MIN_DEG = 90.0          # the encoders' count error grows as the turn shrinks
TURN_MAX_DEG = 1080.0        # three turns; the heading's 32 bits hold ±1,280° at the ±250 °/s range
SIDES_AGREE_MAX = 0.05       # a side rolled more than 5 % off a turn with the other: slip, not steering
SIDE_MIN_FRACTION = 0.5      # a side counted less than half of what it was commanded: no encoder count


@dataclass(frozen=True)
class TurnAngle:
    """A circle's turn by the encoders: the chassis' angle (degrees, counter-clockwise +), how far
    the sides' distances are off a rigid turn of the steering (left over right, relative: 0 when
    they agree), and the degrees one count of each side moves the angle."""
    turn_deg: float
    sides_off: float
    per_count_deg: tuple[float, float]

    @property
    def resolution_deg(self) -> float:
        """The angle's error bound from the counts: each side's difference of two counts is
        within one count of its rolled distance."""
        return abs(self.per_count_deg[0]) + abs(self.per_count_deg[1])


def steering_deg(robot, table, kappa_q32: int, trims_q8: dict, reversed_: dict):
    """The four servo angles (degrees, MODULES order) the firmware commands for `kappa_q32` with
    these trims (1/256 tick) and reversals: its tables' OCRs read back through the calibration."""
    import numpy as np
    from ..model.chassis import MODULES
    from ..target import SERVO_TICK_US
    from ..twin import kin
    mods = kin.kin_modules(table, dict(trims_q8), dict(reversed_))
    ocr, _ = kin.kin_lookup(table, [int(kappa_q32)], mods)
    sv = robot.servo
    out = []
    for i, m in enumerate(MODULES):
        pulse_us = (int(ocr[i, 0]) + 1) * SERVO_TICK_US
        trim_us = trims_q8[m] / 256 * SERVO_TICK_US
        sign = -1.0 if reversed_[m] else 1.0
        out.append(sign * (pulse_us - trim_us - sv.center_pulse_us) / sv.us_per_deg)
    return np.array(out, dtype=float)


def mm_per_count(robot) -> float:
    """A count's rolled distance: the wheel's circumference over encoders.counts_per_rev."""
    return 2 * math.pi * robot.geometry.wheel_radius_mm / robot.encoders.counts_per_rev


def turn_angle(geometry, servo_deg, left_mm: float, right_mm: float, count_mm: float) -> TurnAngle:
    """The chassis' turn when the left wheels rolled `left_mm` and the right ones `right_mm` at
    these servo angles (held over the whole circle): the planner's forward model, a weighted least
    squares over the wheels' rolling and no-side-slip rows, integrated at constant steering."""
    import numpy as np
    from ..model import kinematics
    from ..model.chassis import LAYOUT
    deg = np.reshape(np.asarray(servo_deg, dtype=float), (4, 1))
    still = np.zeros((4, 1))

    def omega(dl: float, dr: float) -> float:
        d = np.array([[dl if m.side == "left" else dr] for m in LAYOUT])
        return float(kinematics.forward_batch(geometry, deg, still, d)[2][0])
    per_l, per_r = omega(1.0, 0.0), omega(0.0, 1.0)      # linear in the distances
    turn = per_l * left_mm + per_r * right_mm
    # the steering's own turn: a unit rotation about the point its wheels' no-side-slip rows
    # agree on best, and where each side's wheels roll for it
    rows = kinematics.constraint_rows(geometry, deg, still)[0][0]
    slide, roll = rows[1::2], rows[0::2]
    v, *_ = np.linalg.lstsq(slide[:, :2], -slide[:, 2], rcond=None)
    rolled = roll @ np.array([v[0], v[1], 1.0])
    want = {side: float(np.mean([rolled[i] for i, m in enumerate(LAYOUT) if m.side == side]))
            for side in ("left", "right")}
    if want["right"] == 0 or right_mm == 0 or want["left"] / want["right"] == 0:
        sides_off = math.inf
    else:
        sides_off = (left_mm / right_mm) / (want["left"] / want["right"]) - 1
    return TurnAngle(math.degrees(turn), sides_off, (math.degrees(per_l) * count_mm, math.degrees(per_r) * count_mm))


@dataclass(frozen=True)
class Circle:
    """One driven circle: the encoders' counts (left, right) and the gyro's heading change."""
    name: str                     # "left" or "right"
    counts: tuple[int, int]
    gyro_deg: float
    commanded_mm: tuple[float, float]     # each side's commanded distance (the chassis' times its ratio)
    angle: TurnAngle


@dataclass(frozen=True)
class Scale:
    ppm: float                    # the setting that makes the gyro read the encoders' turn
    accuracy_ppm: float           # its bound from the encoders' resolution (and the setting's rounding)
    ratio: float                  # gyro / encoders over both circles
    ratios: tuple[float, float]   # each circle's own


def scale_of(circles, ppm_now: int) -> Scale:
    """The scale over the circles (a left and a right one): the heading changes' difference over
    the encoders' angles' difference, so what both circles add alike (a floor's yaw, a bias
    error times equal durations) drops out."""
    from ..twin import gyro_scale
    left, right = circles
    enc = left.angle.turn_deg - right.angle.turn_deg
    read = left.gyro_deg - right.gyro_deg
    ppm = gyro_scale.ppm_for(enc, read, ppm_now)
    # the bound: each circle's angle within its resolution; d ppm / d angle = (1 + ppm) / angle
    res = left.angle.resolution_deg + right.angle.resolution_deg
    accuracy = (1 + ppm / 1e6) * res / abs(enc) * 1e6 + 1.0          # + the setting's whole ppm
    return Scale(ppm, accuracy, read / enc, (left.gyro_deg / left.angle.turn_deg,
                                              right.gyro_deg / right.angle.turn_deg))
