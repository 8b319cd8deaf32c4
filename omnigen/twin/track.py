"""Twin of firmware/core/track.h, bit-exact: the cross-track offset the heading hold's past errors
drove the robot off its plan (mm·2^16, left of the plan's heading > 0), integrated over the
encoders' distance, and the bounded approach angle (gyro units) it asks the arc law for
(docs/control.md#cross-track)."""
from __future__ import annotations

from dataclasses import dataclass

from .heading import _clamp      # the twins' one saturating clamp

DS_MAX_Q16 = 1 << 20
E_SHIFT = 8
Y_SHIFT = 8
I32_MAX = (1 << 31) - 1
PRODUCT_LIMIT = 1 << 31              # shifted_max(e_max)·track_mul and shifted_max(y_max)·approach_mul below this


def shifted_max(v_max: int) -> int:
    """The largest |v >> 8| for v in [-v_max, v_max]: the shift floors, so it is -v_max's."""
    return (v_max + 255) >> 8


@dataclass(frozen=True)
class Params:
    track_mul: int
    e_max: int
    approach_mul: int
    y_max_q16: int


def params(units_per_rad: float, approach_mm: float, approach_max_rad: float,
           e_max_rad: float = 0.2) -> Params:
    """The constants for a gyro's heading units per radian (omnigen.twin.heading.units_per_rad):
    the offset closes over `approach_mm` (the approach angle is offset / approach_mm rad), counted
    up to the offset whose approach is `approach_max_rad`; the heading error is taken as a small
    angle up to `e_max_rad`."""
    return Params(track_mul=round(2**40 / units_per_rad), e_max=round(e_max_rad * units_per_rad),
                  approach_mul=round(units_per_rad / approach_mm),
                  y_max_q16=round(approach_max_rad * approach_mm * 65536))


@dataclass
class Track:
    y_q16: int = 0

    def reset(self) -> None:
        self.y_q16 = 0

    def step(self, p: Params, crab: int, e: int, ds_q16: int) -> None:
        if crab:
            self.y_q16 = 0
            return
        ds = _clamp(ds_q16, DS_MAX_Q16)
        e_q32 = (_clamp(e, p.e_max) >> E_SHIFT) * p.track_mul
        dy = (ds * e_q32) >> 32
        self.y_q16 = _clamp(self.y_q16 + dy, I32_MAX)     # saturated, symmetric

    def approach(self, p: Params) -> int:
        return ((_clamp(self.y_q16, p.y_max_q16) >> Y_SHIFT) * p.approach_mul) >> Y_SHIFT
