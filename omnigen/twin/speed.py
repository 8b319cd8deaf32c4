"""Twin of firmware/core/speedloop.h, bit-exact: the wheel-speed loop on the encoders
(docs/control.md#wheel-speed-loop). Per side, the counts of a window of steady frames against the
travel the staged steps asked of the side's wheel, and a bounded integral law on the duty's trim
(Q2.14, the third factor of omnigen.twin.motor's refactor)."""
from __future__ import annotations

from dataclasses import dataclass, field

WINDOW_TICKS = 25
LAG_TICKS = 2
SETTLE_TICKS = 5
GAIN_SHIFT = 2
TRIM_ONE_Q14 = 1 << 14
TRIM_MIN_Q14 = 14746
TRIM_MAX_Q14 = 18022
TRUST_SHIFT = 3
MIN_COUNTS = 128
DCOUNT_MAX = 1023
STEP_MAX_Q16 = 1 << 20


@dataclass(frozen=True)
class Params:
    mm_q24_per_count: int        # config.h ENC_MM_Q24_PER_COUNT
    min_want_q16: int            # MIN_COUNTS counts' travel, mm·2^16


def params(mm_q24_per_count: int) -> Params:
    """speed.c's constants for a count's travel (omnigen.twin.odom.mm_q24_per_count)."""
    return Params(mm_q24_per_count, (MIN_COUNTS * mm_q24_per_count) >> 8)


def _clamp(v: int, lo: int, hi: int) -> int:
    return lo if v < lo else hi if v > hi else v


def _div_trunc(a: int, b: int) -> int:
    """C's int32 division: toward zero."""
    q = abs(a) // abs(b)
    return q if (a >= 0) == (b > 0) else -q


@dataclass
class Speed:
    """The window's state; the trims are the caller's (omnigen.twin.motor.Motor.trim_q14)."""
    want_q16: list = field(default_factory=lambda: [0, 0])
    got: list = field(default_factory=lambda: [0, 0])
    step_q16: int = 0
    steady: int = 0
    n: int = 0

    def restart(self) -> None:
        self.step_q16, self.steady, self.n = 0, 0, 0

    def close(self, p: Params, trim_q14: list, side: int) -> int:
        want = self.want_q16[side]
        if want < p.min_want_q16 or want == 0:
            return 0
        want8 = want >> 8
        if self.got[side] < 0:
            return 0
        got8 = (self.got[side] * p.mm_q24_per_count) >> 16
        err8 = want8 - got8
        if abs(err8) >= want8 >> TRUST_SHIFT:
            return 0
        rel_q14 = _div_trunc(err8 * TRIM_ONE_Q14, want8)
        was = trim_q14[side]
        trim_q14[side] = _clamp(was + (rel_q14 >> GAIN_SHIFT), TRIM_MIN_Q14, TRIM_MAX_Q14)
        return int(trim_q14[side] != was)

    def step(self, p: Params, trim_q14: list, driving: bool, step_q16: int, ratio_q14, dl: int, dr: int) -> int:
        """After a tick (speed_step), `trim_q14` (left, right) moved where a window closes: bit s
        set where side s's trim changed."""
        if not driving or step_q16 == 0 or step_q16 != self.step_q16:
            self.restart()
            self.step_q16 = step_q16 if driving else 0
            return 0
        self.steady = min(self.steady + 1, 0xFF)
        if self.n == 0:
            if self.steady < SETTLE_TICKS:
                return 0
            self.want_q16, self.got = [0, 0], [0, 0]
        i = self.n
        step = min(abs(step_q16), STEP_MAX_Q16)
        for side, d in enumerate((dl, dr)):
            if i < WINDOW_TICKS:
                self.want_q16[side] += ((step << 2) * ratio_q14[side]) >> 16
            if i >= LAG_TICKS:
                c = _clamp(d, -DCOUNT_MAX, DCOUNT_MAX)
                self.got[side] += -c if step_q16 < 0 else c
        if i + 1 < WINDOW_TICKS + LAG_TICKS:
            self.n = i + 1
            return 0
        self.n = 0
        return self.close(p, trim_q14, 0) | (self.close(p, trim_q14, 1) << 1)
