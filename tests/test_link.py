"""The host link (omnigen/link/session.py, omnigen/commands/link.py) against the compiled firmware in
simavr through a pseudo-terminal with pyserial — the code path of a real port — and the EEPROM
schedule slots (firmware/store.c): upload then run drives what the uploaded schedule says; a
corrupted chunk, a wrong version, a reset mid-upload (or at any moment of the save) leave the
previous schedule in force. Port problems are one clear `error:` line, exit 2."""
from __future__ import annotations

import csv
import os
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st
import serial
from conftest import REPO, assert_one_error_line, run_omnigen

from omnigen.gen import board
from omnigen.model import drive_model, identity
from omnigen.run import harness, sim
from omnigen.link import session as link, protocol
from omnigen.plan import paths, schedule
from omnigen.plan.compiled import compiled
from omnigen.twin import store
from omnigen import target
from omnigen.twin import sched as S
from omnigen.model.robot import load, parse

ROBOT_FILE = REPO / "robots" / "zheng2013.toml"
ROBOT = load(ROBOT_FILE)
BUILTIN_PATH = ("--line", "150")          # the firmware's built-in schedule in these tests
IDEAL = drive_model.ServoModel.ideal()
SLEW = drive_model.ServoModel.from_robot(ROBOT)
SIM_BOUND_MM = 5.0                        # tests/test_sim.py: the driven path vs the plan


def status_of(port: str) -> dict:
    with link.Link(port) as ln:
        return ln.status()


def omnigen(*args, timeout=120):
    return run_omnigen(*args, timeout=timeout)


# ---- schedules and firmware ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def images(tmp_path_factory):
    """Two schedules made by `omnigen schedule --out` (A: a lane change, B: a circle) and the
    Schedule objects behind them."""
    d = tmp_path_factory.mktemp("schedules")
    out = {}
    for name, path_args, path in (("A", ("--lane-change", "100", "--length", "1000"), paths.lane_change(100.0, 1000.0)),
                                  ("B", ("--circle", "400"), paths.circle(400.0))):
        proc = omnigen("schedule", "--robot", ROBOT_FILE, *path_args, "--out", d / name)
        assert proc.returncode == 0, proc.stderr
        image = (d / name / "schedule.bin").read_bytes()
        sched = schedule.schedule_for(ROBOT, path)
        assert sched.image == image
        assert len(image) <= store.AREA_BYTES // 2
        out[name] = (d / name / "schedule.bin", image, sched)
    return out


@pytest.fixture(scope="module")
def builtin_sched():
    return schedule.schedule_for(ROBOT, paths.line(150.0))


@pytest.fixture(scope="module")
def elf(builtin_sched):
    return sim.firmware_for(ROBOT, builtin_sched, str(ROBOT_FILE))


def image_crc(image: bytes) -> int:
    return struct.unpack_from("<H", image, len(image) - 2)[0]


# ---- a simulated robot on a pty -------------------------------------------------------------------
class PtySim:
    """`omnigen sim --pty` (or the harness itself, when an EEPROM file or a trace is wanted)."""

    def __init__(self, argv):
        # its own process group: closing it can never leave a harness running behind
        self.proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env={**os.environ, "PYTHONPATH": str(REPO)}, start_new_session=True)
        self.port = self.proc.stdout.readline().strip()
        assert self.port.startswith("/dev/"), (self.port, self.proc.stderr.read() if self.proc.poll() else "")

    def close(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)    # omnigen sim ends its harness; the harness saves
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(self.proc.pid, signal.SIGTERM)  # whatever is left of the group (saves, exits)
        except ProcessLookupError:
            pass
        self.proc.wait(timeout=10)


@pytest.fixture(scope="module")
def robot_pty():
    """The firmware on a pty through `omnigen sim --pty`, exactly as a person would start it."""
    s = PtySim([sys.executable, "-m", "omnigen.cli", "sim", "--robot", str(ROBOT_FILE), *BUILTIN_PATH, "--pty"])
    yield s.port
    s.close()


def harness_pty(elf, eeprom: Path, trace: Path | None = None) -> PtySim:
    args = [str(harness.harness_binary()), "--elf", str(elf), "--pty", "--eeprom", str(eeprom),
            *harness.pin_args(ROBOT)]
    if trace:
        args += ["--trace", str(trace)]
    return PtySim(args)


# ---- the EEPROM layout (no simulator) --------------------------------------------------------------
def test_the_eeprom_layout_header_is_generated_from_store_py(tmp_path):
    copy = tmp_path / "store_layout.h"
    copy.write_text((REPO / "firmware" / "store_layout.h").read_text(encoding="utf-8"), encoding="utf-8")
    assert store.write_layout_header(copy) is False, "firmware/store_layout.h is stale: run make docs-protocol"
    assert store.AREA + store.AREA_BYTES == store.EEPROM_BYTES
    assert protocol.DATA_MAX_BYTES == link.CHUNK_BYTES


def test_the_status_names_header_is_generated_from_protocol_py(tmp_path):
    """protocol.c's names of the upload, check, mode, settings and reset states come from
    omnigen.link.protocol (firmware/status_names.h), so the status line's words are the host's."""
    copy = tmp_path / "status_names.h"
    copy.write_text((REPO / protocol.STATUS_NAMES_H).read_text(encoding="utf-8"), encoding="utf-8")
    assert protocol.write_status_names(copy) is False, "firmware/status_names.h is stale: run make docs-protocol"
    assert protocol.write_status_names(tmp_path / "new.h") is True


def test_the_pointer_in_force_is_the_newest_valid_copy(images):
    _, a, _ = images["A"]
    _, b, _ = images["B"]
    assert store.stored_image(b"\xff" * store.EEPROM_BYTES) is None
    ee = store.eeprom_image(a, start=0, copy=0, seq=255)
    assert store.stored_image(ee) == a
    at = store.place(store.pointer_in_force(ee), len(b))
    assert at == store.AREA_BYTES - len(b)                           # the other end of the area
    ee2 = store.eeprom_image(b, start=at, copy=1, seq=0, base=ee)    # 0 follows 255
    assert store.stored_image(ee2) == b
    # the newer pointer record damaged (a reset while it was written): the older one stands
    bad = bytearray(ee2)
    bad[store.POINTER_COPIES[1] + 3] ^= 1
    assert store.stored_image(bytes(bad)) == a
    # `forget` names no schedule: the built-in one runs
    gone = bytearray(ee2)
    rec = store.pointer_record(1, 0, None)
    gone[store.POINTER_COPIES[0]:store.POINTER_COPIES[0] + len(rec)] = rec
    assert store.stored_image(bytes(gone)) is None
    # an image as large as the area leaves no room beside it
    assert store.place(store.pointer_in_force(ee2), store.AREA_BYTES - len(b) + 1) is None


def test_upload_lines_carry_checkable_crcs(images):
    _, a, _ = images["A"]
    head = link.load_line(a).split()
    assert head[:3] == ["load", str(S.FORMAT_PLAIN), str(len(a))] and int(head[3], 16) == link.crc16(a)
    lines = link.data_lines(a)
    assert len(lines) == -(-len(a) // protocol.DATA_MAX_BYTES)
    assert all(len(line) <= protocol.LINE_MAX_CHARS for _, line in lines)
    off, line = lines[3]
    _, o, hexdata, crc = line.split()
    assert int(o) == off and bytes.fromhex(hexdata) == a[off:off + 16]
    assert int(crc, 16) == link.crc16(struct.pack("<H", off) + a[off:off + 16])


# ---- port problems (no simulator) --------------------------------------------------------------------
def test_missing_port_is_one_clear_line(tmp_path):
    proc = omnigen("status", "--port", str(tmp_path / "ttyUSB9"))
    assert_one_error_line(proc, str(tmp_path / "ttyUSB9"), "38400 baud", "no such port", "plugged in")


def test_silent_port_is_one_clear_line():
    master, slave = os.openpty()            # a port nothing answers on
    try:
        t0 = time.monotonic()
        proc = omnigen("status", "--port", os.ttyname(slave), "--baud", "9600", "--timeout-s", "0.3")
        assert_one_error_line(proc, os.ttyname(slave), "9600 baud", "no answer", "powered", "--baud")
        assert time.monotonic() - t0 < 10
        proc = omnigen("upload", "--port", os.ttyname(slave), "--timeout-s", "0.3", REPO / "README.md")
        assert_one_error_line(proc, "README.md", "schedule")      # the file is checked before the port
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.simavr
def test_the_pty_refuses_a_client_at_another_baud():
    """`omnigen sim --pty` runs the firmware's USART at the robot's mcu.baud (38400): a client
    that opens the pty at 9600 gets nothing through and the simulator says why; at 38400 it
    talks."""
    s = PtySim([sys.executable, "-m", "omnigen.cli", "sim", "--robot", str(ROBOT_FILE), *BUILTIN_PATH, "--pty"])
    try:
        with serial.Serial(s.port, 9600, timeout=1.5) as wrong:
            wrong.write(b"version\n")
            assert wrong.read(64) == b""
        with serial.Serial(s.port, ROBOT.mcu.baud, timeout=3) as right:
            right.write(b"\x18version\n")
            assert right.readline().startswith(b"version ")
    finally:
        s.close()
    err = s.proc.stderr.read()
    assert "the pty is set to 9600 bit/s, the firmware's line to 38400: input dropped" in err, err
    assert err.count("input dropped") == 1


@pytest.mark.simavr
def test_busy_port_is_one_clear_line(robot_pty):
    with serial.Serial(robot_pty, 38400, exclusive=True):
        proc = omnigen("status", "--port", robot_pty)
    assert_one_error_line(proc, robot_pty, "busy")


# ---- every host command through `omnigen sim --pty` ---------------------------------------------------
@pytest.mark.simavr
def test_status_decodes_named_fields(robot_pty):
    proc = omnigen("status", "--port", robot_pty)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    for word in ("robot       zheng2013", "mode        ", "schedule    ", "errors      bad lines", "reset cause"):
        assert word in out, out
    proc = omnigen("status", "--port", robot_pty, "--json")
    import json
    doc = json.loads(proc.stdout)
    assert set(doc["status"]) == {name for name, _, _ in protocol.STATUS_FIELDS}
    assert doc["version"]["robot"] == "zheng2013" and doc["version"]["sched"] == S.FORMAT_VERSION
    assert doc["version"]["id"] == identity.plan_id(ROBOT)


@pytest.mark.simavr
def test_drive_stop_and_refusals(robot_pty):
    proc = omnigen("drive", "--port", robot_pty, "--radius", "500", "--speed", "80")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("drive on radius 500 mm at 80 mm/s (sent `drive 500 80`)"), proc.stdout
    # moving once the servos had their settle (the whole range's, 260 ms, when the robot has
    # just booted): a condition, not a fixed time
    deadline = time.monotonic() + 2.0
    while (st := status_of(robot_pty))["v"] == 0 and st["mode"] == "drive" and time.monotonic() < deadline:
        time.sleep(0.05)
    assert st["mode"] == "drive" and st["k"] == round(2**32 / 500) and st["v"] > 0
    assert omnigen("stop", "--port", robot_pty).returncode == 0
    st = status_of(robot_pty)
    assert st["mode"] == "idle" and st["v"] == 0
    t0 = time.monotonic()
    proc = omnigen("drive", "--port", robot_pty, "--radius", "inf", "--speed", "60", "--duration", "1.5")
    assert proc.returncode == 0, proc.stderr
    assert time.monotonic() - t0 >= 1.5                     # refreshed past the 1 s deadman
    assert status_of(robot_pty)["mode"] == "idle"           # and stopped at the end
    proc = omnigen("drive", "--port", robot_pty, "--radius", "100", "--speed", "80")
    assert_one_error_line(proc, "drive 100 80", "error 20", "radius_min")
    proc = omnigen("drive", "--port", robot_pty, "--radius=-inf", "--speed", "9000")
    assert_one_error_line(proc, "error 21")
    # with the robot file, the refusal says the radius the robot takes
    tightest = math.ceil(2**32 / compiled(ROBOT).table.kappa_max_q32)
    proc = omnigen("drive", "--port", robot_pty, "--robot", ROBOT_FILE, "--radius=-300", "--speed", "80")
    assert_one_error_line(proc, "drive -300 80", "error 20", f"expected |R| >= {tightest} mm")
    proc = omnigen("drive", "--port", robot_pty, "--crab-deg", "20", "--speed-mm-s", "100")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("crab +20° at 100 mm/s (sent `crab 2000 100`)"), proc.stdout   # as typed
    assert status_of(robot_pty)["phi"] == 2000
    assert omnigen("stop", "--port", robot_pty).returncode == 0


@pytest.mark.simavr
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(radius_mm=st.integers(-400, 400) | st.integers(-2**31 + 1, 2**31 - 1))
@example(radius_mm=0)
def test_the_radius_the_refusal_names_is_the_one_the_robot_takes(robot_pty, radius_mm):
    """`drive R V` is refused with error 20 exactly when |R| is under the bound the host names
    (omnigen drive --robot: 2^32 / the table's KIN_KAPPA_MAX_Q32, rounded up)."""
    tightest = math.ceil(2**32 / compiled(ROBOT).table.kappa_max_q32)
    with link.Link(robot_pty) as ln:
        r = ln.request(f"drive {radius_mm} 10")
        ln.stop()
    assert r.reply == ("ok" if abs(radius_mm) >= tightest else "error:20"), (radius_mm, tightest, r.reply)


@pytest.mark.simavr
def test_run_reports_the_builtin_schedule(robot_pty, builtin_sched):
    st0 = status_of(robot_pty)
    if st0["src"] != "builtin":
        pytest.fail(f"expected the built-in schedule before any upload in this session (got {st0})")
    proc = omnigen("run", "--port", robot_pty)
    assert proc.returncode == 0, proc.stderr
    assert f"builtin schedule (image CRC {image_crc(builtin_sched.image):04X})" in proc.stdout
    st = status_of(robot_pty)
    assert st["mode"] in ("run", "done") and st["src"] == "builtin"
    omnigen("stop", "--port", robot_pty)


def _signal_masks(status_path: str) -> str:
    """A process's pending, blocked, ignored and caught signal masks, from /proc."""
    try:
        with open(status_path) as f:
            return " ".join(line.strip().replace(":\t", "=") for line in f
                            if line.split(":")[0] in ("SigPnd", "ShdPnd", "SigBlk", "SigIgn", "SigCgt"))
    except OSError as e:
        return f"unreadable ({e})"


def monitor_until_ctrl_c(port: str, ready, *args, timeout_s: float = 60.0) -> tuple[str, str]:
    """`omnigen monitor` in a process of its own, Ctrl-C (SIGINT) once `ready(rows printed so
    far)` holds: a condition, not a fixed time (a busy machine starts the process later)."""
    # -X faulthandler: a monitor that does not end after its Ctrl-C is sent SIGABRT, and the
    # traceback of every thread it prints says where it hung.
    # Ctrl-C as a terminal's foreground job gets it: SIGINT at its default. A suite started in the
    # background (`make test &`) runs with SIGINT ignored, which a child inherits and keeps, as
    # POSIX has background jobs do; the monitor then, rightly, goes on.
    mon = subprocess.Popen([sys.executable, "-X", "faulthandler", "-m", "omnigen.cli", "monitor", "--port", port,
                            *map(str, args)],
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env={**os.environ, "PYTHONPATH": str(REPO)},
                           preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(mon.stdout), daemon=True)
    reader.start()
    deadline = time.monotonic() + timeout_s
    try:
        while not ready(list(lines)):
            assert mon.poll() is None and time.monotonic() < deadline, (lines, mon.poll())
            time.sleep(0.05)
        mon.send_signal(signal.SIGINT)
        try:
            mon.wait(timeout=20)
        except subprocess.TimeoutExpired:
            # the signal masks say whether the Ctrl-C was ignored, blocked or pending in it (and
            # what this process, its parent, had: a child inherits SIG_IGN and the blocked mask)
            masks = _signal_masks(f"/proc/{mon.pid}/status")
            mon.send_signal(signal.SIGABRT)
            mon.wait(timeout=10)
            raise AssertionError(f"monitor still running 20 s after its Ctrl-C; its signals: {masks}; this "
                                 f"process's: {_signal_masks('/proc/self/status')}, SIGINT handler "
                                 f"{signal.getsignal(signal.SIGINT)!r}; where it was:\n"
                                 f"{mon.stderr.read()}\nits output:\n{''.join(lines)}") from None
    finally:
        if mon.poll() is None:
            mon.kill()
            mon.wait()
    reader.join(timeout=20)
    err = mon.stderr.read()
    assert mon.returncode == 0, err
    return "".join(lines), err


@pytest.mark.simavr
def test_monitor_logs_rows_and_ctrl_c_stops_first(robot_pty, tmp_path):
    # The built-in run (a 150 mm line, 1.8 s) ends in mode `done`; only a `stop` makes it idle.
    log = tmp_path / "tlm.csv"
    assert omnigen("run", "--port", robot_pty).returncode == 0
    # 20 rows at 100 ms, and the run ended (1.8 s)
    out, _ = monitor_until_ctrl_c(robot_pty, lambda rows: len(rows) >= 20 and "done" in rows[-1],
                                  "--log", log, "--period-ms", 100, "--no-stop")
    assert "stopped the robot" not in out
    with open(log, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= 20, out
    units = {"t": "t_ticks", "s": "s_mm", "k": "k_kappa_q32", "phi": "phi_cdeg", "v": "v_mm_s"}
    assert set(rows[0]) == {"host_s"} | {units.get(name, name) for name, _, _ in protocol.STATUS_FIELDS}
    rows = [{k.split("_")[0] if k in units.values() else k: v for k, v in r.items()} for r in rows]
    ticks = [int(r["t"]) for r in rows]
    host = [float(r["host_s"]) for r in rows]
    assert all(b > a for a, b in zip(ticks, ticks[1:])) and all(b > a for a, b in zip(host, host[1:]))
    modes = [r["mode"] for r in rows]
    assert set(modes) <= {"run", "done"} and modes[-1] == "done"
    assert float(rows[-1]["s"]) == pytest.approx(150.0, abs=0.1)
    # where the robot is, dead-reckoned from the samples: along +x, by what it ran after the first one
    pose = re.findall(r"x +([-+][\d.]+) y +([-+][\d.]+) mm hdg +([-+][\d.]+)°", out)
    assert pose, out
    x, y, hdg = map(float, pose[-1])
    ran = 150.0 - float(rows[0]["s"])
    assert x == pytest.approx(ran, abs=3.0) and y == 0.0 and hdg == 0.0, (pose[-1], ran)
    assert status_of(robot_pty)["mode"] == "done"          # --no-stop: left as it was
    out, _ = monitor_until_ctrl_c(robot_pty, lambda rows: len(rows) >= 2)
    assert "stopped the robot" in out and "done" in out
    st = status_of(robot_pty)
    assert st["mode"] == "idle"                             # Ctrl-C sent `stop`
    proc = omnigen("monitor", "--port", robot_pty, "--duration", "0.5")
    assert proc.returncode == 0 and "idle" in proc.stdout, proc.stderr
    proc = omnigen("monitor", "--port", robot_pty, "--log", str(tmp_path / "no" / "dir.csv"))
    assert_one_error_line(proc, "--log", "does not exist")


@pytest.mark.simavr
def test_upload_through_the_cli_then_run(robot_pty, images):
    path, image, _ = images["A"]
    t0 = time.monotonic()
    proc = omnigen("upload", "--port", robot_pty, path)
    took = time.monotonic() - t0
    assert proc.returncode == 0, proc.stderr
    assert f"(image CRC {image_crc(image):04X})" in proc.stdout        # one CRC, the one status shows
    assert f"in force: src=stored scrc={image_crc(image):04X}" in proc.stdout
    print(f"\nupload of {len(image)} bytes: {took:.1f} s wall\n$ omnigen upload --port PTY {path.name}\n{proc.stdout}")
    st = status_of(robot_pty)
    assert st["src"] == "stored" and st["scrc"] == image_crc(image) and st["up"] == "done" and st["upn"] == len(image)
    proc = omnigen("run", "--port", robot_pty)
    assert "running the stored schedule" in proc.stdout, proc.stdout + proc.stderr
    omnigen("stop", "--port", robot_pty)
    # a damaged file is refused before anything is sent
    bad = path.parent / "damaged.bin"
    bad.write_bytes(image[:40] + bytes([image[40] ^ 1]) + image[41:])
    proc = omnigen("upload", "--port", robot_pty, bad)
    assert_one_error_line(proc, "damaged.bin", "CRC")
    st2 = status_of(robot_pty)
    assert (st2["bad"], st2["ref"], st2["up"], st2["scrc"]) == (st["bad"], st["ref"], "done", st["scrc"])


# ---- upload then run: the driven path is the uploaded schedule's ------------------------------------
def driven_from_eeprom(elf, eeprom: Path, sched, servo_model) -> sim.SimResult:
    """sim.run_firmware's measurement, the firmware reading its schedule from `eeprom`."""
    res = sim.run_firmware(ROBOT, sched, elf, servo_model, uart_extra=[(sim.RUN_AT_S + 0.1, b"?\n")],
                           eeprom=eeprom)
    st = protocol.parse_status(next(l for l in res.trace.lines() if l.startswith("status")))
    assert st["src"] == "stored" and st["mode"] == "run" and st["scrc"] == image_crc(sched.image)
    return res


@pytest.mark.simavr
def test_upload_then_run_drives_the_uploaded_schedule(elf, images, builtin_sched, tmp_path):
    path, image, sched = images["A"]
    assert image != builtin_sched.image
    ee = tmp_path / "ee.bin"
    robot = harness_pty(elf, ee)
    try:
        proc = omnigen("upload", "--port", robot.port, path)
        assert proc.returncode == 0, proc.stderr
    finally:
        robot.close()                                       # power off: the EEPROM file is saved
    assert store.stored_image(ee.read_bytes()) == image
    up = driven_from_eeprom(elf, ee, sched, IDEAL)
    # the same schedule built into a firmware of its own, measured by sim.run_firmware
    ref = sim.run_firmware(ROBOT, sched, sim.firmware_for(ROBOT, sched, str(ROBOT_FILE)), IDEAL)
    np.testing.assert_array_equal(up.commands.servo_ocr, ref.commands.servo_ocr)
    np.testing.assert_array_equal(up.commands.counts, ref.commands.counts)
    np.testing.assert_array_equal(up.commands.forward, ref.commands.forward)
    rep = up.report()
    slew = driven_from_eeprom(elf, ee, sched, SLEW).report()
    print(f"\nuploaded lane change: ideal servos max deviation {rep['max_deviation_mm']} mm, "
          f"servo model {slew['max_deviation_mm']} mm, servo error {rep['max_servo_error_ticks']} ticks")
    assert rep["max_servo_error_ticks"] <= 1.0
    assert slew["max_deviation_mm"] <= SIM_BOUND_MM
    # `run` first settles the servos at the start's curvature (CONFIG_SETTLE_TICKS), then drives
    settle_s = board.firmware_config(ROBOT).settle_ticks / 50
    assert rep["duration_s"] == pytest.approx(settle_s + sched.duration_s, abs=0.05)


# ---- failures leave the old schedule in force -------------------------------------------------------------
def raw(ser: serial.Serial, line: str, timeout_s: float = 2.0) -> str:
    """One line to the robot, its reply (status lines skipped)."""
    ser.write(line.encode() + b"\n")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = ser.readline().decode("latin-1").strip()
        if got == "ok" or got.startswith("error:"):
            return got
    raise AssertionError(f"no reply to {line!r}")


def raw_status(ser, timeout_s: float = 5.0) -> dict:
    """The status line and its `ok`: read until both came (a busy machine may hold the
    simulator back beyond one read's timeout)."""
    ser.write(b"?\n")
    deadline = time.monotonic() + timeout_s
    lines = []
    while time.monotonic() < deadline and not (lines and lines[-1] == "ok"):
        got = ser.readline().decode("latin-1").strip()
        if got:
            lines.append(got)
    assert len(lines) == 2 and lines[1] == "ok", lines
    return protocol.parse_status(lines[0])


def checked_status(ser, timeout_s=10.0) -> dict:
    """The status once the stored schedule's check after the reset is over (`sst` no longer
    `checking`: a fraction of a second simulated, however long the wall clock takes)."""
    deadline = time.monotonic() + timeout_s
    while True:
        st = raw_status(ser)
        if st["sst"] != "checking" or time.monotonic() > deadline:
            return st
        time.sleep(0.05)


def wait_upload(ser, timeout_s=5.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st = raw_status(ser)
        if st["up"] not in ("recv", "save"):
            return st
        time.sleep(0.05)
    return st


@pytest.mark.simavr
def test_corrupted_chunk_and_wrong_version_keep_the_old_schedule(elf, images, tmp_path):
    _, a, _ = images["A"]
    _, b, _ = images["B"]
    ee = tmp_path / "ee.bin"
    ee.write_bytes(store.eeprom_image(a))                   # A stored and in force
    robot = harness_pty(elf, ee)
    try:
        with serial.Serial(robot.port, 38400, timeout=0.5) as ser:
            raw(ser, "")
            st = checked_status(ser)                            # the check of A after the reset
            assert (st["src"], st["sst"], st["scrc"], st["up"]) == ("stored", "ok", image_crc(a), "idle")
            chunks = link.data_lines(b)
            # 1. a chunk garbled on the wire (its line CRC wrong), never resent
            assert raw(ser, link.load_line(b)) == "ok"
            assert raw(ser, chunks[0][1]) == "ok"
            off, line = chunks[1]
            assert raw(ser, line[:-4] + f"{int(line[-4:], 16) ^ 0x0100:04X}") == "error:17"
            assert [raw(ser, l) for _, l in chunks[2:4]] == ["error:43", "error:43"]
            st = raw_status(ser)
            assert (st["src"], st["scrc"], st["up"], st["bad"]) == ("stored", image_crc(a), "recv", 1)
            # 2. a chunk whose bytes are wrong (line CRC recomputed): the whole-image CRC fails
            assert raw(ser, link.load_line(b)) == "ok"          # restarts the reception
            replies = []
            for off, line in chunks:
                data = bytearray(b[off:off + 16])
                if off == 32:
                    data[5] ^= 0x10
                replies.append(raw(ser, link.data_line(off, bytes(data))))
            assert replies[:-1] == ["ok"] * (len(chunks) - 1) and replies[-1] == "error:42"
            st = wait_upload(ser)
            assert (st["src"], st["scrc"], st["up"]) == ("stored", image_crc(a), "fail")
            # 3. a wrong version: on the load line, and inside the image
            assert raw(ser, link.load_line(b, version=S.FORMAT_VERSION + 1)) == "error:40"
            b2 = bytearray(b)
            b2[2] = S.FORMAT_VERSION + 1
            assert raw(ser, link.load_line(bytes(b2), version=S.FORMAT_VERSION)) == "ok"
            assert raw(ser, link.data_line(0, bytes(b2[:16]))) == "error:40"
            st = wait_upload(ser)
            assert (st["src"], st["scrc"], st["up"]) == ("stored", image_crc(a), "fail")
            assert raw(ser, "run") == "ok"
            st = raw_status(ser)
            assert (st["mode"], st["src"], st["scrc"]) == ("run", "stored", image_crc(a))
            assert raw(ser, f"load {S.FORMAT_VERSION} {S.MIN_BYTES} FFFF") == "error:33"   # not while a run is active
            assert raw(ser, "stop") == "ok"
    finally:
        robot.close()
    assert store.stored_image(ee.read_bytes()) == a
    # a wrong-version file through the CLI is refused before anything is sent
    b3 = bytearray(b)
    b3[2] = S.FORMAT_VERSION + 1
    (tmp_path / "v2.bin").write_bytes(bytes(b3))
    proc = omnigen("upload", "--port", "/dev/null", tmp_path / "v2.bin")
    assert_one_error_line(proc, "v2.bin", "format")


def upload_script(image: bytes, t0: float, spacing_s: float = 0.1) -> list[tuple[float, bytes]]:
    """Timed UART lines of a whole upload (a chunk's 16 EEPROM writes take 54 ms in simavr)."""
    out = [(t0, (link.load_line(image) + "\n").encode())]
    for i, (_, line) in enumerate(link.data_lines(image)):
        out.append((t0 + spacing_s * (i + 1), (line + "\n").encode()))
    return out


@pytest.mark.simavr
def test_a_reset_mid_upload_keeps_the_old_schedule(elf, images, tmp_path):
    _, a, _ = images["A"]
    _, b, _ = images["B"]
    ee = tmp_path / "ee.bin"
    ee.write_bytes(store.eeprom_image(a))
    script = upload_script(b, 0.2)
    t_mid = script[len(script) // 2][0] + 0.05
    tr = harness.run(elf, script[-1][0] + 1.0, robot=ROBOT, uart=[*script, (script[-1][0] + 0.8, b"?\n")],
                     eeprom=ee, reset_at=[t_mid])
    assert [c for _, c in tr.resets] == ["script"]
    st = protocol.parse_status([l for l in tr.lines() if l.startswith("status")][-1])
    assert (st["src"], st["scrc"], st["up"], st["rst"]) == ("stored", image_crc(a), "idle", "ext")
    assert store.stored_image(ee.read_bytes()) == a
    # after a power cycle too, and `run` runs it
    tr = harness.run(elf, 0.8, robot=ROBOT, uart=[(0.3, b"run\n"), (0.4, b"?\n")], eeprom=ee)
    st = protocol.parse_status([l for l in tr.lines() if l.startswith("status")][0])
    assert (st["mode"], st["src"], st["scrc"]) == ("run", "stored", image_crc(a))


@pytest.mark.simavr
def test_a_reset_at_any_moment_of_the_save_leaves_one_valid_schedule(elf, images, tmp_path):
    """Resets swept over the end of an upload (last chunks, read-back, pointer write): after each,
    either the old or the new schedule is in force, never neither, and both outcomes occur."""
    _, a, _ = images["A"]
    _, b, _ = images["B"]
    script = upload_script(b, 0.2)
    t_last = script[-1][0]
    seen = []
    for k, dt in enumerate(np.arange(-0.05, 0.25, 0.01)):
        ee = tmp_path / f"ee{k}.bin"
        ee.write_bytes(store.eeprom_image(a))
        tr = harness.run(elf, t_last + 0.6, robot=ROBOT, uart=[*script, (t_last + 0.5, b"?\n")], eeprom=ee,
                         reset_at=[float(t_last + dt)])
        st = protocol.parse_status([l for l in tr.lines() if l.startswith("status")][-1])
        stored = store.stored_image(ee.read_bytes())
        assert st["src"] == "stored" and stored is not None
        assert st["scrc"] == image_crc(stored) and stored in (a, b)
        seen.append("new" if stored == b else "old")
    print(f"\nreset at t_last-0.05 .. +0.24 s: {''.join(s[0] for s in seen)} (o = old kept, n = new in force)")
    assert "old" in seen and "new" in seen
    assert seen == sorted(seen, key=lambda s: s == "new")   # old until the switch, new after it


def _filler_image(n_bytes: int) -> bytes:
    """The largest image of the paper robot's identity within n_bytes: a long straight."""
    count = (n_bytes - S.HEADER_BYTES - S.CRC_BYTES) // S.SEGMENT_BYTES
    segs = [S.Segment(200, 1000)] * count
    return S.encode(segs, board.accel_step_q16(ROBOT), 0, 120, 200, identity.plan_hash(ROBOT), ROBOT.name)


@pytest.mark.simavr
def test_an_area_sized_upload_while_driving_without_a_late_frame(elf, tmp_path):
    """The largest image the EEPROM holds, uploaded while a `drive` goes on: the EEPROM writes ride
    on their interrupt and the read-back runs between ticks, so no frame is late and the drive is
    never interrupted; its check after a reset runs between ticks too (the first reply is at once)."""
    big = _filler_image(store.AREA_BYTES)
    assert store.AREA_BYTES - S.SEGMENT_BYTES < len(big) <= store.AREA_BYTES
    ee = tmp_path / "ee.bin"
    script = upload_script(big, 0.3)
    t_end = script[-1][0] + 1.5
    drives = [(float(t), b"drive 800 60\n") for t in np.arange(0.2, t_end, 0.5)]
    uart = sorted([*script, *drives, (t_end - 0.2, b"?\n")], key=lambda e: e[0])
    tr = harness.run(elf, t_end, robot=ROBOT, uart=uart, eeprom=ee)
    assert not tr.resets
    st = protocol.parse_status([l for l in tr.lines() if l.startswith("status")][-1])
    assert (st["src"], st["sst"], st["scrc"], st["up"], st["upn"]) == ("stored", "ok", image_crc(big), "done", len(big))
    assert st["mode"] == "drive" and st["late"] == 0 and st["ovr"] == 0 and st["bad"] == 0
    assert store.stored_image(ee.read_bytes()) == big
    # boot with it stored: the first reply comes at once; the check ends a few hundred ms later
    tr = harness.run(elf, 1.0, robot=ROBOT, uart=[(0.0, b"?\n"), (0.9, b"?\n")], eeprom=ee)
    boot_ms = tr.uart_tx[0][0] / target.F_CPU_HZ * 1000
    first, last = (protocol.parse_status(l) for l in tr.lines() if l.startswith("status"))
    print(f"\n{len(big)}-byte upload while driving: late={st['late']}; first reply after reset {boot_ms:.1f} ms")
    assert boot_ms < 10 and not tr.resets
    assert first["sst"] == "checking" and last["sst"] == "ok"


# ---- the link's safety: identity, limits, half lines, vanishing ports ---------------------------------
def fast_robot_text() -> str:
    """A copy of the paper robot's file that allows 380 mm/s (and wheels at 400): another plan."""
    return (ROBOT_FILE.read_text().replace("max_speed_mm_s = 120.0", "max_speed_mm_s = 380.0")
            .replace("max_wheel_speed_mm_s = 200.0", "max_wheel_speed_mm_s = 400.0"))


def test_the_plan_hash_ignores_calibration_and_comments():
    text = ROBOT_FILE.read_text()
    for edit in (text.replace("trim_us = 0.0", "trim_us = 3.5"), text.replace("reversed = false", "reversed = true"),
                 "# a comment\n" + text, text.replace("clear_ms = 500", "clear_ms = 300")):
        assert identity.plan_hash(parse(edit, "x.toml")) == identity.plan_hash(ROBOT)
    assert identity.plan_hash(parse(fast_robot_text(), "fast.toml")) != identity.plan_hash(ROBOT)


@pytest.mark.simavr
def test_a_schedule_for_another_robot_never_drives(robot_pty, tmp_path):
    fast_file = tmp_path / "fast.toml"
    fast_file.write_text(fast_robot_text())
    proc = omnigen("schedule", "--robot", fast_file, "--line", "600", "--out", tmp_path / "fast")
    assert proc.returncode == 0, proc.stderr
    image = (tmp_path / "fast" / "schedule.bin").read_bytes()
    # the host tool refuses it, naming both
    proc = omnigen("upload", "--port", robot_pty, tmp_path / "fast" / "schedule.bin")
    fast_id = identity.plan_id(parse(fast_robot_text(), "fast.toml"))
    assert_one_error_line(proc, "schedule.bin", fast_id, identity.plan_id(ROBOT), "zheng2013")
    # and so does the firmware, if something else sends it: at the header, before the pointer moves
    with serial.Serial(robot_pty, 38400, timeout=0.5) as ser:
        raw(ser, "")
        assert raw(ser, link.load_line(image)) == "ok"
        replies = [raw(ser, line) for _, line in link.data_lines(image)[:3]]
        assert replies[:2] == ["ok", "error:44"], replies       # the plan hash is in bytes 24..31
        assert raw_status(ser)["up"] == "fail"


@pytest.mark.simavr
def test_a_crafted_image_beyond_the_limits_is_refused(elf, tmp_path):
    """Valid CRCs and this robot's plan hash, but speeds of 380 mm/s: refused at upload (error:45,
    the pointer never switches) and, written straight into the EEPROM, refused by the check after
    reset (`run` answers error:45): nothing beyond the limits is ever driven."""
    fast = [S.Segment(4000, S.STEP_Q12_MAX // 2, coarse=True)]             # ~200 mm/s
    image = S.encode(fast, board.accel_step_q16(ROBOT), 0, 380, 400, identity.plan_hash(ROBOT), ROBOT.name)
    script = upload_script(image, 0.2)
    tr = harness.run(elf, script[-1][0] + 0.5, robot=ROBOT, uart=[*script, (script[-1][0] + 0.4, b"?\n")])
    replies = [l for l in tr.lines() if l in ("ok",) or l.startswith("error:")]
    assert "error:45" in replies
    st = protocol.parse_status([l for l in tr.lines() if l.startswith("status")][-1])
    assert (st["src"], st["up"]) == ("builtin", "fail")
    ee = tmp_path / "ee.bin"
    ee.write_bytes(store.eeprom_image(image))
    tr = harness.run(elf, 1.2, robot=ROBOT, uart=[(0.5, b"?\n"), (0.6, b"run\n")], eeprom=ee)
    st = protocol.parse_status(next(l for l in tr.lines() if l.startswith("status")))
    assert (st["src"], st["sst"]) == ("stored", "limits")
    assert tr.lines()[-1] == "error:45"
    assert not any(m["duty"].max() > 0 for m in tr.motor)                   # the motors never ran


@pytest.mark.simavr
def test_a_half_typed_line_never_runs_on_connect(robot_pty):
    with serial.Serial(robot_pty, 38400, timeout=0.5) as ser:
        raw(ser, "stop")
        ser.write(b"drive inf 100")                         # typed, no Enter
        ser.flush()
        time.sleep(0.1)
    proc = omnigen("status", "--port", robot_pty)
    assert proc.returncode == 0, proc.stderr
    st = status_of(robot_pty)
    assert st["mode"] == "idle" and st["v"] == 0 and st["bad"] == 0


@pytest.mark.simavr
def test_a_port_that_vanishes_is_one_clear_line(elf, tmp_path):
    from test_link_failures import wait_for_input
    for command, marker in ((("monitor",), "telemetry"), (("upload", tmp_path / "a.bin"), "data "),
                            (("drive", "--radius-mm", "inf", "--speed-mm-s", "50", "--duration-s", "20"), "drive inf 50")):
        if command[0] == "upload":
            (tmp_path / "a.bin").write_bytes(_filler_image(store.AREA_BYTES))
        trace = tmp_path / f"{command[0]}.jsonl"
        robot = harness_pty(elf, tmp_path / "ee.bin", trace)
        cli = subprocess.Popen([sys.executable, "-m", "omnigen.cli", command[0], "--port", robot.port, *map(str, command[1:])],
                               cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env={**os.environ, "PYTHONPATH": str(REPO)})
        wait_for_input(trace, marker)                   # connected and in the middle of the command
        assert cli.poll() is None, cli.communicate()
        robot.close()                                        # the robot goes away mid-command
        out, err = cli.communicate(timeout=30)
        assert cli.returncode == 2, (command, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, (command, err)
        assert robot.port in lines[0], lines[0]


@pytest.mark.simavr
def test_monitor_log_that_cannot_be_written(robot_pty, tmp_path):
    proc = omnigen("monitor", "--port", robot_pty, "--log", tmp_path, "--duration-s", "1")
    assert_one_error_line(proc, "--log", str(tmp_path))
    proc = omnigen("monitor", "--port", robot_pty, "--log", "/dev/full", "--duration-s", "2")
    assert_one_error_line(proc, "--log", "/dev/full", "telemetry switched off")
    # telemetry is off again: a status query is answered with no telemetry around it
    with link.Link(robot_pty) as ln:
        ln.status()
        time.sleep(0.5)
        assert ln.read_telemetry(0.5) is None
