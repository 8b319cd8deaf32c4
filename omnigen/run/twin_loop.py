"""The heading hold closed through the disturbed forward model, with the control twin in place of
the firmware: the twin of the control tick with its heading hold (omnigen.twin.control,
bit-exact with a gyro build's control.c: tests/test_heading_sim.py compares their frames) steps
omnigen.model.physics one frame at a time, and the physics' gyro reading, rounded to the part's
LSB, feeds the twin of the firmware's gyro estimate (omnigen.twin.gyro) with the firmware's
timing: one read a tick, frame j's read in the heading after tick j + 2 (docs/control.md).

The frames it returns are what the pins carried, so any of omnigen.run.sim's measures can drive
them again through the same (seeded, deterministic) physics and get the same path.

The gyro's bias is estimated first, over the firmware's 512 reads at rest, on the true robot
without its floor's yaw: the physics turns a robot at rest by that yaw too, while a floor's yaw
comes from driving on it (a bias learned with it in would cancel it)."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..model import drive_model, physics, true_robot
from ..model.chassis import MODULES
from ..plan.compiled import compiled
from ..target import FRAME_S
from ..twin import control, gyro, kin, odom

REST_FRAMES = gyro.BIAS_SAMPLES + 4      # the bring-up's ticks, then the bias's reads
GYRO_FULL = 32767


@dataclass(frozen=True)
class Loop:
    """A closed-loop run: per frame from the run's first tick (frame 0, servos straight)."""
    t_s: np.ndarray            # (F,) frame start from frame 0
    servo_ocr: np.ndarray      # (4, F)
    counts: np.ndarray         # (2, F)
    forward: np.ndarray        # (4, F) direction pins high
    kappa_q32: np.ndarray      # (F,) the curvature the frame's servos were looked up for (0: crab)
    closed: np.ndarray         # (F,) the loop was closed after that frame's tick
    poses: list                # physics.Pose at each frame's end


def raw_of(rate_deg_s: float, lsb_per_deg_s: float) -> int:
    """The part's register: the rate in LSB, rounded half away from zero, saturated."""
    v = math.copysign(math.floor(abs(rate_deg_s) * lsb_per_deg_s + 0.5), rate_deg_s)
    return int(max(-GYRO_FULL - 1, min(GYRO_FULL, v)))


def run(robot, image: bytes, true=true_robot.IDEAL, servo_model=None, heading: bool = True,
        tail_frames: int = 0, track: bool = True, speed: bool = True) -> Loop:
    """`run` of the schedule image on the true robot, closed loop (heading) or open; then
    `tail_frames` idle frames (servos held, motors off), as the firmware's after a run's end.
    A robot with encoders closes the cross-track term too (the encoders' distance through the
    pose estimate's twin), unless `track` is False: the heading hold alone, for comparison; and
    its wheel-speed loop on the same counts (as the robot file's encoders.speed_loop says), unless
    `speed` is False."""
    rb = compiled(robot)
    robot = rb.robot
    cfg = rb.config
    servo_model = drive_model.ServoModel.from_robot(robot) if servo_model is None else servo_model
    lsb, sign = cfg.heading_lsb_per_deg_s, (robot.imu.yaw_sign if robot.imu else 1)
    c = control.Control(rb, image, heading=heading, track=track, speed=speed)
    inverted = np.array([robot.modules[m].motor_reversed for m in MODULES])
    straight = tuple(int(v) for v in kin.kin_lookup(rb.table, [0], c.modules)[0][:, 0])
    still = replace(true, disturbance=replace(true.disturbance, yaw_deg_s=0.0))
    rest = physics.Physics(robot, still, servo_model)
    est = gyro.GyroEst()
    for _ in range(REST_FRAMES):
        est.step(raw_of(rest.step(straight, (0, 0), ~inverted).gyro_deg_s, lsb), sign)
    if robot.encoders is not None and true.disturbance.encoder_counts_per_rev is None:
        # the encoders count as the robot file states (cosim does the same): the physics' counts
        true = replace(true, disturbance=replace(true.disturbance, encoder_counts_per_rev=robot.encoders.counts_per_rev))
    phys = physics.Physics(robot, true, servo_model)
    c.mode = control.CONTROL_DONE              # idle before `run`: the reference follows the gyro
    c.heading_after(est.heading, est.ready)
    pe = _pose_estimator(rb, c) if c.track_params is not None else None
    if pe is not None:                         # the idle ticks before `run`: straight, at rest
        for _ in range(odom.LAG + 1):
            pe.update(control.CONTROL_STEER_ARC, 0, 0, 0, 0, 0)
    c.control_run()
    ocr, counts, fwd, value, steer = straight, (0, 0), True, 0, control.CONTROL_STEER_ARC
    out_ocr, out_counts, out_fwd, out_kappa, out_closed, poses, raws = [], [], [], [], [], [], []

    def frame(f_ocr, f_counts, f_fwd, f_kappa, closed):
        pins = np.full(4, f_fwd) != inverted
        pose = phys.step(f_ocr, f_counts, pins)
        out_ocr.append(f_ocr)
        out_counts.append(f_counts)
        out_fwd.append(pins)
        out_kappa.append(f_kappa)
        out_closed.append(closed)
        poses.append(pose)
        raws.append(raw_of(pose.gyro_deg_s, lsb))
        if len(raws) >= 3:                     # frame j's read is in the heading after tick j + 2
            est.step(raws[-3], sign)

    counted = (0, 0)                           # the counts the last pose_update took
    while c.mode == control.CONTROL_RUN:
        t = c.control_tick()
        frame(ocr, (0, 0) if t.stopped else counts, fwd, value if steer == control.CONTROL_STEER_ARC else 0, False)
        c.heading_after(est.heading, est.ready, pe.ds_q16 if pe is not None else 0)
        # pose_update after the tick: the counts of frame k - 1
        left, right = _sides(poses[-2]) if len(poses) >= 2 and robot.encoders is not None else (0, 0)
        if pe is not None:
            pe.update(c.steer, c.steer_value, _POSE_MODE.get(c.mode, 0), c.s_q8, left, right)
        c.speed_after(left - counted[0], right - counted[1])
        counted = (left, right)
        out_closed[-1] = c.loop_closed
        ocr, counts, fwd, value, steer = t.ocr, t.counts, t.forward, t.value, t.steer
    for _ in range(tail_frames + 1):           # the last tick's staging, then the idle frames
        frame(ocr, (0, 0), fwd, value if steer == control.CONTROL_STEER_ARC else 0, False)
        counts = (0, 0)
    n = len(out_ocr)
    return Loop(np.arange(n) * FRAME_S, np.array(out_ocr).T, np.array(out_counts).T, np.array(out_fwd).T,
                np.array(out_kappa, dtype=np.int64), np.array(out_closed), poses)


# control.h's modes as pose.c compares them (a run, and the modes that resume one)
_POSE_MODE = {control.CONTROL_RUN: odom.MODE_RUN, control.CONTROL_ABORT: odom.MODE_ABORT}
_SIDE_WHEELS = (0, 1)                   # each side's encoder turns with its front wheel (FL, FR)


def _sides(pose) -> tuple[int, int]:
    return tuple(int(pose.encoder_counts[w]) for w in _SIDE_WHEELS)


def _pose_estimator(rb, c: control.Control) -> odom.PoseEstimator:
    """pose.c's twin for the distance the cross-track estimate takes (pose_ds_q16): the encoders'
    counts through the steering's side ratios. Its heading is not used here (no encoder track)."""
    robot = rb.robot

    def ratios(kappa_q32):
        _, ratio = kin.kin_lookup(rb.table, [kappa_q32], c.modules)
        return int(ratio[0, 0]), int(ratio[1, 0])
    return odom.PoseEstimator(odom.mm_q24_per_count(robot.geometry.wheel_radius_mm, robot.encoders.counts_per_rev),
                              0, ratios)
