"""Twin of firmware/control.c in run mode: what `control_tick` does after `run`, bit-exact.

Per 50 Hz tick, as the C: `obstacle_track` (the sensors that held, counted clear every tick),
`tick_run` (the obstacle hold of the way the robot goes, `obstacle_holds`; then the schedule's
tick, omnigen.twin.sched.Sched, twin of core/sched.c), the servo lookup when (steer, value) changed
(omnigen.twin.kin: kin_lookup, kin_crab) and the motors (omnigen.twin.motor: motor_stage, or motor_off at
once when the speed is 0). `omnigen sim --model` drives the same physics with its frames as
`--firmware` does with the pins of the compiled ELF; tests require both to agree frame by frame.

Frame convention (as the firmware): tick j runs at the start of frame j and stages the servo
OCRs and motor counts frame j+1 carries; a tick that stops the motors does so at once, in
frame j — unless the run stopped by itself (a cusp's settle, the end): then frame j still
carries the last step tick j-1 staged, and the motors stop at frame j+1 (motor_off_at_frame).
Idle frames before `run` are not modelled (servos straight, motors off).

The servos' swing (firmware/core/swing.h, `swing_ticks` here): every change of the staged servo
target needs the time its swing takes, counted down every tick whatever the mode; a live drive
keeps its motors off while it lasts, a run settles by its own schedule. The twin keeps the same
count (`Control.swing_left`), so a run's frames are as before.

The heading hold (a firmware with a gyro, core/heading.h; `Control(..., heading=True)`): each
tick adds the correction set after the last one to its planned curvature or crab angle, and
`heading_after(measured)`, control_heading's twin, takes the gyro's heading after the tick
(omnigen.twin.gyro's units) and sets the next tick's corrections (omnigen.twin.heading).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import heading as heading_mod
from . import speed as speed_mod
from . import track as track_mod
from . import kin, odom, sched
from . import settings as settings_mod
from ..plan.compiled import compiled
from ..model.chassis import MODULES
from .motor import MOTOR_LEFT, MOTOR_RIGHT, Motor
from ..target import TICK_HZ

IR_FRONT, IR_REAR = 0b0011, 0b1100      # FL|FR, RL|RR (firmware/ir.h)
CONTROL_STEER_ARC, CONTROL_STEER_CRAB = 0, 1
CONTROL_RUN, CONTROL_DONE, CONTROL_ABORT = "run", "done", "abort"


@dataclass(frozen=True)
class Frames:
    """Per frame j (0 = the frame of the first tick): what the pins carry."""
    servo_ocr: np.ndarray      # (4, F)
    counts: np.ndarray         # (2, F) motor duty counts of 256 (0 = disconnected)
    forward: np.ndarray        # (F,) direction pins high
    steer: np.ndarray          # (F,) CONTROL_STEER_* the servo OCRs of the frame were looked up for
    value: np.ndarray          # (F,) ... and their value (kappa_q32, phi_cdeg)
    s_q8: np.ndarray           # (F,) schedule position at the frame's end
    obstacle: np.ndarray       # (F,) bool: held by an obstacle in that frame's tick

    @property
    def kappa_q32(self) -> np.ndarray:
        return np.where(self.steer == CONTROL_STEER_ARC, self.value, 0)


@dataclass(frozen=True)
class Tick:
    """What one control_tick staged."""
    steer: int
    value: int
    ocr: tuple            # servo OCRs for the next frame
    counts: tuple         # motor counts for the next frame; (0, 0) when stopped
    forward: bool
    stopped: bool         # motor_off in this tick: this frame carries no step
    s_q8: int
    obstacle: bool


def swing_ticks(cfg, steer_from: int, value_from: int, steer_to: int, value_to: int) -> int:
    """core/swing.c: ticks the motors stay off after the servo target changes (cfg: the
    FirmwareConfig's settle_ticks and swing_*). A switch of steering kind: the whole range; a crab
    change beyond one tick's slew: dead time + change / slew, rounded up, at most the whole
    range; anything else (arc to arc, a small crab change): none."""
    if steer_from != steer_to:
        return cfg.settle_ticks
    if steer_to != CONTROL_STEER_CRAB:
        return 0
    d = abs(value_to - value_from)
    if d <= cfg.swing_free_cdeg:
        return 0
    if d > 0x7FFF:
        return cfg.settle_ticks
    return min(cfg.settle_ticks, (cfg.swing_dead_q16 + d * cfg.swing_q16_per_cdeg + 0xFFFF) >> 16)


class Control:
    """control.c's run-mode state: `control_run()`, then `control_tick(ir)` per tick."""

    def __init__(self, rb, image: bytes, values: list[int] | None = None, heading: bool = False,
                 track: bool = True, speed: bool = False):
        """`rb`: the compiled robot (omnigen.plan.compiled; a Robot is compiled); `values`: the
        settings in force, by id (firmware units); default: the robot file's. `heading`: the
        firmware has a gyro and holds its heading (call heading_after after every tick); with
        encoders too it has the cross-track term, unless `track` is False (a measurement of the
        heading hold alone: the firmware has no such switch). `speed`: the firmware has encoders
        and its wheel-speed loop (call speed_after after every tick; off by the setting
        encoders.speed_loop as the firmware's)."""
        rb = compiled(rb)
        cfg = rb.config
        self.table = rb.table
        self.robot = rb.robot
        self.image = image
        self.motor = Motor.from_config(cfg)
        self.speed_params = None
        if speed and rb.robot.encoders is not None:
            self.speed_params = speed_mod.params(odom.mm_q24_per_count(rb.robot.geometry.wheel_radius_mm,
                                                                       rb.robot.encoders.counts_per_rev))
            self.speed = speed_mod.Speed()
            self.motor.trim_q14 = [speed_mod.TRIM_ONE_Q14] * 2
        self.lead_q8 = cfg.lead_q8
        self.settle_ticks = cfg.settle_ticks
        self.cfg = cfg
        # the swing after a reset (control_init): servos anywhere, the whole range
        self.swing_steer, self.swing_value, self.swing_left = CONTROL_STEER_ARC, 0, cfg.settle_ticks
        self.heading_params = cfg.heading if heading else None
        self.heading = heading_mod.Heading()
        # the cross-track estimate: a firmware with the gyro and the encoders (core/track.h)
        self.track_params = cfg.track if heading and track else None
        self.track = track_mod.Track()
        self.corr_arc = self.corr_crab = self.corr_used = 0
        self.loop_enabled, self.loop_closed = True, False
        self.settings_apply(values or [s.default for s in settings_mod.specs(rb.robot)])

    def settings_apply(self, values: list[int]) -> None:
        """The firmware's apply table (settings_table.c) for every setting the run uses: the servo calibration, the motor
        gains, the obstacle hold (the directions and the live drive's limits do not change a run's
        frames; the battery's scale has no twin: --model runs without one)."""
        ids = {s.key: i for i, s in enumerate(settings_mod.SCHEMA)}
        self.modules = kin.kin_modules(self.table, {m: values[ids[f"modules.{m}.trim_us"]] for m in MODULES},
                                       {m: bool(values[ids[f"modules.{m}.reversed"]]) for m in MODULES})
        self.motor.motor_set_gain(MOTOR_LEFT, values[ids["motor.left_gain"]])
        self.motor.motor_set_gain(MOTOR_RIGHT, values[ids["motor.right_gain"]])
        clear_ms = values[ids["ir.clear_ms"]]
        tick_ms = 1000 // TICK_HZ              # control.c control_set_obstacle: whole ticks, rounded up
        self.ir_clear_ticks = max(1, (clear_ms + tick_ms - 1) // tick_ms)
        self.on_clear_resume = bool(values[ids["ir.on_clear"]])
        # imu.closed_loop: only in a firmware with a gyro (a robot without [imu] has no such id)
        loop = ids["imu.closed_loop"]
        self.loop_enabled = bool(values[loop]) if loop < len(values) else True
        # encoders.speed_loop (speed_set_enabled): off puts the trims back to 1
        self.speed_enabled = True
        if self.speed_params is not None:
            spec = {s.setting.key: s.id for s in settings_mod.specs(self.robot)}
            self.speed_enabled = bool(values[spec["encoders.speed_loop"]])
            self.speed.restart()
            if not self.speed_enabled:
                self.motor.trim_q14 = [speed_mod.TRIM_ONE_Q14] * 2
                self.motor.refactor()

    def control_run(self) -> None:
        self.sched = sched.Sched(self.image)
        self.sched.start(self.settle_ticks)
        self.motor.motor_off()
        self.mode = CONTROL_RUN
        self.steer, self.steer_value, self.speed_q16, self.s_q8 = CONTROL_STEER_ARC, 0, 0, 0
        self.ir, self.obstacle, self.hold_facing, self.clear_ticks = 0, False, 0, 0
        self.cmd_key, self.cmd = None, None

    def halt(self, mode: str) -> None:
        self.mode, self.speed_q16 = mode, 0
        self.motor.motor_off()

    def obstacle_track(self) -> None:
        if self.obstacle:
            self.clear_ticks = 0 if self.ir & self.hold_facing else self.clear_ticks + 1

    def obstacle_holds(self, facing: int) -> bool:
        if self.ir & facing:
            self.obstacle, self.hold_facing, self.clear_ticks = True, facing, 0
            return True
        if not self.obstacle:
            return False
        if self.clear_ticks < self.ir_clear_ticks:
            return True
        self.obstacle = False
        if not self.on_clear_resume:
            self.halt(CONTROL_ABORT)
            return True
        return False

    def tick_run(self) -> bool:
        """Returns whether the motors are held by an obstacle in this tick; sets run_stopped when
        the run stopped by itself (its end, a cusp's settle)."""
        ex = self.sched
        if ex.state == sched.END:
            self.mode, self.speed_q16 = CONTROL_DONE, 0
            self.run_stopped = True
            self.steer, self.steer_value = CONTROL_STEER_ARC, 0
            self.corr_used = 0
            return False
        if ex.state == sched.DRIVE and self.obstacle_holds(
                IR_REAR if ex.seg.flags & sched.FLAG_REVERSE else IR_FRONT):
            ex.hold()
            self.speed_q16 = 0
            return True
        _, out = ex.tick(self.lead_q8)
        self.steer = CONTROL_STEER_CRAB if out.flags & sched.KIND_MASK == sched.KIND_CRAB else CONTROL_STEER_ARC
        self.steer_value = out.a
        self.correct()
        self.speed_q16 = -out.ds_q16 if out.flags & sched.FLAG_REVERSE else out.ds_q16
        self.s_q8 = ex.position_q8()
        self.run_stopped = out.ds_q16 == 0           # settling at a cusp
        return False

    def correct(self) -> None:
        """control.c correct(): the planned value just set, plus the correction for its kind."""
        if self.heading_params is not None:
            self.corr_used = self.corr_crab if self.steer == CONTROL_STEER_CRAB else self.corr_arc
            self.steer_value += self.corr_used

    def heading_after(self, measured: int, gyro_ok: bool = True, ds_q16: int = 0) -> None:
        """control_heading() after a tick: `measured` the gyro's heading (LSB·tick/256, any int:
        taken mod 2^32); gyro_ok False for no bias yet or a fault (open loop); `ds_q16` the
        encoders' distance of the pose estimate's last step (pose_ds_q16, mm·2^16; a firmware
        with encoders: omnigen.twin.odom.PoseEstimator.ds_q16 before this tick's update)."""
        if self.heading_params is None:
            return
        moving = self.mode in (CONTROL_RUN, CONTROL_ABORT)       # (no live drive, no pause here)
        if not (self.loop_enabled and gyro_ok and moving):
            self.heading.reset(measured)
            self.track.reset()
            if self.mode in (CONTROL_RUN, CONTROL_ABORT):          # (no pause here)
                self.heading.anchored = 0          # restarted mid-run: the start is not known
            self.loop_closed = False
        else:
            planned = self.steer_value - self.corr_used
            g = self.sched.seg
            has_plan = (self.steer == CONTROL_STEER_CRAB
                        and g.flags & (sched.KIND_MASK | sched.FLAG_HEADING) == sched.KIND_CRAB | sched.FLAG_HEADING
                        and g.a == planned)
            tp = self.track_params
            self.heading.step(self.heading_params, measured, self.steer, planned, self.speed_q16,
                              int(has_plan), g.b if has_plan else 0, self.track.approach(tp) if tp else 0)
            if tp is not None:
                self.track.step(tp, int(self.steer == CONTROL_STEER_CRAB),
                                heading_mod._s32(measured - self.heading.ref), ds_q16)
            self.loop_closed = True
        self.corr_arc, self.corr_crab = self.heading.dkappa_q32, self.heading.dphi_cdeg

    def speed_after(self, dl: int, dr: int) -> None:
        """speed_update() after a tick (pose_update's): the counts of the frame two ticks older
        than the step the tick staged (omnigen.twin.speed)."""
        if self.speed_params is None:
            return
        driving = self.speed_enabled and self.mode == CONTROL_RUN        # (no live drive here)
        ratio = self.cmd[1] if self.cmd is not None else (1 << 14, 1 << 14)
        if self.speed.step(self.speed_params, self.motor.trim_q14, driving, self.speed_q16, ratio, dl, dr):
            self.motor.refactor()

    def swing_tick(self) -> None:
        """control_tick's swing rule: the larger of what is left and what the new target needs
        (arc to arc needs none and is not looked at), then one tick less (a live drive's motors
        held meanwhile: no live drive in the twin)."""
        if self.steer != self.swing_steer or (self.steer == CONTROL_STEER_CRAB and self.steer_value != self.swing_value):
            need = swing_ticks(self.cfg, self.swing_steer, self.swing_value, self.steer, self.steer_value)
            self.swing_left = max(self.swing_left, need)
            self.swing_steer, self.swing_value = self.steer, self.steer_value
        if self.swing_left:
            self.swing_left -= 1

    def control_tick(self, ir: int = 0) -> Tick:
        self.ir = ir
        self.obstacle_track()
        self.run_stopped = False
        held = self.tick_run() if self.mode == CONTROL_RUN else False
        self.swing_tick()
        if self.cmd_key != (self.steer, self.steer_value):
            lookup = kin.kin_crab if self.steer == CONTROL_STEER_CRAB else kin.kin_lookup
            ocr, ratio = lookup(self.table, [self.steer_value], self.modules)
            self.cmd = (tuple(int(v) for v in ocr[:, 0]), tuple(int(v) for v in ratio[:, 0]))
            self.cmd_key = (self.steer, self.steer_value)
        if self.speed_q16 == 0:
            self.motor.motor_off()
            counts = (0, 0)
        else:
            counts = self.motor.motor_stage(abs(self.speed_q16), self.cmd[1])
        # a stop of the run's own (a cusp, the end) lets this frame carry the last step
        return Tick(self.steer, self.steer_value, self.cmd[0], counts, self.speed_q16 >= 0,
                    self.speed_q16 == 0 and not self.run_stopped, self.s_q8, held)


def run_ticks(rb, image: bytes, ir_by_tick=None, max_ticks: int = 10**6,
              values: list[int] | None = None, heading_by_tick=None) -> list[Tick]:
    """`run`, then ticks until the run halts (done or aborted), that tick included.
    ir_by_tick(j) -> the active IR bits at tick j (bit 0 FL, 1 FR, 2 RL, 3 RR); `values`: the
    settings in force (default: the robot file's); heading_by_tick(j) -> the gyro's heading
    after tick j (a firmware with a gyro: the heading hold runs; None: no gyro); j = -1: after
    the idle tick before the run's first, which starts the reference there."""
    c = Control(rb, image, values, heading=heading_by_tick is not None)
    if heading_by_tick is not None:
        c.mode = CONTROL_DONE                  # idle before `run`: open loop, the reference follows
        c.heading_after(heading_by_tick(-1))
    c.control_run()
    out = []
    for j in range(max_ticks):
        out.append(c.control_tick(ir_by_tick(j) if ir_by_tick else 0))
        if heading_by_tick is not None:
            c.heading_after(heading_by_tick(j))
        if c.mode != CONTROL_RUN:
            break
    return out


def run_frames(rb, image: bytes, ir_by_tick=None, values: list[int] | None = None,
               heading_by_tick=None) -> Frames:
    """Frames 0 .. J+1 for ticks 0 .. J: frame j carries tick j-1's staging (frame 0 the
    straight-ahead idle state), with the motors off where tick j stopped them."""
    rb = compiled(rb)
    c = Control(rb, image, values)
    ticks = run_ticks(rb, image, ir_by_tick, values=values, heading_by_tick=heading_by_tick)
    straight = tuple(int(v) for v in kin.kin_lookup(rb.table, [0], c.modules)[0][:, 0])
    prev = [Tick(CONTROL_STEER_ARC, 0, straight, (0, 0), True, True, 0, False)] + ticks
    now = ticks + [Tick(CONTROL_STEER_ARC, 0, ticks[-1].ocr, (0, 0), True, True, ticks[-1].s_q8, False)]
    return Frames(
        servo_ocr=np.array([p.ocr for p in prev]).T,
        counts=np.array([(0, 0) if n.stopped else p.counts for p, n in zip(prev, now)]).T,
        forward=np.array([p.forward for p in prev]),
        steer=np.array([p.steer for p in prev], dtype=np.int64),
        value=np.array([p.value for p in prev], dtype=np.int64),
        s_q8=np.array([n.s_q8 for n in now], dtype=np.int64),
        obstacle=np.array([n.obstacle for n in now]))
