"""Twin of firmware/motor.c's arithmetic: a side's duty from the chassis step, its speed ratio
and its factor (1 / the side's gain, times the battery's nominal / measured voltage, times the
wheel-speed loop's trim in a firmware with encoders: omnigen.twin.speed), within the robot's limits, and the first-order error diffusion into whole counts of 256. The register
staging and latching have no twin: they are timing, which simavr shows."""
from __future__ import annotations

from dataclasses import dataclass, field

from .fixmul import fixmul_u32_u16_shr16

MOTOR_LEFT, MOTOR_RIGHT = 0, 1
FULL_COUNTS = 256
ONE_Q14 = 1 << 14


@dataclass
class Motor:
    max_step_q16: int           # CONFIG_MAX_STEP_Q16
    max_wheel_duty_q16: int     # CONFIG_MAX_WHEEL_DUTY_Q16
    duty_preshift: int          # CONFIG_MOTOR_DUTY_PRESHIFT
    duty_mul: int               # CONFIG_MOTOR_DUTY_MUL
    dither_q16: list = field(default_factory=lambda: [0, 0])
    inv_gain_q14: list = field(default_factory=lambda: [ONE_Q14, ONE_Q14])
    battery_q14: int = ONE_Q14
    factor_q14: list = field(default_factory=lambda: [ONE_Q14, ONE_Q14])
    cap_q16: list = None
    trim_q14: list | None = None  # a firmware with encoders: the wheel-speed loop's trims (omnigen.twin.speed)

    def __post_init__(self):
        if self.cap_q16 is None:
            self.cap_q16 = [self.max_wheel_duty_q16] * 2

    @classmethod
    def from_config(cls, cfg) -> "Motor":
        """From an omnigen.plan.firmware_config.FirmwareConfig."""
        return cls(cfg.max_step_q16, cfg.max_wheel_duty_q16, cfg.motor_duty_preshift, cfg.motor_duty_mul)

    def refactor(self) -> None:
        for s in (MOTOR_LEFT, MOTOR_RIGHT):
            f = (self.inv_gain_q14[s] * self.battery_q14) >> 14
            if self.trim_q14 is not None:
                f = (min(f, 0xFFFF) * self.trim_q14[s]) >> 14
            self.factor_q14[s] = min(f, 0xFFFF)
            self.cap_q16[s] = min(fixmul_u32_u16_shr16(self.max_wheel_duty_q16 << 2, self.factor_q14[s]),
                                  FULL_COUNTS << 16)

    def motor_set_gain(self, side: int, gain_q14: int) -> None:
        self.inv_gain_q14[side] = (1 << 28) // gain_q14
        if self.trim_q14 is not None:
            self.trim_q14[side] = ONE_Q14
        self.refactor()

    def motor_set_battery(self, scale_q14: int) -> None:
        self.battery_q14 = scale_q14
        self.refactor()

    def motor_off(self) -> None:
        self.dither_q16 = [0, 0]

    def dither(self, side: int, duty_q16: int) -> int:
        acc = duty_q16 + self.dither_q16[side]
        self.dither_q16[side] = acc & 0xFFFF
        return min(acc >> 16, FULL_COUNTS)

    def motor_stage(self, step_q16: int, ratio_q14) -> tuple[int, int]:
        """Counts (left, right) of 256 for the next frame."""
        step_q16 = min(step_q16, self.max_step_q16)
        u = fixmul_u32_u16_shr16(step_q16 << self.duty_preshift, self.duty_mul)
        duty = [min(fixmul_u32_u16_shr16(fixmul_u32_u16_shr16(u << 2, self.factor_q14[side]), ratio_q14[side]),
                    self.cap_q16[side])
                for side in (MOTOR_LEFT, MOTOR_RIGHT)]
        return self.dither(MOTOR_LEFT, duty[MOTOR_LEFT]), self.dither(MOTOR_RIGHT, duty[MOTOR_RIGHT])
