"""Bit-exact Python twin of the firmware's run-mode control tick (firmware/control.c, motor.c).

Per 50 Hz tick it does what `control_tick` does in CONTROL_RUN: the obstacle hold (tracked every
tick, released after ir.clear_ms of continuous clear), the schedule tick (omnigen.sched.Sched,
bit-exact with core/sched.c: settle, ramp, lead, advance), the servo lookup (tables.lookup or
tables.crab_lookup, bit-exact with kin_lookup and kin_crab) and the motor duty with its limits
and error diffusion. `omnigen sim --model` drives the same physics with its output as `--firmware`
does with the pins of the compiled ELF; tests require both to agree frame by frame.

Frame convention (as the firmware): tick j runs at the start of frame j and stages the servo
OCRs and motor counts that frame j+1 carries; a tick that stops the motors does so at once,
in frame j — unless the run stopped by itself (a cusp's settle, the end): then frame j still
carries the last step tick j-1 staged, and the motors stop at frame j+1.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import sched, tables
from .board import config_context

IR_FRONT, IR_REAR = 0b0011, 0b1100      # FL|FR, RL|RR (firmware/ir.h)
STEER_ARC, STEER_CRAB = 0, 1           # control.h CONTROL_STEER_*


def fixmul(x: int, r: int) -> int:
    """floor(x · r / 2^16) for uint32 x, uint16 r (firmware/core/fixmul.h)."""
    return ((x & 0xFFFFFFFF) * r) >> 16


@dataclass(frozen=True)
class Frames:
    """Per frame j (0 = the frame of the first tick): what the pins carry."""
    servo_ocr: np.ndarray      # (4, F)
    counts: np.ndarray         # (2, F) motor duty counts of 256 (0 = disconnected)
    forward: np.ndarray        # (F,) direction pins high
    steer: np.ndarray          # (F,) STEER_ARC / STEER_CRAB the servo OCRs of the frame were looked up for
    value: np.ndarray          # (F,) ... and their value (kappa_q32, phi_cdeg)
    s_q8: np.ndarray           # (F,) schedule position at the frame's end
    obstacle: np.ndarray       # (F,) bool: held by an obstacle in that frame's tick

    @property
    def kappa_q32(self) -> np.ndarray:
        return np.where(self.steer == STEER_ARC, self.value, 0)


@dataclass
class _Tick:
    steer: int
    value: int
    ocr: tuple            # staged servo OCRs (the next frame)
    counts: tuple         # staged motor counts (the next frame); (0, 0) when stopped
    forward: bool
    stopped: bool         # the tick turned the motors off at once (this frame)
    s_q8: int
    obstacle: bool


class RunModel:
    """The firmware after `run`: the settle ticks (servos steer to the start, motors off), then
    the schedule; idle frames before `run` are not modelled (servos straight, motors off)."""

    def __init__(self, robot, table, image: bytes):
        cfg = config_context(robot, "model", table)
        self.table = table
        self.max_step = cfg["max_step_q16"]
        self.max_duty = cfg["max_wheel_duty_q16"]
        self.preshift = cfg["motor_duty_preshift"]
        self.mul = cfg["motor_duty_mul"]
        self.clear_ticks = cfg["ir_clear_ticks"]
        self.resume = cfg["on_clear"] == "resume"
        self.lead_q8 = cfg["lead_q8"]
        self.settle_ticks = cfg["settle_ticks"]
        self.image = image

    def _servo(self, steer: int, value: int):
        if steer == STEER_CRAB:
            ocr, ratio = tables.crab_lookup(self.table, [value])
        else:
            ocr, ratio = tables.lookup(self.table, [value])
        return tuple(int(v) for v in ocr[:, 0]), tuple(int(v) for v in ratio[:, 0])

    def _duty(self, step: int, ratio, dither):
        """motor_stage: the chassis step within its limit, each side's duty within the wheel
        limit, first-order error diffusion."""
        step = min(step, self.max_step)
        unit = fixmul(step << self.preshift, self.mul)
        counts = []
        for side in (0, 1):
            acc = min(fixmul(unit, ratio[side]), self.max_duty) + dither[side]
            counts.append(min(acc >> 16, 256))
            dither[side] = acc & 0xFFFF
        return tuple(counts)

    def ticks(self, ir_by_tick=None, max_ticks: int = 10**6) -> list[_Tick]:
        """Tick until the run halts (done or aborted), that tick included.

        ir_by_tick(j) -> active IR bits at tick j (bit 0 FL, 1 FR, 2 RL, 3 RR)."""
        ex = sched.Sched(self.image)
        ex.start(self.settle_ticks)
        obstacle, clear, hold_facing = False, 0, 0
        dither = [0, 0]
        steer, value, speed = STEER_ARC, 0, 0
        cmd_key, cmd = None, None
        out: list[_Tick] = []
        for j in range(max_ticks):
            ir = ir_by_tick(j) if ir_by_tick else 0
            halt, held, by_itself = False, False, False
            if obstacle:                    # obstacle_track
                clear = 0 if ir & hold_facing else clear + 1
            if ex.state == sched.END:
                halt, steer, value, speed, by_itself = True, STEER_ARC, 0, 0, True
            else:
                if ex.state == sched.DRIVE:  # obstacle_holds
                    facing = IR_REAR if ex.seg.flags & sched.FLAG_REVERSE else IR_FRONT
                    if ir & facing:
                        obstacle, hold_facing, clear, held = True, facing, 0, True
                    elif obstacle:
                        held = clear < self.clear_ticks
                        if not held:
                            obstacle = False
                            if not self.resume:
                                held = halt = True
                if held:
                    ex.hold()
                    speed = 0
                else:
                    _, o = ex.tick(self.lead_q8)
                    steer = STEER_CRAB if o.flags & sched.KIND_MASK == sched.KIND_CRAB else STEER_ARC
                    value = o.a
                    speed = -o.ds_q16 if o.flags & sched.FLAG_REVERSE else o.ds_q16
                    by_itself = o.ds_q16 == 0        # settling at a cusp
            if cmd_key != (steer, value):
                cmd, cmd_key = self._servo(steer, value), (steer, value)
            if speed == 0:
                counts, dither = (0, 0), [0, 0]
            else:
                counts = self._duty(abs(speed), cmd[1], dither)
            # a stop of the run's own (a cusp, the end) lets the frame carry the last step
            out.append(_Tick(steer, value, cmd[0], counts, speed >= 0, speed == 0 and not by_itself,
                             ex.position_q8(), held))
            if halt:
                break
        return out

    def frames(self, ir_by_tick=None) -> Frames:
        """Frames 0 .. J+1 for ticks 0 .. J: frame j carries tick j-1's staging (frame 0 the
        straight-ahead idle state), with the motors off where tick j stopped them."""
        ticks = self.ticks(ir_by_tick)
        straight = tuple(int(v) for v in tables.lookup(self.table, [0])[0][:, 0])
        prev = [_Tick(STEER_ARC, 0, straight, (0, 0), True, True, 0, False)] + ticks
        now = ticks + [_Tick(STEER_ARC, 0, ticks[-1].ocr, (0, 0), True, True, ticks[-1].s_q8, False)]
        return Frames(
            servo_ocr=np.array([p.ocr for p in prev]).T,
            counts=np.array([(0, 0) if n.stopped else p.counts for p, n in zip(prev, now)]).T,
            forward=np.array([p.forward for p in prev]),
            steer=np.array([p.steer for p in prev], dtype=np.int64),
            value=np.array([p.value for p in prev], dtype=np.int64),
            s_q8=np.array([n.s_q8 for n in now], dtype=np.int64),
            obstacle=np.array([n.obstacle for n in now]))
