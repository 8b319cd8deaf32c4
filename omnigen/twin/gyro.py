"""Twin of firmware/core/gyro.h: the gyro's bias at rest (Q8 mean of the first samples) and the
heading integrated from (sample·256 − bias)·yaw_sign, modulo 2^32 and read as int32; at stops the
bias refined by every sample, as an exponential mean whose weight halves each time the count of
samples in it doubles (2^-10 from the 512th), down to 2^-REST_LOG2_MAX."""
from __future__ import annotations

from dataclasses import dataclass

BIAS_SAMPLES_LOG2 = 9
BIAS_SAMPLES = 1 << BIAS_SAMPLES_LOG2
REST_LOG2_MAX = 14
REST_N_MAX = 1 << (REST_LOG2_MAX - 1)
REST_SETTLE_TICKS = 10


def rest_log2(n: int) -> int:
    """The weight's log2 for a stop sample with n samples in the bias: n's bit length, at most
    REST_LOG2_MAX (n >= BIAS_SAMPLES)."""
    return min(max(n.bit_length(), BIAS_SAMPLES_LOG2 + 1), REST_LOG2_MAX)


@dataclass
class GyroEst:
    sum: int = 0
    n: int = 0
    bias_q8: int = 0
    heading_u32: int = 0
    frac: int = 0          # the mean's part below bias_q8, in 2^-rest_log2(n) of an LSB/256

    @property
    def ready(self) -> bool:
        return self.n >= BIAS_SAMPLES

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
                drop = BIAS_SAMPLES_LOG2 - 8      # the bits the shift drops, kept in frac
                self.bias_q8 = self.sum >> drop
                self.frac = (self.sum & ((1 << drop) - 1)) << (BIAS_SAMPLES_LOG2 + 1 - drop)
            return
        d = raw * 256 - self.bias_q8
        self.heading_u32 = (self.heading_u32 + (-d if yaw_sign < 0 else d)) & 0xFFFFFFFF

    def rest(self, raw: int, band_q8: int) -> None:
        """A sample at a stop (after step took it): the mean bias_q8 + frac/2^k moves 2^-k of the
        way to it (k = rest_log2(n)), if it is within band_q8 (LSB/256) of the bias
        (firmware/imu.c: 1 °/s); at the next power of two of the count frac doubles into the
        next k's units."""
        off = raw * 256 - self.bias_q8
        if self.n < BIAS_SAMPLES or abs(off) > band_q8:
            return
        k = rest_log2(self.n)
        t = self.frac + off
        self.bias_q8 += t >> k
        self.frac = t & ((1 << k) - 1)
        if self.n < REST_N_MAX:
            self.n += 1
            if rest_log2(self.n) != k:
                self.frac <<= 1

    @property
    def mean_q8(self) -> float:
        """The mean the bias is the floor of, in LSB/256 (a test's view, not the firmware's)."""
        return self.bias_q8 + self.frac / (1 << rest_log2(self.n)) if self.ready else 0.0


def rest_band_q8(fs_sel: int) -> int:
    """firmware/imu.c's IMU_REST_BAND_Q8: 1 °/s in LSB/256 at the robot file's full scale."""
    return (131 >> fs_sel) * 256


def heading_deg(heading: int, lsb_per_dps: float, tick_hz: float) -> float:
    """The heading in degrees from its LSB·tick/256 units."""
    return heading / 256 / tick_hz / lsb_per_dps
