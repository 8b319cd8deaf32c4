"""Twin of firmware/core/gyro_scale.h: the gyro's scale correction (imu.gyro_scale_ppm) as the
firmware applies it when the heading is read, heading + floor(heading · k / 2^20) with
k = ppm · 2^20 / 10^6 rounded half away from zero, modulo 2^32 and read as int32."""
from __future__ import annotations

Q = 20


def scale_q20(ppm: int) -> int:
    """k of a ppm value, as the C's truncating division rounds it."""
    p = ppm * 16384
    n = p + (-7812 if p < 0 else 7812)
    return -(-n // 15625) if n < 0 else n // 15625


def scaled(heading: int, k: int) -> int:
    """The heading (LSB·tick/256, as int32) read with the correction k."""
    v = (heading + ((heading * k) >> Q)) & 0xFFFFFFFF
    return v - (1 << 32) if v & 0x80000000 else v


def ppm_for(true_deg: float, read_deg: float, ppm_now: int) -> float:
    """The ppm that makes a turn read (with `ppm_now` in force) as `read_deg` read `true_deg`:
    the raw heading is read_deg / (1 + ppm_now / 10^6)."""
    return (true_deg / read_deg * (1 + ppm_now / 1e6) - 1) * 1e6
