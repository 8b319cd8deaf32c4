"""The firmware's robot constants, computed (config.h renders them; omnigen.gen.board): the
speed and acceleration steps the schedules are encoded in, the straight-ahead OCRs, the motor
duty scale, and FirmwareConfig, every constant in the firmware's own units. The compiled robot
(omnigen.plan.compiled) builds it once; the twins, the simulator, the bench and the renderer read
it. Units and formats: docs/firmware.md, docs/fixedpoint.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import UserError
from ..link import protocol
from ..model import identity, kinematics
from ..model.chassis import MODULES
from ..target import SERVO_TICKS_PER_US, SERVO_TOP, TICK_HZ
from ..twin import heading as heading_twin
from ..twin import track as track_twin
from ..twin.sched import Limits
from .tables import ocr_limits as servo_ocr_limits  # the one definition of the hard clamp

Q16 = 1 << 16
# `drive V` converts mm/s to a step as V << 15 in 32 bits (control.c step_of; config.h asserts it)
DRIVE_SPEED_MAX_MM_S = (1 << 17) - 1


def pulse_to_ocr(pulse_us: float) -> int:
    """Nearest OCR: fast PWM mode 14 makes a pulse of OCR + 1 ticks."""
    return int(math.floor(pulse_us * SERVO_TICKS_PER_US + 0.5)) - 1


def straight_ocrs(robot, table=None) -> tuple[dict, str]:
    """kin_lookup(0) per module, and where the numbers came from.

    With the generated tables at hand (an omnigen.plan.tables.Table), their straight-ahead commands:
    the reset state must be exactly what the tick later writes for κ = 0. Without, the float
    model rounded to the nearest tick, which is how the tables define κ = 0 too.
    """
    if table is not None:
        return {m: int(table.straight_ocr[m]) for m in MODULES}, "the tables' straight_ocr"
    st = kinematics.inverse(robot.geometry, [0.0])
    lo, hi = servo_ocr_limits(robot)
    out = {}
    for i, m in enumerate(MODULES):
        pulse = float(kinematics.servo_pulse_us(robot, m, st.servo_deg[i, 0]))
        out[m] = min(max(pulse_to_ocr(pulse), lo), hi)
    return out, "float model rounded to the nearest tick"


def accel_step_q16(robot) -> int:
    """drive.accel_mm_s2 as a step change per tick (mm/tick² · 2^16)."""
    return max(1, round(robot.drive.accel_mm_s2 / TICK_HZ**2 * Q16))


def max_step_q16(robot) -> int:
    """drive.max_speed_mm_s as a step (mm/tick · 2^16)."""
    return round(robot.drive.max_speed_mm_s / TICK_HZ * Q16)


def max_wheel_step_q16(robot) -> int:
    """motor.max_wheel_speed_mm_s as a step (mm/tick · 2^16)."""
    return round(robot.motor.max_wheel_speed_mm_s / TICK_HZ * Q16)


def sched_limits(robot, table):
    """What the firmware lets any schedule do (firmware/run_limits.c run_limits), for the twin's check."""
    return Limits(identity.plan_hash(robot), max_step_q16(robot), max_wheel_step_q16(robot),
                  int(table.kappa_max_q32), int(table.crab.max_cdeg), accel_step_q16(robot),
                  heading=bool(robot.imu))


def _motor_duty_scale(full_step_q16: int) -> tuple[int, int, float]:
    """PRESHIFT, MUL for the firmware's duty: unit = floor((step << PRESHIFT)·MUL / 2^16),
    duty_q16 (counts·2^16 of 256) = floor(unit·ratio_q14 / 2^16) = step·ratio·2^10 / full.

    So MUL = 2^(42 - PRESHIFT) / full. A whole-byte PRESHIFT (a register move on the AVR)
    when it leaves MUL at least 14 significant bits, else the most precise 16-bit MUL; the
    pre-shifted full-duty step must fit 32 bits."""
    def candidate(preshift):
        mul = round((1 << (42 - preshift)) / full_step_q16)
        if 1 <= mul < 1 << 16 and full_step_q16 << preshift < 1 << 32:
            exact = (1 << (42 - preshift)) / full_step_q16
            return preshift, mul, abs(mul - exact) / exact
        return None
    for preshift in (8, 16, 0, 24):
        c = candidate(preshift)
        if c and c[1] >= 1 << 14:
            return c
    found = [c for c in map(candidate, range(0, 33)) if c]
    if not found:
        raise UserError("motor.full_duty_speed_mm_s: no 16-bit duty scale (got an extreme value; "
                        "expected 1..100000 mm/s)")
    return max(found, key=lambda c: c[1])


def _check_firmware_range(robot, key: str, value: float, limit: float, unit: str) -> None:
    if value > limit:
        raise UserError(f"{robot.path}: {key}: beyond the firmware's fixed-point range "
                        f"(got {value:g} {unit}; expected <= {limit:g} {unit})")


@dataclass(frozen=True)
class ModuleConfig:
    module: str
    straight_ocr: int           # kin_lookup(0): the reset state and the tables' κ = 0
    straight_deg: float
    straight_pulse_us: float
    trim_us: float
    reversed: bool


@dataclass(frozen=True)
class FirmwareConfig:
    """Every robot constant of the firmware in its own units (config.h renders each field):
    computed once from the robot file, read by the Python twin, the simulator and the bench
    as attributes. docs/firmware.md, docs/fixedpoint.md."""
    robot_name: str
    sha256: str
    plan_hash: tuple            # omnigen.model.identity: what a schedule must have been planned for
    plan_id: str
    f_cpu_hz: int
    tick_hz: int
    servo_top: int
    baud: int
    ubrr: int
    u2x: int
    baud_error_pct: float
    pulse_min_us: float
    pulse_max_us: float
    servo_ocr_min: int          # the hard clamp of every servo OCR write
    servo_ocr_max: int
    straight_origin: str
    modules: tuple              # ModuleConfig, in chassis order
    full_duty_speed_mm_s: float
    motor_full_step_q16: int
    motor_duty_preshift: int    # duty unit = floor((step << PRESHIFT) * MUL / 2^16)
    motor_duty_mul: int
    motor_mul_error: float
    max_wheel_speed_mm_s: float
    max_wheel_step_q16: int
    max_wheel_duty_q16: int     # the duty (counts of 256 * 2^16) no motor side ever exceeds
    max_speed_mm_s: float
    max_speed_mm_s_int: int     # `drive V` takes whole mm/s: the largest one allowed
    max_step_q16: int
    accel_mm_s2: float
    accel_step_q16: int
    presteer_ms: float
    lead_q8: int                # the lead position: half a step (the frame's middle) + the pre-steer
    settle_ticks: int           # `run`: steer before the motors go (dead time + the whole range)
    swing_free_cdeg: int        # a crab change the servos turn within one tick (no settle)
    swing_dead_q16: int         # the servo's dead time, ticks·2^16, rounded up
    swing_q16_per_cdeg: int     # its slew, ticks·2^16 per 0.01 deg, rounded up
    drive_timeout_ms: float
    drive_timeout_ticks: int
    ir_active_low: bool
    clear_ms: float
    ir_clear_ticks: int
    on_clear: str
    battery_pin: str = ""       # "" without [battery]
    battery_adc_channel: int = 0
    # The heading hold (core/heading.h, docs/control.md), for the robot file's gyro scale (the
    # part's default, ±500 °/s, without [imu]: config.h states them only with [imu])
    heading_lsb_per_deg_s: float = 65.5
    heading_hold_mm: float = 0.0        # an arc's heading error decays by e over this distance
    heading: heading_twin.Params | None = None
    # The cross-track estimate (core/track.h, docs/control.md#cross-track): with [encoders] (the
    # firmware builds it with a gyro too), for the same gyro scale; None without encoders
    track_approach_mm: float = 0.0      # an offset's approach angle is offset / this, in rad
    track: track_twin.Params | None = None

    @property
    def sha256_prefix(self) -> str:
        return self.sha256[:16]


# The heading hold's constants (docs/control.md#closed-loop-heading-hold): a heading error decays
# by e over HEADING_HOLD_MM driven (tau = 0.5 s at 100 mm/s); the arc correction stays within a
# 2 m radius, the crab's within 5 deg.
HEADING_HOLD_MM = 50.0
HEADING_DKAPPA_MAX_PER_MM = 1 / 2000
HEADING_DPHI_MAX_CDEG = 500
IMU_DEFAULT_LSB_PER_DEG_S = 65.5        # imu.h's IMU_FS_SEL 1
# The cross-track term (docs/control.md#cross-track): the approach angle offset / D with D = 4 L
# makes the offset's two poles one (critically damped, each decaying over 2 L = 100 mm); the
# approach stays within what the arc bound turns at the hold's gain (L / 2000 mm = 1.43 deg).
TRACK_APPROACH_MM = 4 * HEADING_HOLD_MM
TRACK_APPROACH_MAX_RAD = HEADING_HOLD_MM * HEADING_DKAPPA_MAX_PER_MM

SETTLE_TICKS_MAX = 255                  # CONFIG_SETTLE_TICKS is a uint8_t


def firmware_config(robot, table=None) -> FirmwareConfig:
    """The firmware's constants for `robot`. `table` (omnigen.plan.tables.Table) supplies the
    straight-ahead OCRs, so they equal the generated tables' kin_lookup(0) by construction."""
    ubrr, u2x, err = protocol.uart_divisor(robot.mcu.f_cpu_hz, robot.mcu.baud)
    if abs(err) > protocol.UART_MAX_ERROR_PCT:
        raise UserError(f"{robot.path}: mcu.baud: {robot.mcu.baud} is {err:+.2f} % off at "
                        f"{robot.mcu.f_cpu_hz} Hz (got {robot.mcu.baud}; expected a rate within "
                        f"±{protocol.UART_MAX_ERROR_PCT} %, e.g. 38400 or 250000)")
    _check_firmware_range(robot, "drive.max_speed_mm_s", robot.drive.max_speed_mm_s, DRIVE_SPEED_MAX_MM_S, "mm/s")
    sv = robot.servo
    settle_s = sv.dead_time_ms / 1000 + 2 * sv.max_deg / sv.slew_deg_per_s
    if not settle_s * TICK_HZ <= SETTLE_TICKS_MAX:
        # the settle before a run is a uint8 count of ticks
        raise UserError(f"{robot.path}: servo.slew_deg_per_s: the servos take {settle_s:.4g} s to settle over their "
                        f"range (dead time plus 2 x max_deg at the slew; got {sv.slew_deg_per_s:g} °/s; expected a "
                        f"settle within the firmware's {SETTLE_TICKS_MAX / TICK_HZ:g} s)")
    ocr_lo, ocr_hi = servo_ocr_limits(robot)
    straight, origin = straight_ocrs(robot, table)
    st = kinematics.inverse(robot.geometry, [0.0])
    modules = tuple(ModuleConfig(m, straight[m], float(st.servo_deg[i, 0]),
                                 float(kinematics.servo_pulse_us(robot, m, st.servo_deg[i, 0])),
                                 robot.modules[m].trim_us, robot.modules[m].reversed)
                    for i, m in enumerate(MODULES))
    full_step = round(robot.motor.full_duty_speed_mm_s / TICK_HZ * Q16)
    preshift, mul, mul_err = _motor_duty_scale(full_step)
    sv = robot.servo
    lsb = robot.imu.lsb_per_deg_s if robot.imu else IMU_DEFAULT_LSB_PER_DEG_S
    return FirmwareConfig(
        robot_name=robot.name, sha256=robot.sha256,
        plan_hash=tuple(identity.plan_hash(robot)), plan_id=identity.plan_id(robot),
        f_cpu_hz=robot.mcu.f_cpu_hz, tick_hz=TICK_HZ, servo_top=SERVO_TOP,
        baud=robot.mcu.baud, ubrr=ubrr, u2x=int(u2x), baud_error_pct=err,
        pulse_min_us=sv.pulse_min_us, pulse_max_us=sv.pulse_max_us,
        servo_ocr_min=ocr_lo, servo_ocr_max=ocr_hi, straight_origin=origin, modules=modules,
        full_duty_speed_mm_s=robot.motor.full_duty_speed_mm_s, motor_full_step_q16=full_step,
        motor_duty_preshift=preshift, motor_duty_mul=mul, motor_mul_error=mul_err,
        max_wheel_speed_mm_s=robot.motor.max_wheel_speed_mm_s, max_wheel_step_q16=max_wheel_step_q16(robot),
        max_wheel_duty_q16=min(256 << 16, math.floor(robot.motor.max_wheel_speed_mm_s
                                                     / robot.motor.full_duty_speed_mm_s * (256 << 16))),
        max_speed_mm_s=robot.drive.max_speed_mm_s,
        max_speed_mm_s_int=int(math.floor(robot.drive.max_speed_mm_s + 1e-9)),
        max_step_q16=max_step_q16(robot),
        accel_mm_s2=robot.drive.accel_mm_s2, accel_step_q16=accel_step_q16(robot),
        presteer_ms=sv.presteer_ms, lead_q8=round((0.5 + sv.presteer_ms / 1000 * TICK_HZ) * 256),
        settle_ticks=math.ceil((sv.dead_time_ms / 1000 + 2 * sv.max_deg / sv.slew_deg_per_s) * TICK_HZ),
        swing_free_cdeg=min(0xFFFF, math.floor(sv.slew_deg_per_s / TICK_HZ * 100)),
        swing_dead_q16=math.ceil(sv.dead_time_ms / 1000 * TICK_HZ * Q16),
        swing_q16_per_cdeg=math.ceil(Q16 * TICK_HZ / (100 * sv.slew_deg_per_s)),
        drive_timeout_ms=robot.drive.drive_timeout_ms,
        drive_timeout_ticks=max(1, math.ceil(robot.drive.drive_timeout_ms * TICK_HZ / 1000)),
        ir_active_low=robot.ir.active_low, clear_ms=robot.ir.clear_ms,
        ir_clear_ticks=max(1, math.ceil(robot.ir.clear_ms * TICK_HZ / 1000)), on_clear=robot.ir.on_clear,
        battery_pin=robot.battery.pin.name if robot.battery else "",
        battery_adc_channel=robot.battery.adc_channel if robot.battery else 0,
        heading_lsb_per_deg_s=lsb, heading_hold_mm=HEADING_HOLD_MM,
        heading=heading_twin.params(lsb, TICK_HZ, HEADING_HOLD_MM, HEADING_DKAPPA_MAX_PER_MM,
                                    HEADING_DPHI_MAX_CDEG, min(0xFFFF, math.floor(sv.slew_deg_per_s / TICK_HZ * 100)),
                                    sv.presteer_ms),
        track_approach_mm=TRACK_APPROACH_MM if robot.encoders else 0.0,
        track=track_twin.params(heading_twin.units_per_rad(lsb, TICK_HZ), TRACK_APPROACH_MM, TRACK_APPROACH_MAX_RAD)
        if robot.encoders else None,
    )
