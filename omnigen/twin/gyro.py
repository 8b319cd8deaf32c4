"""Twin of firmware/core/gyro.h: the gyro's bias at rest (Q8 mean of the first samples) and the
heading integrated from (sample·256 − bias)·yaw_sign, modulo 2^32 and read as int32; at stops the
bias refined as an exponential mean (weight 2^-REST_LOG2) of the samples."""
from __future__ import annotations

from dataclasses import dataclass

BIAS_SAMPLES_LOG2 = 9
BIAS_SAMPLES = 1 << BIAS_SAMPLES_LOG2
REST_LOG2 = 6
REST_SETTLE_TICKS = 10


@dataclass
class GyroEst:
    sum: int = 0
    n: int = 0
    bias_q8: int = 0
    heading_u32: int = 0
    rest_acc: int = 0

    @property
    def ready(self) -> bool:
        return self.n == BIAS_SAMPLES

    @property
    def heading(self) -> int:
        """The heading in LSB·tick/256, as the C reads its uint32 back as int32."""
        h = self.heading_u32
        return h - (1 << 32) if h & 0x80000000 else h

    def step(self, raw: int, yaw_sign: int) -> None:
        if self.n < BIAS_SAMPLES:
            self.sum += raw
            self.n += 1
            if self.n == BIAS_SAMPLES:
                self.bias_q8 = self.sum >> (BIAS_SAMPLES_LOG2 - 8)
                self.rest_acc = self.bias_q8 << REST_LOG2
            return
        d = raw * 256 - self.bias_q8
        self.heading_u32 = (self.heading_u32 + (-d if yaw_sign < 0 else d)) & 0xFFFFFFFF

    def rest(self, raw: int, band_q8: int) -> None:
        """A sample at a stop (after step took it): the bias moves 2^-REST_LOG2 of the way to it,
        if it is within band_q8 (LSB/256) of the bias (firmware/imu.c: 1 °/s)."""
        if self.n < BIAS_SAMPLES or abs(raw * 256 - self.bias_q8) > band_q8:
            return
        self.rest_acc += raw * 256 - (self.rest_acc >> REST_LOG2)
        self.bias_q8 = self.rest_acc >> REST_LOG2


def rest_band_q8(fs_sel: int) -> int:
    """firmware/imu.c's IMU_REST_BAND_Q8: 1 °/s in LSB/256 at the robot file's full scale."""
    return (131 >> fs_sel) * 256


def heading_deg(heading: int, lsb_per_dps: float, tick_hz: float) -> float:
    """The heading in degrees from its LSB·tick/256 units."""
    return heading / 256 / tick_hz / lsb_per_dps
