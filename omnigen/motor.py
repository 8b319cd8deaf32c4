"""Twin of firmware/motor.c's arithmetic: a side's duty from the chassis step and its speed
ratio, within the robot's limits, and the first-order error diffusion into whole counts of 256.
The register staging and latching have no twin: they are timing, which simavr shows."""
from __future__ import annotations

from dataclasses import dataclass, field

from .fixmul import fixmul_u32_u16_shr16

MOTOR_LEFT, MOTOR_RIGHT = 0, 1
FULL_COUNTS = 256


@dataclass
class Motor:
    max_step_q16: int           # CONFIG_MAX_STEP_Q16
    max_wheel_duty_q16: int     # CONFIG_MAX_WHEEL_DUTY_Q16
    duty_preshift: int          # CONFIG_MOTOR_DUTY_PRESHIFT
    duty_mul: int               # CONFIG_MOTOR_DUTY_MUL
    dither_q16: list = field(default_factory=lambda: [0, 0])

    @classmethod
    def from_config(cls, cfg) -> "Motor":
        """From an omnigen.board.FirmwareConfig."""
        return cls(cfg.max_step_q16, cfg.max_wheel_duty_q16, cfg.motor_duty_preshift, cfg.motor_duty_mul)

    def motor_off(self) -> None:
        self.dither_q16 = [0, 0]

    def dither(self, side: int, duty_q16: int) -> int:
        acc = duty_q16 + self.dither_q16[side]
        self.dither_q16[side] = acc & 0xFFFF
        return min(acc >> 16, FULL_COUNTS)

    def motor_stage(self, step_q16: int, ratio_q14) -> tuple[int, int]:
        """Counts (left, right) of 256 for the next frame."""
        step_q16 = min(step_q16, self.max_step_q16)
        unit = fixmul_u32_u16_shr16(step_q16 << self.duty_preshift, self.duty_mul)
        duty = [min(fixmul_u32_u16_shr16(unit, ratio_q14[side]), self.max_wheel_duty_q16)
                for side in (MOTOR_LEFT, MOTOR_RIGHT)]
        return self.dither(MOTOR_LEFT, duty[MOTOR_LEFT]), self.dither(MOTOR_RIGHT, duty[MOTOR_RIGHT])
