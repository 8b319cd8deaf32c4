"""The pose estimate in the firmware (firmware/pose.c, built with [encoders]) in simavr: encoder
edges from the harness's control channel (`pin PXn 0|1`), the gyro's rate from `gyro Z`, the
`pose` telemetry line read with omnigen.link.protocol.parse_pose and compared with the twin
(omnigen.twin.odom) and the robot file's constants."""

from __future__ import annotations

import math
import os
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from conftest import REPO

from omnigen.gen import generate
from omnigen.link import protocol
from omnigen.model import robot as robot_mod
from omnigen.plan.compiled import compiled
from omnigen.run import harness
from omnigen.run import toolchain as build
from omnigen.twin import kin, odom

pytestmark = pytest.mark.simavr

SENSORS_ROBOT = REPO / "robots" / "zheng2013_sensors.toml"
PINS = {"left": ("PE5", "PC4"), "right": ("PE6", "PC5")}   # (A, B) in SENSORS_ROBOT
GRAY = [(0, 0), (1, 0), (1, 1), (0, 1)]                    # (A, B), forward: A leads B
TICK_HZ = 50
# Walks of the bit-exact test: a few in the suite, many with `make explore-odom`.
EXAMPLES = int(os.environ.get("ODOM_EXAMPLES", "12"))


@pytest.fixture(scope="module")
def fw(tmp_path_factory):
    out = tmp_path_factory.mktemp("fw_odom")
    robot = robot_mod.load(SENSORS_ROBOT)
    generate.write_generated(generate.generated_files(robot, SENSORS_ROBOT.name, None), out / "gen",
                             generate.inputs_record(robot, SENSORS_ROBOT.name))
    elf = build.compile_firmware(out / "gen", out)
    config = (out / "gen" / "config.h").read_text()
    consts = {k: int(re.search(rf"#define {k} (\d+)U", config).group(1))
              for k in ("ENC_MM_Q24_PER_COUNT", "ENC_BAM_PER_DCOUNT")}
    return elf, robot, consts


class Walker:
    """Both sides' quadrature positions, stepped through the control channel's `pin` command."""

    def __init__(self, c):
        self.c, self.pos = c, {"left": 0, "right": 0}

    def step(self, side: str, d: int) -> None:
        old = GRAY[self.pos[side] % 4]
        self.pos[side] += d
        new = GRAY[self.pos[side] % 4]
        a, b = PINS[side]
        pin, level = (a, new[0]) if new[0] != old[0] else (b, new[1])
        self.c.command(f"pin {pin} {level}")

    def walk(self, left: int, right: int, n: int, dt_s: float) -> None:
        """n steps of each side's direction (+1, -1 or 0), one every dt_s."""
        for _ in range(n):
            if left:
                self.step("left", left)
            if right:
                self.step("right", right)
            self.c.run_for(dt_s)


def counts(steps: int) -> int:
    """x2 decoding: a count per edge of A, every other quadrature step (tests/test_encoders.py)."""
    return -((-steps) // 2)


def poses(c) -> list[dict]:
    return [protocol.parse_pose(line) for line in c.lines() if line.startswith("pose ")]


def _start(fw, *args):
    elf, _, _ = fw
    c = harness.Control(elf, args=["--imu", "0x68", "--gyro-dps", "0", *args])
    c.uart(b"telemetry 100\n")
    c.run_for(0.1)
    return c


def test_straight_then_turning_on_the_encoders_alone(fw):
    """Before the gyro's bias is known the heading is the encoders': 300 steps forward on both
    sides go straight along x by the counts' mm; then the sides in opposite directions turn the
    heading by the difference's angle (the distance, their sum, stays)."""
    _, _, k = fw
    with _start(fw) as c:
        w = Walker(c)
        w.walk(1, 1, 300, 0.002)
        c.run_for(0.3)
        p1 = poses(c)[-1]
        w.walk(-1, 1, 120, 0.002)
        c.run_for(0.3)
        p2 = poses(c)[-1]
    gain = odom.gain_q24(k["ENC_MM_Q24_PER_COUNT"], 1 << 14, 1 << 14)
    n = counts(300)
    assert (p1["l"], p1["r"], p1["hs"]) == (n, n, "enc")
    assert abs(p1["x"] - 2 * n * gain / 2**24) <= 1 and p1["y"] == 0 and p1["th"] == 0
    assert abs(p1["x"] - 2 * n * 2 * math.pi * 30.0 / 1410 / 2) <= 1          # 150 counts a side, 20.05 mm
    left, right = counts(300) - counts(120), counts(420)
    assert (p2["l"], p2["r"]) == (left, right)
    th = odom.cdeg(odom.encoder_dth(left - n, right - n, k["ENC_BAM_PER_DCOUNT"]))
    assert p2["th"] == th and th > 0                                      # counter-clockwise
    assert abs(p2["x"] - p1["x"]) <= 1 and abs(p2["y"]) <= 1              # turned on the spot


def test_the_gyro_turns_the_heading_once_its_bias_is_known(fw):
    """After the boot bias, the heading is the gyro's (hs=gyro): 1 s at 30 °/s while driving is
    30° within a read, and exactly the twin's turn of the gyro heading the version line reports
    (n reads of one rate, a step each); the encoders' difference no longer turns it."""
    _, robot, _ = fw
    with _start(fw) as c:
        c.run_for(10.5)
        c.uart(b"drive inf 100\n")             # moving: not a stop, the rate is no bias
        c.run_for(0.05)
        c.command("gyro 30")
        c.run_for(1.0)
        c.command("gyro 0")
        c.run_for(0.1)
        c.uart(b"stop\n")
        w = Walker(c)
        w.walk(-1, 1, 40, 0.002)               # a difference the gyro does not see
        c.run_for(0.3)
        p = poses(c)[-1]
        c.uart(b"version\n")
        c.run_for(0.2)                         # behind the telemetry lines on the link
        version = [line for line in c.lines() if line.startswith("version ")][-1]
    assert p["hs"] == "gyro"
    assert abs(p["th"] - 3000) <= 30 / TICK_HZ * 100 + 2, p                 # one read of 30 °/s
    ready, bias, heading = map(int, re.search(r" imu=[^ ]*,([01]),(-?\d+),(-?\d+)$", version).groups())
    raw = math.floor(30 * robot.imu.lsb_per_deg_s + 0.5)
    assert (ready, bias) == (1, 0) and heading % (raw * 256) == 0
    reads = heading // (raw * 256)
    per_read = odom.gyro_dth(raw * 256, odom.gyro_bam_q16(robot.imu.fs_sel, TICK_HZ))
    assert p["th"] == odom.cdeg(reads * per_read % 2**32)


def test_a_crab_moves_the_pose_at_the_crab_angle(fw):
    """`crab 2000 0` sets the wheels parallel at 20°: the same forward steps then move the pose at
    20° off its heading, which stays."""
    _, _, k = fw
    with _start(fw) as c:
        c.uart(b"crab 2000 0\n")
        c.run_for(0.5)                         # the swing, and the lag of the pose's steering
        w = Walker(c)
        w.walk(1, 1, 400, 0.002)
        c.run_for(0.3)
        p = poses(c)[-1]
    n = counts(400)
    assert p["th"] == 0 and (p["l"], p["r"]) == (n, n)
    dist = math.hypot(p["x"], p["y"])
    assert abs(math.degrees(math.atan2(p["y"], p["x"])) - 20.0) < 0.5
    assert abs(dist - 2 * n * k["ENC_MM_Q24_PER_COUNT"] / 2**24 / 2) <= 1.5


def test_a_run_starts_the_pose_at_its_origin(fw):
    """`run` restarts the pose at (0, 0, 0), from idle and during a run; `pause` and `resume`
    keep it."""
    with _start(fw) as c:
        w = Walker(c)
        w.walk(1, 1, 100, 0.002)
        w.walk(1, 0, 30, 0.002)
        c.run_for(0.3)
        before = poses(c)[-1]
        c.uart(b"run\n")
        c.run_for(0.5)
        after = poses(c)[-1]
        w.walk(1, 1, 40, 0.002)
        c.uart(b"pause\n")
        c.run_for(0.2)
        w.walk(1, 1, 40, 0.002)
        c.uart(b"resume\n")
        c.run_for(0.3)
        resumed = poses(c)[-1]
        c.uart(b"run\n")
        c.run_for(0.3)
        again = poses(c)[-1]
    assert before["x"] > 5 and before["th"] != 0
    assert (after["x"], after["y"], after["th"]) == (0, 0, 0) and after["l"] == before["l"]
    # both walks (40 counts a side, 5.3 mm at the run's steering) through the pause
    assert resumed["l"] == after["l"] + 40 and abs(math.hypot(resumed["x"], resumed["y"]) - 80 * 0.0668) <= 1
    assert (again["x"], again["y"], again["th"]) == (0, 0, 0)


def test_the_pose_line_comes_at_the_telemetry_period_after_the_tlm_line(fw):
    with _start(fw) as c:
        c.run_for(1.0)
        c.uart(b"telemetry 0\n")
        c.run_for(0.3)
        lines = c.lines()
    tlm = [i for i, line in enumerate(lines) if line.startswith("tlm ")]
    pose = [i for i, line in enumerate(lines) if line.startswith("pose ")]
    assert 9 <= len(pose) <= 11 and abs(len(pose) - len(tlm)) <= 1
    assert all(tlm[j] < pose[j] for j in range(min(len(tlm), len(pose))))
    ticks = [protocol.parse_pose(lines[i])["t"] for i in pose]
    assert all(b - a == 5 for a, b in zip(ticks, ticks[1:]))              # 100 ms = 5 ticks
    assert all(len(line) < 96 for line in lines if line.startswith("pose "))


class CountingWalker(Walker):
    """A Walker that places its edges at exact cycles and keeps each side's count as x2 decoding
    takes it (a count on each edge of A, + forward)."""

    def __init__(self, c):
        super().__init__(c)
        self.count = {"left": 0, "right": 0}

    def step(self, side: str, d: int) -> None:
        old = GRAY[self.pos[side] % 4]
        super().step(side, d)
        if GRAY[self.pos[side] % 4][0] != old[0]:
            self.count[side] += d


per_tick = st.lists(st.tuples(st.integers(-5, 5), st.integers(-5, 5)), min_size=1, max_size=60)
steering = st.one_of(st.just(("arc", "inf")), st.tuples(st.just("arc"), st.sampled_from([-1, 1]).flatmap(
    lambda s: st.integers(400, 20000).map(lambda r: str(s * r)))), st.tuples(st.just("crab"), st.integers(-2400, 2400)))


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(steer=steering, ticks=per_tick)
@example(steer=("arc", "inf"), ticks=[(5, 5)] * 40 + [(-5, 5)] * 20)
@example(steer=("crab", -2400), ticks=[(5, 5), (0, 0), (-3, 2), (5, -5)] * 10)
@example(steer=("arc", "-400"), ticks=[(4, 5)] * 60)
def test_any_walk_at_any_steering_is_the_twins_pose_bit_for_bit(fw, steer, ticks):
    """Each tick's steps placed mid-frame, so each pose step takes one tick's counts: after any
    walk at any steering (an arc's side ratios from the kinematic tables' twin, a crab's angle),
    the firmware's pose line is the twin's pose, to the mm and the 0.01°."""
    _, robot, k = fw
    table = compiled(robot).table
    with harness.Control(fw[0], args=["--imu", "0x68", "--gyro-dps", "0", "--probe", "PD7"]) as c:
        c.uart(b"telemetry 100\n")
        c.run_for(0.1)
        kind, value = steer
        c.uart(f"{'drive' if kind == 'arc' else 'crab'} {value} 0\n?\n".encode())
        c.run_for(0.6)                          # the swing, and the pose's two ticks of lag
        status = protocol.parse_status([line for line in c.lines() if line.startswith("status")][-1])
        ticks_at = [t for t, pin, level in c.trace().probe if level == 1]   # each tick's start
        frame = c.freq_hz // TICK_HZ
        start = int(ticks_at[-1]) + frame
        w = CountingWalker(c)
        steps = []
        for i, (dl, dr) in enumerate(ticks):
            at = start + i * frame + frame // 3         # between two pose steps, before the next
            before = dict(w.count)
            for j in range(max(abs(dl), abs(dr))):
                for side, d in (("left", dl), ("right", dr)):
                    if j < abs(d):
                        # a sleeping MCU's run goes up to ~2,000 cycles past its target (simavr
                        # jumps to the next timer event): each edge from where the run stopped,
                        # so no two land on one cycle and each interrupt runs before the next
                        at = c.run_to(at)["cycle"] + 2500
                        w.step(side, 1 if d > 0 else -1)
            steps.append((w.count["left"] - before["left"], w.count["right"] - before["right"]))
        c.run_for(0.3)
        p = poses(c)[-1]
    # pose.c's twin, stepped as the firmware is: the steering staged from the start (straight),
    # then the command's (the drive's deadman ends it in mode idle), a tick's counts a step
    if kind == "arc":
        assert status["phi"] == 0
        state = (odom.STEER_ARC, status["k"])
    else:
        assert status["phi"] == value
        state = (odom.STEER_CRAB, value)

    def ratios(kappa_q32):
        _, ratio = kin.kin_lookup(table, np.array([kappa_q32]))
        return int(ratio[0, 0]), int(ratio[1, 0])
    twin = odom.PoseEstimator(k["ENC_MM_Q24_PER_COUNT"], k["ENC_BAM_PER_DCOUNT"], ratios,
                              odom.gyro_bam_q16(robot.imu.fs_sel, TICK_HZ))
    for _ in range(odom.LAG + 1):
        twin.update(*state, 0, 0, 0, 0)
    left = right = 0
    for dl, dr in steps:
        left, right = left + dl, right + dr
        twin.update(*state, 0, 0, left, right)
    assert (p["l"], p["r"], p["hs"]) == (w.count["left"], w.count["right"], twin.source) == (left, right, "enc")
    assert (p["x"], p["y"], p["th"]) == (twin.pose.x_mm, twin.pose.y_mm, twin.pose.th_cdeg), (p, steps)


def test_a_robot_with_encoders_and_no_gyro_keeps_the_encoders_heading(tmp_path):
    """[encoders] without [imu]: the pose builds on its own, its heading always the encoders'."""
    text = SENSORS_ROBOT.read_text()
    imu = re.search(r"^\[imu\]\n.*?(?=^\[)", text, re.M | re.S).group(0)
    path = tmp_path / "enc_only.toml"
    path.write_text(text.replace(imu, ""))
    robot = robot_mod.load(path)
    assert robot.imu is None and robot.encoders is not None
    generate.write_generated(generate.generated_files(robot, path.name, None), tmp_path / "gen",
                             generate.inputs_record(robot, path.name))
    elf = build.compile_firmware(tmp_path / "gen", tmp_path)
    config = (tmp_path / "gen" / "config.h").read_text()
    bam = int(re.search(r"#define ENC_BAM_PER_DCOUNT (\d+)U", config).group(1))
    assert "OMNIGEN_IMU" not in config
    with harness.Control(elf) as c:
        c.uart(b"telemetry 100\n")
        c.run_for(10.8)                        # past where a gyro's bias would be known
        w = Walker(c)
        w.walk(-1, 1, 60, 0.002)
        c.run_for(0.3)
        p = poses(c)[-1]
    assert (p["l"], p["r"], p["hs"]) == (-30, 30, "enc")
    assert p["th"] == odom.cdeg(odom.encoder_dth(-30, 30, bam)) > 0


def test_the_host_link_queues_pose_lines_apart_from_replies_and_telemetry(fw):
    """Over a pty (the harness's `--pty`), omnigen.link.session keeps the `pose` lines out of the
    replies and of the `tlm` queue: in `Link.poses`, each one parse_pose reads."""
    import subprocess
    from omnigen.link import session
    elf, _, _ = fw
    proc = subprocess.Popen([str(harness.harness_binary(REPO / "build")), "--elf", str(elf), *harness.part_args(elf),
                             "--pty", "--imu", "0x68", "--gyro-dps", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        port = proc.stdout.readline().strip()
        assert port.startswith("/dev/"), proc.stderr.read() if proc.poll() is not None else port
        with session.Link(port) as link:
            link.command("telemetry 40")
            tlm = [link.read_telemetry(2.0) for _ in range(6)]
            statuses = [link.status() for _ in range(3)]
            r = link.command("version")
            link.command("telemetry 0")
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert all(t is not None and t[1].startswith("tlm ") for t in tlm)
    assert all(s["mode"] == "idle" for s in statuses)
    assert [line for line in r.lines if not line.startswith("version ")] == []
    assert len(link.poses) >= 3
    assert all(protocol.parse_pose(line)["hs"] == "enc" for _, line in link.poses)
