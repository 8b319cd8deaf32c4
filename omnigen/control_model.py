"""Bit-exact Python twin of the firmware's run-mode control tick (firmware/control.c, motor.c).

Per 50 Hz tick it does what `control_tick` does in CONTROL_RUN: the IR debounce, the catch-up
ramp after an obstacle, the lead position (mid-step plus the pre-steer distance), the schedule
advance, the table lookup (omnigen.tables.lookup, bit-exact with kin_lookup) and the motor
duty with its error diffusion. `omnigen sim --model` drives the same physics with its output
as `--firmware` does with the pins of the compiled ELF; tests require both to agree frame by
frame.

Frame convention (as the firmware): tick j runs at the start of frame j and stages the servo
OCRs and motor counts that frame j+1 carries; a tick that stops the motors does so at once,
in frame j.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import tables
from .board import config_context
from .schedule import Cursor

IR_FRONT, IR_REAR = 0b0011, 0b1100      # FL|FR, RL|RR (firmware/ir.h)


def fixmul(x: int, r: int) -> int:
    """floor(x · r / 2^16) for uint32 x, uint16 r (firmware/fixmul.h)."""
    return ((x & 0xFFFFFFFF) * r) >> 16


@dataclass(frozen=True)
class Frames:
    """Per frame j (0 = the frame of the first tick): what the pins carry."""
    servo_ocr: np.ndarray      # (4, F)
    counts: np.ndarray         # (2, F) motor duty counts of 256 (0 = disconnected)
    forward: np.ndarray        # (F,) direction pins high
    kappa_q32: np.ndarray      # (F,) curvature the servo OCRs of the frame were looked up for
    s_q16: np.ndarray          # (F,) schedule position at the frame's end
    obstacle: np.ndarray       # (F,) bool: held by an obstacle in that frame's tick


@dataclass
class _Tick:
    kappa_q32: int
    ocr: tuple            # staged servo OCRs (the next frame)
    counts: tuple         # staged motor counts (the next frame); (0, 0) when stopped
    forward: bool
    stopped: bool         # the tick turned the motors off at once (this frame)
    s_q16: int
    obstacle: bool


class RunModel:
    """The firmware after `run`: the settle ticks (servos steer to the start, motors off), then
    the schedule; idle frames before `run` are not modelled (servos straight, motors off)."""

    def __init__(self, robot, table, image: bytes):
        cfg = config_context(robot, "model", table)
        self.table = table
        self.full_step = cfg["motor_full_step_q16"]
        self.preshift = cfg["motor_duty_preshift"]
        self.mul = cfg["motor_duty_mul"]
        self.accel = cfg["accel_step_q16"]
        self.clear_ticks = cfg["ir_clear_ticks"]
        self.resume = cfg["on_clear"] == "resume"
        self.lead_q8 = cfg["lead_q8"]
        self.settle_ticks = cfg["settle_ticks"]
        self.image = image

    def _ramp(self, speed: int, target: int) -> int:
        a = self.accel
        if target > speed:
            return speed + a if target - speed > a else target
        return speed - a if speed - target > a else target

    def ticks(self, ir_by_tick=None, max_ticks: int = 10**6) -> list[_Tick]:
        """Tick until the run halts (done or aborted), that tick included.

        ir_by_tick(j) -> active IR bits at tick j (bit 0 FL, 1 FR, 2 RL, 3 RR)."""
        sched = Cursor(self.image)
        speed, ramping, run_ended, obstacle, clear = 0, False, False, False, 0
        dither = [0, 0]
        kappa = 0
        cmd_kappa, cmd = None, None
        out: list[_Tick] = []
        for j in range(max_ticks):
            ir = ir_by_tick(j) if ir_by_tick else 0
            halt, held = False, False
            if run_ended:
                halt, kappa, speed = True, 0, 0
            elif j < self.settle_ticks:         # steer to the start's curvature, motors off
                kappa, speed = sched.kappa_lead_q32(0), 0
            else:
                planned = sched.step_q16
                facing = IR_FRONT if planned > 0 else 0
                # obstacle_holds(): the first active sample holds, going on needs clear_ticks
                if not obstacle:
                    held = obstacle = bool(ir & facing)
                    clear = 0
                elif ir & facing:
                    held, clear = True, 0
                else:
                    clear += 1
                    held = clear < self.clear_ticks
                    if not held:
                        obstacle = False
                        if not self.resume:
                            held = halt = True
                if held:
                    speed, ramping = 0, True
                else:
                    step = planned
                    if ramping:
                        step = self._ramp(speed, planned)
                        ramping = step != planned
                    pos = sched.position_q16()
                    # the lead position: mid-frame plus the pre-steer, never moving back
                    kappa = sched.kappa_lead_q32(fixmul(step << 8, self.lead_q8))
                    if not sched.advance(step):
                        run_ended = True
                    speed = sched.position_q16() - pos
            if cmd_kappa != kappa:
                ocr, ratio = tables.lookup(self.table, [kappa])
                cmd = (tuple(int(v) for v in ocr[:, 0]), tuple(int(v) for v in ratio[:, 0]))
                cmd_kappa = kappa
            if speed == 0:
                counts, dither = (0, 0), [0, 0]
            else:
                step = min(abs(speed), self.full_step)
                unit = fixmul(step << self.preshift, self.mul)
                counts = []
                for side in (0, 1):
                    acc = fixmul(unit, cmd[1][side]) + dither[side]
                    counts.append(min(acc >> 16, 256))
                    dither[side] = acc & 0xFFFF
                counts = tuple(counts)
            out.append(_Tick(kappa, cmd[0], counts, speed >= 0, speed == 0, sched.position_q16(), held))
            if halt:
                break
        return out

    def frames(self, ir_by_tick=None) -> Frames:
        """Frames 0 .. J+1 for ticks 0 .. J: frame j carries tick j-1's staging (frame 0 the
        straight-ahead idle state), with the motors off where tick j stopped them."""
        ticks = self.ticks(ir_by_tick)
        straight = tuple(int(v) for v in tables.lookup(self.table, [0])[0][:, 0])
        prev = [_Tick(0, straight, (0, 0), True, True, 0, False)] + ticks
        now = ticks + [_Tick(0, ticks[-1].ocr, (0, 0), True, True, ticks[-1].s_q16, False)]
        return Frames(
            servo_ocr=np.array([p.ocr for p in prev]).T,
            counts=np.array([(0, 0) if n.stopped else p.counts for p, n in zip(prev, now)]).T,
            forward=np.array([p.forward for p in prev]),
            kappa_q32=np.array([p.kappa_q32 for p in prev], dtype=np.int64),
            s_q16=np.array([n.s_q16 for n in now], dtype=np.int64),
            obstacle=np.array([n.obstacle for n in now]))
