"""Twin of firmware/core/heading.h, bit-exact: the planned heading integrated from what the tick
commands, its error against the gyro's heading (omnigen.twin.gyro's units, modulo 2^32) and the
bounded corrections of the next tick's curvature and crab angle (docs/control.md)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

ARC, CRAB = 0, 1
DELAY_TICKS = 3
SETTLE_TICKS = DELAY_TICKS + 1
YAW_SHIFT = 30
GAIN_SHIFT = 16
CDEG_SHIFT = 8
KAPPA_LAG_MAX = 4
U32 = 0xFFFFFFFF


def _s32(v: int) -> int:
    v &= U32
    return v - (1 << 32) if v & 0x80000000 else v


def _clamp(v: int, lim: int) -> int:
    return lim if v > lim else -lim if v < -lim else v


@dataclass(frozen=True)
class Params:
    yaw_mul: int
    gain_mul: int
    dkappa_max_q32: int
    phi_mul: int
    dphi_max_cdeg: int
    dphi_step_cdeg: int
    kappa_lag: int = 0
    cdeg_mul: int = 0


def units_per_rad(lsb_per_deg_s: float, tick_hz: int) -> float:
    """The gyro heading's units (LSB·tick/256) per radian."""
    return 256 * tick_hz * lsb_per_deg_s * 180 / math.pi


def params(lsb_per_deg_s: float, tick_hz: int, hold_mm: float, dkappa_max_per_mm: float,
           dphi_max_cdeg: int, dphi_step_cdeg: int, presteer_ms: float = 0.0) -> Params:
    """The constants for a gyro scale: `hold_mm` is the distance over which an arc's heading
    error decays by e (0: no arc correction); the corrections' bounds; the servos' pre-steer,
    as whole ticks of lag (at most KAPPA_LAG_MAX)."""
    u = units_per_rad(lsb_per_deg_s, tick_hz)
    return Params(yaw_mul=round(u / 4),
                  gain_mul=round(2**48 / (hold_mm * u)) if hold_mm else 0,
                  dkappa_max_q32=round(dkappa_max_per_mm * 2**32),
                  phi_mul=round(2**32 * 18000 / (math.pi * u)),
                  dphi_max_cdeg=dphi_max_cdeg, dphi_step_cdeg=min(0xFFFF, dphi_step_cdeg),
                  kappa_lag=min(KAPPA_LAG_MAX, round(presteer_ms * tick_hz / 1000)),
                  cdeg_mul=round(u * math.pi / 18000 * 2**CDEG_SHIFT))


def yaw(p: Params, kappa_q32: int, speed_q16: int) -> int:
    return _s32(((kappa_q32 * speed_q16) >> 16) * p.yaw_mul >> YAW_SHIFT)


@dataclass
class Heading:
    ref: int = 0
    due: list = field(default_factory=lambda: [0] * DELAY_TICKS)
    kappa: list = field(default_factory=lambda: [0] * KAPPA_LAG_MAX)
    crab_ref: int = 0
    crab_phi: int = 0
    crab_moved: int = 0
    dkappa_q32: int = 0
    dphi_cdeg: int = 0
    start: int = 0
    anchored: int = 0

    def reset(self, measured: int) -> None:
        m = measured & U32
        self.start, self.anchored = m, 1
        self.ref, self.due, self.crab_ref = m, [0] * DELAY_TICKS, m
        self.kappa = [0] * KAPPA_LAG_MAX
        self.crab_phi, self.crab_moved, self.dkappa_q32, self.dphi_cdeg = 0, 0, 0, 0

    def step(self, p: Params, measured: int, steer: int, value: int, speed_q16: int,
             has_plan: int = 0, plan_cdeg: int = 0, approach: int = 0) -> None:
        measured &= U32
        self.ref = (self.ref + self.due[-1]) & U32
        kappa_now = value if steer == ARC else 0
        kappa = kappa_now
        if p.kappa_lag:
            kappa = self.kappa[p.kappa_lag - 1]
            self.kappa = [kappa_now] + self.kappa[:-1]
        self.due = [yaw(p, kappa, speed_q16) if steer == ARC else 0] + self.due[:-1]
        e = _s32(measured - self.ref)
        ea = max(-(1 << 31), min((1 << 31) - 1, e + (approach if speed_q16 > 0 else -approach if speed_q16 < 0 else 0)))
        c = _clamp((ea * p.gain_mul) >> GAIN_SHIFT, p.dkappa_max_q32)
        self.dkappa_q32 = -c if speed_q16 > 0 else c if speed_q16 < 0 else 0
        if steer != CRAB or value != self.crab_phi:
            self.crab_moved = 0
            self.crab_phi = value if steer == CRAB else 0
        if self.crab_moved < SETTLE_TICKS:
            self.crab_ref, self.dphi_cdeg = measured, 0
            if steer == CRAB and speed_q16 != 0:
                self.crab_moved += 1
            return
        ref = self.crab_ref
        if has_plan and self.anchored:
            ref = (self.start + ((plan_cdeg * p.cdeg_mul) >> CDEG_SHIFT)) & U32
        turned = _s32(measured - ref)
        want = _clamp(-((turned * p.phi_mul) >> 32), p.dphi_max_cdeg)
        d = want - self.dphi_cdeg
        s = p.dphi_step_cdeg
        self.dphi_cdeg += s if d > s else -s if d < -s else d
