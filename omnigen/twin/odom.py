"""Twin of firmware/core/odom.h: the pose estimate (x, y in mm·2^16, the heading a binary angle of
2^32 a turn) stepped from the encoders' counts and a heading change, bit for bit.

And the constants the firmware's odometry takes from the robot file (generated into config.h) or
from the gyro's full scale and the tick rate (firmware/odom.c), computed the same way."""
from __future__ import annotations

import math
from dataclasses import dataclass

TURN = 1 << 32                      # the binary angle of a full turn
SIN_STEPS = 256                     # table entries a quarter turn (one more for 90°)
CRAB_BAM_PER_CDEG = 119305          # round(2^32 / 36000)


def sin_table() -> list[int]:
    """core/odom.h's ODOM_SIN_Q15: round(32768 · sin(i · 90° / 256)), i = 0..256."""
    return [round(32768 * math.sin(i * math.pi / (2 * SIN_STEPS))) for i in range(SIN_STEPS + 1)]


_SIN = sin_table()


def _i32(v: int) -> int:
    """C's conversion to int32 (gcc: modulo 2^32)."""
    v &= 0xFFFFFFFF
    return v - TURN if v & 0x80000000 else v


def _u32(v: int) -> int:
    return v & 0xFFFFFFFF


def sin_q15(a: int) -> int:
    a = _u32(a)
    q = a & 0x3FFFFFFF
    if a & 0x40000000:
        q = 0x40000000 - q
    i, f = q >> 22, (q >> 6) & 0xFFFF
    s = _SIN[i]
    if f:
        s += ((_SIN[i + 1] - _SIN[i]) * f) >> 16
    return -s if a & 0x80000000 else s


def cos_q15(a: int) -> int:
    return sin_q15(a + 0x40000000)


def gain_q24(mm_q24_per_count: int, ratio_left_q14: int, ratio_right_q14: int) -> int:
    total = ratio_left_q14 + ratio_right_q14
    if total == 0:
        return 0
    return _u32(((mm_q24_per_count << 14) + total // 2) // total)


def gyro_dth(dh: int, bam_q16: int) -> int:
    return _i32((dh * bam_q16) >> 16)


def encoder_dth(d_left: int, d_right: int, bam_per_count: int) -> int:
    return _i32((_u32(d_right) - _u32(d_left)) * bam_per_count)


def crab_dir(phi_cdeg: int) -> int:
    return _u32(phi_cdeg * CRAB_BAM_PER_CDEG)


@dataclass
class Pose:
    x_q16: int = 0                  # uint32, as the C holds them
    y_q16: int = 0
    th: int = 0

    def step(self, d_sum: int, gain: int, dth: int, direction: int) -> int:
        """Returns the distance moved, mm·2^16, signed."""
        ds_q16 = _i32((d_sum * gain) >> 8)
        along = _u32(self.th + _u32(dth >> 1) + direction)
        self.th = _u32(self.th + dth)
        self.x_q16 = _u32(self.x_q16 + _i32((ds_q16 * cos_q15(along)) >> 15))
        self.y_q16 = _u32(self.y_q16 + _i32((ds_q16 * sin_q15(along)) >> 15))
        return ds_q16

    @property
    def x_mm(self) -> int:
        return mm(self.x_q16)

    @property
    def y_mm(self) -> int:
        return mm(self.y_q16)

    @property
    def th_cdeg(self) -> int:
        return cdeg(self.th)


def mm(q16: int) -> int:
    return (_i32(q16) + 0x8000) >> 16


def cdeg(th: int) -> int:
    return (_i32(th) * 36000 + 0x80000000) >> 32


# ---- the constants ---------------------------------------------------------------------------------
MM_Q24_PER_COUNT_MAX = (1 << 32) - 1    # the generated constant is a uint32


def mm_q24_per_count(wheel_radius_mm: float, counts_per_rev: int) -> int:
    """config.h ENC_MM_Q24_PER_COUNT: a count's wheel travel, mm·2^24, rounded."""
    return round(2 * math.pi * wheel_radius_mm / counts_per_rev * (1 << 24))


def bam_per_difference_count(wheel_radius_mm: float, counts_per_rev: int, track_mm: float) -> int:
    """config.h ENC_BAM_PER_DCOUNT: the heading a count of right-minus-left difference turns over
    the track `track_mm` (the side wheels' distance straight ahead), in 2^-32 turns, rounded."""
    return round(TURN * wheel_radius_mm / (counts_per_rev * track_mm))


# The gyro's LSB per °/s at each GYRO_CONFIG full scale (FS_SEL 0..3), times 10 (MPU-6050).
LSB_X10 = (1310, 655, 328, 164)


def gyro_bam_q16(fs_sel: int, tick_hz: int) -> int:
    """firmware/odom.c's ODOM_GYRO_BAM_Q16: a binary angle per core/gyro.h heading unit, Q16
    (a turn is 360 · 256 · tick_hz · LSB-per-°/s units), rounded."""
    den = 92160 * tick_hz * LSB_X10[fs_sel]
    return (10 * (1 << 48) + den // 2) // den


# ---- firmware/pose.c: what the firmware does with the arithmetic once a tick ------------------------
LAG = 2                              # the counts of a step were driven by the steering two ticks older
STEER_ARC, STEER_CRAB = 0, 1          # control.h CONTROL_STEER_*
MODE_RUN, MODE_PAUSE, MODE_ABORT = 2, 3, 5   # control.h control_mode_t
RATIO_ONE_Q14 = 1 << 14


class PoseEstimator:
    """Twin of firmware/pose.c's pose_update: the steering's gain and direction looked up when it
    changes and used LAG steps later, the heading from the gyro while it was good at both ends of
    the step (else the encoders' difference), the pose restarted when a run starts.

    `ratios(kappa_q32) -> (left_q14, right_q14)`: the kinematic tables' side ratios of an arc
    (omnigen.twin.kin.kin_lookup with the firmware's calibration); a crab's are 1 and 1.
    `gyro_bam`: gyro_bam_q16 of the build's full scale, or None for a build without the gyro."""

    def __init__(self, mm_q24_per_count: int, bam_per_dcount: int, ratios, gyro_bam: int | None = None):
        self.mm_q24, self.bam_per_dcount, self.ratios, self.gyro_bam = mm_q24_per_count, bam_per_dcount, ratios, gyro_bam
        self.pose = Pose()
        straight = gain_q24(mm_q24_per_count, RATIO_ONE_Q14, RATIO_ONE_Q14)
        self.gain, self.dir = [straight] * (LAG + 1), [0] * (LAG + 1)
        self.seen_steer, self.seen_value, self.seen_mode, self.seen_s = None, 0, 0, 0
        self.left = self.right = 0
        self.last_heading, self.gyro_was_ok = 0, False
        self.source = "enc"
        self.ds_q16 = 0                  # the last step's distance (pose_ds_q16)

    def update(self, steer: int, steer_value: int, mode: int, s_q8: int, left: int, right: int,
               gyro_heading: int = 0, gyro_ok: bool = False) -> None:
        """One call after a tick: the control state it staged, the counts now, the gyro's
        heading (core/gyro.h units, as imu_heading reads it) and whether it is good (bias known,
        no fault)."""
        if (steer, steer_value) != (self.seen_steer, self.seen_value):
            rl, rr = (RATIO_ONE_Q14, RATIO_ONE_Q14) if steer == STEER_CRAB else self.ratios(steer_value)
            self.seen_steer, self.seen_value = steer, steer_value
            self.gain[LAG] = gain_q24(self.mm_q24, rl, rr)
            self.dir[LAG] = crab_dir(steer_value) if steer == STEER_CRAB else 0
        dl, dr = _i32(left - self.left), _i32(right - self.right)
        dth, self.source = encoder_dth(dl, dr, self.bam_per_dcount), "enc"
        if self.gyro_bam is not None:
            ok = bool(gyro_ok)
            if ok and self.gyro_was_ok:
                dth, self.source = gyro_dth(_i32(gyro_heading - self.last_heading), self.gyro_bam), "gyro"
            self.last_heading, self.gyro_was_ok = gyro_heading, ok
        resumed = self.seen_mode in (MODE_RUN, MODE_PAUSE, MODE_ABORT)
        if mode == MODE_RUN and (not resumed or s_q8 < self.seen_s):
            self.pose, self.ds_q16 = Pose(), 0
        else:
            self.ds_q16 = self.pose.step(_i32(dl + dr), self.gain[0], dth, self.dir[0])
        self.seen_mode, self.seen_s = mode, s_q8
        self.gain[:LAG], self.dir[:LAG] = self.gain[1:], self.dir[1:]
        self.left, self.right = left, right
