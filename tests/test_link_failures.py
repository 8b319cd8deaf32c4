"""The host tools when the serial port fails under them (omnigen/link/session.py): a pseudo-terminal whose far
end vanishes mid-command (the simulated robot's harness killed, as a USB adapter pulled out) is one
`error:` line and exit 2 for every link command, never a traceback; `omnigen stop` writes its stop
byte before it waits for anything; `teleop` without a terminal is one error line."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import serial
from conftest import REPO, assert_one_error_line

from omnigen.run import harness, sim
from omnigen.plan import paths, schedule
from omnigen.link import protocol
from omnigen.model.robot import load

ROBOT_FILE = REPO / "robots" / "zheng2013.toml"
ROBOT = load(ROBOT_FILE)


@pytest.fixture(scope="module")
def elf():
    return sim.firmware_for(ROBOT, schedule.schedule_for(ROBOT, paths.line(150.0)), str(ROBOT_FILE))


class Robot:
    """The firmware behind a pty (the harness directly: it can be killed like a pulled adapter)."""

    def __init__(self, elf, trace=None):
        args = [str(harness.harness_binary()), "--elf", str(elf), "--pty", *harness.pin_args(ROBOT)]
        if trace:
            args += ["--trace", str(trace)]
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self.port = self.proc.stdout.readline().strip()

    def vanish(self):
        self.proc.send_signal(signal.SIGKILL)           # the master end closes with the process
        self.proc.wait(timeout=10)

    def close(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=10)
        self.proc.stdout.close()


def omnigen_bg(*args):
    return subprocess.Popen([sys.executable, "-m", "omnigen.cli", *map(str, args)], cwd=REPO,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)})


def wait_for_input(trace, marker: str, timeout_s: float = 60.0) -> None:
    """Until the robot has received `marker` (the harness flushes its trace every 0.2 s; a line
    being written may be incomplete, so only whole lines are read)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        text = trace.read_text(encoding="latin-1") if trace.exists() else ""
        for line in text.split("\n")[:-1]:
            if '"ev":"uart_rx"' in line and marker in json.loads(line)["text"]:
                return
        time.sleep(0.1)
    raise AssertionError(f"the robot never received {marker!r}")


@pytest.mark.simavr
@pytest.mark.parametrize("argv, marker", [
    (("drive", "--radius-mm", "inf", "--speed-mm-s", "50", "--duration-s", "20"), "drive inf 50"),
    (("monitor", "--duration-s", "20", "--no-stop"), "telemetry"),
])
def test_port_vanishing_mid_command_is_one_error_line(elf, tmp_path, argv, marker):
    trace = tmp_path / "t.jsonl"
    robot = Robot(elf, trace)
    try:
        proc = omnigen_bg(argv[0], "--port", robot.port, *argv[1:])
        wait_for_input(trace, marker)                    # connected and driving / monitoring
        time.sleep(0.5)
        assert proc.poll() is None, proc.communicate()
        robot.vanish()
        out, err = proc.communicate(timeout=30)
    finally:
        robot.close()
    done = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    assert_one_error_line(done, "the port went away")


@pytest.mark.simavr
def test_termios_error_of_a_vanished_pty_is_a_link_error(elf):
    """pyserial's flush() is tcdrain(): on a pty whose master is gone it raises termios.error,
    which is no OSError: the link turns it into its one error too."""
    from omnigen.link import session as link
    robot = Robot(elf)
    try:
        ln = link.Link(robot.port)
        robot.vanish()
        with pytest.raises(link.LinkError, match="went away"):
            for _ in range(5):
                ln.command("?")
        ln.close()
    finally:
        robot.close()


@pytest.mark.simavr
def test_stop_writes_the_stop_byte_before_anything_else(elf, tmp_path):
    trace = tmp_path / "t.jsonl"
    robot = Robot(elf, trace)
    try:
        with serial.Serial(robot.port, ROBOT.mcu.baud, timeout=2) as port:
            time.sleep(0.3)
            port.write(b"drive inf 100\n")
            assert port.readline().rstrip() == b"ok"
        proc = omnigen_bg("stop", "--port", robot.port)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        assert out.strip() == "stopped"
    finally:
        robot.close()
    tr = harness.parse_trace(trace.read_text())
    rx = b"".join(data for _, data in tr.uart_rx)
    assert rx.startswith(b"drive inf 100\n" + bytes([protocol.STOP_BYTE, protocol.CANCEL_BYTE]) + b"sync ")


def test_teleop_without_a_terminal_is_one_error_line():
    proc = subprocess.run([sys.executable, "-m", "omnigen.cli", "teleop", "--port", "/dev/null"], cwd=REPO,
                          stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert_one_error_line(proc, "needs a terminal")


def test_calibrate_motors_help_states_the_wall_clock_limit():
    proc = subprocess.run([sys.executable, "-m", "omnigen.cli", "calibrate", "motors", "--help"], cwd=REPO,
                          capture_output=True, text=True, timeout=60, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert "--max-run-s" in proc.stdout and "wall-clock limit" in " ".join(proc.stdout.split())
    proc = subprocess.run([sys.executable, "-m", "omnigen.cli", "drive", "--help"], cwd=REPO,
                          capture_output=True, text=True, timeout=60, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert "wall-clock limit" in " ".join(proc.stdout.split())


@pytest.mark.simavr
def test_upload_of_a_schedule_for_a_faster_robot_is_foreign_first(elf, tmp_path):
    """The image of a robot with other parameters (faster: its segments are beyond this firmware's
    limits too) is refused as foreign, the check docs/protocol.md puts first, before any byte of
    it is sent; the robot's upload state stays idle."""
    fast = tmp_path / "fast.toml"
    fast.write_text(ROBOT_FILE.read_text().replace("max_speed_mm_s = 120.0", "max_speed_mm_s = 180.0"))
    out = tmp_path / "sched"
    made = subprocess.run([sys.executable, "-m", "omnigen.cli", "schedule", "--robot", fast, "--line", "300",
                           "--out", out], cwd=REPO, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert made.returncode == 0, made.stderr
    robot = Robot(elf)
    try:
        proc = subprocess.run([sys.executable, "-m", "omnigen.cli", "upload", "--port", robot.port,
                               out / "schedule.bin"], cwd=REPO, capture_output=True, text=True, timeout=120,
                              env={**os.environ, "PYTHONPATH": str(REPO)})
        assert_one_error_line(proc, "planned for robot", "plan it with that robot's file")
        from omnigen.link import session as link
        with link.Link(robot.port) as ln:
            st = ln.status()
        assert st["up"] == "idle" and st["upn"] == 0
    finally:
        robot.close()


# ---- an error on a link that still works: the motors stopped -------------------------------------------
TIMEOUT_ID = next(i for i, s in enumerate(__import__("omnigen.twin.settings", fromlist=["SCHEMA"]).SCHEMA)
                  if s.key == "drive.drive_timeout_ms")


@pytest.fixture(scope="module")
def long_run_image():
    return schedule.schedule_for(ROBOT, paths.line(3000.0)).image


@pytest.mark.simavr
@pytest.mark.parametrize("moving, argv, fragments", [
    # drive refused (radius, speed, crab angle), with and without --duration-s
    ("drive", ("drive", "--radius-mm", "100", "--speed-mm-s", "80"), ("drive 100 80", "error 20")),
    ("drive", ("drive", "--radius-mm", "inf", "--speed-mm-s", "9000", "--duration-s", "5"), ("error 21",)),
    ("drive", ("drive", "--crab-deg", "85", "--speed-mm-s", "50"), ("crab 8500 50",)),
    # a setting refused while a run lasts (error 33)
    ("run", ("config", "--robot", ROBOT_FILE, "drive.max_speed_mm_s=50"), ("run is in progress",)),
    # an upload refused: the image planned for another robot (checked before any chunk is sent)
    ("drive", ("upload", "UPLOAD"), ("planned for robot",)),
], ids=["drive-radius", "drive-speed-duration", "drive-crab", "config-during-run", "upload-foreign"])
def test_an_error_on_a_working_link_leaves_the_motors_stopped(elf, tmp_path, long_run_image, moving, argv,
                                                              fragments):
    """Whatever the tool and whatever it was refused, the robot is left stopped (the stop byte and a
    `stop` line on the way out of the error) when the port still works, not driving on until its
    deadman: here a drive with a 30 s deadman, or a 3 m run."""
    from conftest import run_omnigen

    from omnigen.link import session as link
    if argv[-1] == "UPLOAD":
        fast = tmp_path / "fast.toml"
        fast.write_text(ROBOT_FILE.read_text().replace("max_speed_mm_s = 120.0", "max_speed_mm_s = 180.0"))
        made = run_omnigen("schedule", "--robot", fast, "--line", "300", "--out", tmp_path / "sched")
        assert made.returncode == 0, made.stderr
        argv = (*argv[:-1], tmp_path / "sched" / "schedule.bin")
    robot = Robot(elf)
    try:
        with link.Link(robot.port) as ln:
            if moving == "drive":
                ln.command(f"set {TIMEOUT_ID} 30000")
                ln.command("drive inf 60")
            else:
                ln.upload(long_run_image)
                ln.command("run")
            time.sleep(0.5)
            st = ln.status()
        assert st["mode"] == moving and st["v"] > 0, st
        proc = run_omnigen(argv[0], "--port", robot.port, *argv[1:])
        assert_one_error_line(proc, *fragments)
        with link.Link(robot.port) as ln:
            st = ln.status()
        assert st["mode"] == "idle" and st["v"] == 0, st
    finally:
        robot.close()
