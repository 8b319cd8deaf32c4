"""The host tools against the wrong device or the wrong input: a port whose far end answers
nothing, garbage, its own lines echoed, another firmware's lines, well-formed lines with values
no omnigen firmware sends, or hangs up mid-reply (a pseudo-terminal opened here, a thread
playing the device); ports that are not serial ports; numbers the line cannot carry. Each is one
`error:` line naming what came and what to do, exit status 2, within the reply timeout."""
from __future__ import annotations

import os
import select
import threading
import time
import tty

import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st
from conftest import REPO, assert_one_error_line, run_omnigen
from test_link_timeout import COMMANDS, EARLIER, EXTRA, NO_PORT  # every command with --port

from omnigen.link import protocol
from omnigen.model.robot import load
from omnigen.twin import settings as settings_table

ROBOT_FILE = REPO / "robots" / "zheng2013.toml"


# ---- numbers refused before the port opens --------------------------------------------------------------
@pytest.mark.parametrize("command", [c for c in COMMANDS if c not in EARLIER], ids=" ".join)
def test_a_baud_the_firmware_never_runs_at_is_refused_before_the_port_opens(command):
    # 2**64: pyserial's own baud setting overflowed a C long with a traceback
    proc = run_omnigen(*command, "--port", NO_PORT, *EXTRA.get(command, ()), "--baud", str(2**64))
    assert_one_error_line(proc, f"--baud: not a rate the omnigen firmware runs at (got {2**64}", "38400")
    assert "no such port" not in proc.stderr


@pytest.mark.parametrize("baud, what", [("0", "not positive"), ("-9600", "not positive"),
                                        ("4000000000", "not a rate"), ("115200", "not a rate")])
def test_bad_bauds_name_the_rates_that_work(baud, what):
    proc = run_omnigen("status", "--port", NO_PORT, "--baud", baud)
    assert_one_error_line(proc, f"--baud: {what}", ", ".join(map(str, protocol.BAUD_RATES)))


def test_the_rates_are_the_robot_files():
    from omnigen.model.robot import SCHEMA
    assert protocol.BAUD_RATES == SCHEMA["mcu"]["baud"].choices
    assert protocol.DEFAULT_BAUD == SCHEMA["mcu"]["baud"].default


@pytest.mark.parametrize("how, option", [
    (("--crab-deg", "1e308", "--speed-mm-s", "10"), "--crab-deg"),           # was an OverflowError traceback
    (("--crab-deg", "-21474836.48", "--speed-mm-s", "10"), "--crab-deg"),
    (("--radius-mm", "1e308", "--speed-mm-s", "10"), "--radius-mm"),          # was a 309-digit line: error:10
    (("--radius-mm", "-2147483648", "--speed-mm-s", "10"), "--radius-mm"),
    (("--radius-mm", "inf", "--speed-mm-s", "-1e10"), "--speed-mm-s"),
])
def test_drive_numbers_beyond_the_line_are_refused_before_the_port_opens(how, option):
    proc = run_omnigen("drive", "--port", NO_PORT, *how)
    assert_one_error_line(proc, f"{option}: beyond the firmware's numbers")


def test_the_largest_numbers_the_line_carries_reach_the_port():
    proc = run_omnigen("drive", "--port", NO_PORT, "--radius-mm", "-2147483647", "--speed-mm-s", "2147483647.4")
    assert_one_error_line(proc, "no such port")
    proc = run_omnigen("drive", "--port", NO_PORT, "--crab-deg", "21474836.47", "--speed-mm-s", "0")
    assert_one_error_line(proc, "no such port")


def test_calibrate_servos_without_a_terminal_is_one_error_line_before_the_port_opens():
    # was a curses traceback (cbreak() returned ERR) after the robot had been told to hold straight
    proc = run_omnigen("calibrate", "servos", "--port", NO_PORT)
    assert_one_error_line(proc, "calibrate servos: needs a terminal", "--set MODULE=TRIM", "--measured-deg")
    proc = run_omnigen("calibrate", "servos", "--port", NO_PORT, "--set", "FL=1")
    assert_one_error_line(proc, "no such port")          # no screen: no terminal needed


@pytest.mark.parametrize("argv", [
    ("angles", "--robot", "/dev/zero", "--radius-mm", "500"),
    ("status", "--port", NO_PORT, "--robot", "/dev/urandom"),
    ("upload", "--port", NO_PORT, "/dev/zero"),
    ("config", "--port", NO_PORT, "--load", "/dev/zero"),
    ("config", "--port", NO_PORT, "--diff", "/dev/zero"),
    ("sim", "--eeprom", "/dev/zero"),
    ("schedule", "--room", "/dev/zero"),
    ("schedule", "--csv", "/dev/zero"),
    # generate hashed the CSV for its inputs record before reading it (a hang)
    ("generate", "--out", "build/never-written", "--csv", "/dev/zero"),
    ("generate", "--out", "build/never-written", "--room", "/dev/zero"),
], ids=lambda a: " ".join(a[:1] + a[-2:]))
def test_an_input_that_never_ends_is_one_error_line_not_a_hang(argv):
    # each read the device to its end, for ever
    t0 = time.monotonic()
    proc = run_omnigen(*argv)
    assert_one_error_line(proc, "more than 16777216 bytes", "/dev/")
    assert "no such port" not in proc.stderr and "Errno" not in proc.stderr
    assert time.monotonic() - t0 < 10
    assert not (REPO / "build" / "never-written").exists()


# ---- a wrong device on a pseudo-terminal ------------------------------------------------------------------
VERSION = ("version fw=0.1.0 tables=3 sched=3 config=1 ee=1 set=1 robot=zheng2013 sha=8ad97d803451e6dc "
           "id={id}")
STATUS = ("status t=1 mode=idle s=0.0 k=0 phi=0 v=0 ir=0000 obst=0 bad=0 ref=0 ovr=0 late=0 rst=por src=builtin "
          "sst=ok scrc=1234 ee=ok up=idle upn=0 stg=ee bat=0")


class Device:
    """The far end of a pty: answer(line) -> the bytes it sends back for each line the host
    sends (None: nothing), `flood` bytes written whenever the port takes them, or the far end
    closed after `hang_up_after` lines (an adapter pulled out)."""

    def __init__(self, answer=None, flood: bytes = b"", hang_up_after: int | None = None):
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.port = os.ttyname(slave)
        os.close(slave)              # the host opens it by name; the master keeps the pty alive
        self.answer, self.flood, self.hang_up_after = answer, flood, hang_up_after
        self.lines: list[bytes] = []
        self.raw = bytearray()          # every byte the host wrote
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        buf = bytearray()
        while not self._stop.is_set() and self.master >= 0:
            r, w, _ = select.select([self.master], [self.master] if self.flood else [], [], 0.02)
            try:
                if r:
                    got = os.read(self.master, 4096)
                    buf += got
                    self.raw += got
                if w:
                    os.write(self.master, self.flood)
            except OSError:         # the host's end closed: wait for the next open
                time.sleep(0.01)
                continue
            while b"\n" in buf:
                line, _, rest = bytes(buf).partition(b"\n")
                buf[:] = rest
                self.lines.append(line.lstrip(b"\x18\x03"))
                if self.hang_up_after is not None and len(self.lines) >= self.hang_up_after:
                    os.close(self.master)
                    self.master = -1
                    return
                out = self.answer(self.lines[-1].decode("latin-1")) if self.answer else None
                if out:
                    try:
                        os.write(self.master, out)
                    except OSError:
                        pass

    def close(self):
        self._stop.set()
        self._thread.join(5)
        if self.master >= 0:
            os.close(self.master)


def omnigen_like(version=None, status=STATUS, val=None, other=b"ok\n"):
    """Answers as the firmware does to sync, version, ? and get (val(spec) -> the value sent,
    default the robot file's), `other` to the rest."""
    from omnigen.model import identity
    from omnigen.model.robot import load
    from omnigen.twin import settings
    robot = load(ROBOT_FILE)
    version = version or VERSION.format(id=identity.plan_id(robot))
    by_id = {sp.id: sp for sp in settings.specs(robot)}

    def answer(line: str) -> bytes:
        if line.startswith("sync "):
            return f"{line}\nok\n".encode()
        if line == "version":
            return f"{version}\nok\n".encode()
        if line == "?":
            return f"{status}\nok\n".encode() if status is not None else b"ok\n"
        if line.startswith("get "):
            sp = by_id[int(line.split()[1])]
            return f"val {sp.id} {val(sp) if val else sp.default}\nok\n".encode()
        return other
    return answer


def against(device: Device, *argv, timeout_s: str = "0.2"):
    """`omnigen ARGV --port (the device)`, in this process; the device closed after it."""
    try:
        t0 = time.monotonic()
        proc = run_omnigen(*argv, "--port", device.port, "--timeout-s", timeout_s)
        proc.elapsed_s = time.monotonic() - t0
        return proc
    finally:
        device.close()


@pytest.mark.parametrize("device, fragments", [
    # (a) nothing at all
    (lambda: Device(), ("no answer to `sync` within 0.4 s (got nothing",)),
    # (b) binary garbage: one line, escaped; a NUL flood without a line end: counted, memory bounded
    (lambda: Device(lambda line: bytes(b for b in range(256) if b != 10) + b"\n"),
     ("got '\\x00\\x01\\x02", "(and 215 more)")),
    (lambda: Device(flood=b"\0" * 4096), ("bytes without a line end, the last '\\x00\\x00",)),
    # (c) an echo (a loopback, or a terminal with echo on)
    (lambda: Device(lambda line: line.encode("latin-1") + b"\r\n"), ("got our own line 'sync ", "echoes")),
    # (d) another firmware: its banner, an `ok` to anything, a refusal of `version`, no version line
    (lambda: Device(lambda line: b"Grbl 1.1h ['$' for help]\r\nok\r\n"), ("got \"Grbl 1.1h ['$' for help]\"",)),
    (lambda: Device(lambda line: b"ok\n"), ("bare ok/error replies", "never the `sync N` line", "not the omnigen firmware")),
    (lambda: Device(lambda line: f"{line}\nok\n".encode() if line.startswith("sync ") else b"error:99\n"),
     ("`version` answered 'error:99' (error 99: unknown code", "is this the omnigen firmware?")),
    (lambda: Device(lambda line: f"{line}\nok\n".encode() if line.startswith("sync ") else b"hello\nok\n"),
     ("`version`: no version line in the answer (got 'hello'",)),
    # (d) well-formed but no omnigen firmware's: a negative count, a tick count beyond 32 bits, a
    # missing field, an extra one, a 10 kB line
    (lambda: Device(omnigen_like(status=STATUS.replace("bad=0", "bad=-5"))), ("field bad: '-5' is outside 0 .. 4294967295",)),
    (lambda: Device(omnigen_like(status=STATUS.replace("t=1", "t=9999999999"))), ("field t: '9999999999' is outside",)),
    (lambda: Device(omnigen_like(status=STATUS.replace(" bat=0", ""))), ("missing fields ['bat']",)),
    (lambda: Device(omnigen_like(status=STATUS + " zz=1")), ("unexpected field 'zz=1'",)),
    (lambda: Device(omnigen_like(status="status " + "x" * 10240)), ("expected `status t=...`",)),
    (lambda: Device(omnigen_like(version=VERSION.format(id="F0CC8DA3C6697DFE").replace("tables=3", "tables=-3"))),
     ("field tables: '-3' is outside 0 .. 4294967295",)),
    # (e) the far end closing mid-reply
    (lambda: Device(hang_up_after=1), ("the port went away",)),
], ids=["silent", "binary", "nul-flood", "echo", "grbl", "ok-to-all", "version-refused", "no-version-line",
        "negative-count", "huge-ticks", "missing-field", "extra-field", "10-kB-line", "negative-version", "hang-up"])
def test_status_against_a_wrong_device_is_one_error_line_within_the_timeout(device, fragments):
    proc = against(device(), "status")
    assert_one_error_line(proc, *fragments)
    assert len(proc.stderr) < 1000
    assert proc.elapsed_s < 5


def test_config_refuses_a_setting_no_firmware_of_the_robot_file_holds():
    # the value was listed (a trim of 1953 µs), dumped into a backup --load then refused
    big = Device(omnigen_like(val=lambda sp: 999999 if sp.setting.key == "ir.clear_ms" else sp.default))
    proc = against(big, "config", "--robot", ROBOT_FILE)
    assert_one_error_line(proc, "ir.clear_ms: the robot reports 999999 (ms: got 'val ", "expected 0 .. 30000",
                          "omnigen flash")
    proc = against(Device(omnigen_like()), "config", "--robot", ROBOT_FILE)
    assert proc.returncode == 0, proc.stderr           # the same device with in-range values: listed


def test_upload_to_a_device_that_says_ok_to_everything_says_so(tmp_path):
    from omnigen.plan import paths, schedule
    from omnigen.model.robot import load
    (tmp_path / "s.bin").write_bytes(schedule.schedule_for(load(ROBOT_FILE), paths.line(150.0)).image)
    proc = against(Device(omnigen_like()), "upload", tmp_path / "s.bin", "--robot", ROBOT_FILE)
    assert_one_error_line(proc, "no upload since its reset (up=idle", "not the omnigen firmware")


# ---- the reply parsing over any bytes: a property --------------------------------------------------------
class ScriptedSerial:
    """pyserial's Serial as the Link uses it, the far end a script: each line written gets the
    next of `replies` ({N} the number in the line it answers, so a script can pass `sync N`)."""

    fd = None

    def __init__(self, replies):
        self.replies, self.pending, self.partial = list(replies), bytearray(), bytearray()

    @property
    def in_waiting(self) -> int:
        return len(self.pending)

    def read(self, n: int) -> bytes:
        if not self.pending:
            time.sleep(0.0005)
            return b""
        out = bytes(self.pending[:n])
        del self.pending[:n]
        return out

    def write(self, data: bytes) -> None:
        for b in data:
            if b != 10:
                self.partial.append(b)
                continue
            line = bytes(self.partial).strip(b"\x18\x03")
            self.partial.clear()
            number = line.split(b" ")[-1] if b" " in line else b""
            if self.replies:
                self.pending += self.replies.pop(0).replace(b"{N}", number)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


FIELDS = [name for name, _, _ in protocol.STATUS_FIELDS]
TRIM = next(sp for sp in settings_table.specs(load(ROBOT_FILE)) if sp.setting.key == "modules.FL.trim_us")     # id 0
VERSION_OK = VERSION.format(id="F0CC8DA3C6697DFE").encode() + b"\nok\n"


@st.composite
def status_replies(draw):
    """A status line with one field's value (or the whole field) replaced, a field dropped or
    added: well-formed-looking lines no omnigen firmware sends, and now and then the right one."""
    words = STATUS.split(" ")
    i = draw(st.integers(1, len(words) - 1))
    value = draw(st.one_of(st.integers(-2**40, 2**40).map(str), st.floats(allow_nan=True).map(repr),
                           st.text(st.characters(codec="latin-1", exclude_characters="\n"), max_size=12),
                           st.sampled_from(["0", "-0", "4294967295", "4294967296", "-2147483649", "idle", "0000"])))
    how = draw(st.sampled_from(["value", "word", "drop", "add", "keep"]))
    key = words[i].split("=")[0]
    if how == "value":
        words[i] = f"{key}={value}"
    elif how == "word":
        words[i] = value
    elif how == "drop":
        del words[i]
    elif how == "add":
        words.insert(i, f"{draw(st.sampled_from(FIELDS))}={value}")
    return " ".join(words).encode("latin-1") + b"\n" + draw(st.sampled_from([b"ok\n", b"", b"error:11\n"]))


REPLY = st.one_of(
    st.binary(max_size=300),
    st.just(b"sync {N}\nok\n"), st.just(VERSION_OK), status_replies(),
    st.sampled_from([b"val 0 {N}\nok\n", b"val 0 25601\nok\n", b"val 0 -25600\nok\n", b"val 1 0\nok\n", b"error:26\n"]),
    st.sampled_from([b"ok\n", b"error:13\n", b"error:999999\n", b"\n", b"\r\n", b"sync {N}\n", b"{N}\nok\n",
                     b"tlm " + STATUS[7:].encode() + b"\n", b"version\nok\n", b"x" * 5000, b"\x00" * 5000]))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(REPLY, max_size=6))
@example([b"sync {N}\nok\n", VERSION_OK, STATUS.encode() + b"\nok\n"])                       # the firmware
@example([b"sync {N}\nok\n", VERSION_OK, STATUS.replace("bad=0", "bad=-5").encode() + b"\nok\n"])
@example([b"sync {N}\nok\n", VERSION_OK.replace(b"tables=3", b"tables=9999999999")])
@example([b"sync {N}\nok\n", b"error:99\n"])
@example([b"sync {N}\nok\n", VERSION_OK, b"error:0\n"])         # `?` refused: no omnigen firmware does
@example([b"ok\n", b"ok\n"])
@example([b"sync {N}\nok\n", VERSION_OK, STATUS.encode() + b"\nok\n", b"val 0 999999\nok\n"])      # config listed it
def test_the_link_parses_any_reply_into_a_valid_status_or_one_error_line(replies):
    from omnigen.link import session
    timeout_s = 0.01
    t0 = time.monotonic()
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(session, "open_port", lambda port, baud, boot_s=0.0: (ScriptedSerial(replies), False))
            with session.Link("scripted", timeout_s=timeout_s) as ln:
                got = ln.status()
                value = ln.get_setting(TRIM)
    except session.LinkError as e:
        text = str(e)
        assert text.isprintable() and len(text) < 1000, text         # one line, a device's bytes escaped
        assert any(w in text for w in ("no answer", "garbled", "`version`", "status line", "`?` answered", "`get 0`",
                                       "modules.FL.trim_us")), text
    else:
        assert set(got) >= set(FIELDS) and got["mode"] in protocol.MODES
        assert all(isinstance(got[k], int) and 0 <= got[k] < 2**32 for k in ("t", "bad", "ref", "ovr", "late", "upn"))
        assert all(isinstance(got[k], int) and -2**31 <= got[k] < 2**31 for k in ("k", "phi", "v"))
        assert value is None or TRIM.lo <= value <= TRIM.hi
    # sync (two waits), then version, `?` and `get` (one each, and a sync again after a silent one)
    assert time.monotonic() - t0 < 10 * timeout_s + 1.0


@settings(max_examples=400, deadline=None)
@given(st.text(st.characters(codec="latin-1"), max_size=400), st.sampled_from(["status", "tlm", "version", "pose"]))
@example("status " + "t=1 " * 3000, "status")
def test_parse_fields_takes_a_line_or_says_in_one_short_line_why_not(line, prefix):
    try:
        protocol.parse_fields(line, prefix)
    except ValueError as e:
        assert str(e).isprintable() and len(str(e)) < 400, str(e)


@pytest.mark.parametrize("port, fragments", [
    ("", ("--port: empty (got ''",)),
    (" ", ("--port: empty (got ' '",)),
    (str(REPO / "docs"), ("a directory, not a serial port",)),
    (str(REPO / "README.md"), ("a regular file, not a serial port",)),
    ("/dev/null", ("not a serial port (got", "Inappropriate ioctl")),
    (NO_PORT, ("no such port",)),
])
def test_a_port_that_is_no_serial_port_says_what_it_is(port, fragments):
    proc = run_omnigen("status", "--port", port, "--timeout-s", "0.2")
    assert_one_error_line(proc, *fragments, "expected" if port != NO_PORT else "ls /dev/ttyUSB*")


@pytest.mark.parametrize("argv, option", [
    (("config", "--port", NO_PORT, "--dump", ""), "--dump"),          # was: nothing dumped, exit 0
    (("config", "--port", NO_PORT, "--save-robot", " "), "--save-robot"),
    (("config", "--port", NO_PORT, "--load="), "--load"),
    (("monitor", "--port", NO_PORT, "--log", ""), "--log"),           # was: no log, exit 0
    (("status", "--port", NO_PORT, "--robot", ""), "--robot"),        # was: no identity check
    (("status", "--port", ""), "--port"),
    (("schedule", "--line-mm", ""), "--line-mm"),
], ids=lambda v: v if isinstance(v, str) else " ".join(v[:1] + v[-2:]))
def test_an_empty_option_value_is_one_error_line_not_the_option_left_out(argv, option):
    proc = run_omnigen(*argv)
    assert_one_error_line(proc, f"{option}: empty (got '", "leave the option out")
    assert "no such port" not in proc.stderr


def test_an_empty_schedule_path_is_named():
    proc = run_omnigen("upload", "--port", NO_PORT, "")
    assert_one_error_line(proc, "SCHEDULE.bin: empty (got ''")


def test_diff_alone_still_means_the_robot_file():
    proc = run_omnigen("config", "--port", NO_PORT, "--diff")
    assert_one_error_line(proc, "no such port")


@pytest.mark.parametrize("flood, fragment", [
    (b"", "got no tlm line"),
    (b"tlm " + STATUS[7:].replace("mode=idle", "mode=warp").encode() + b"\n", "got 'tlm t=1 mode=warp"),
], ids=["acknowledged-only", "garbled-telemetry"])
def test_monitor_of_a_device_that_sends_no_valid_telemetry_ends_with_one_error_line(flood, fragment):
    # it ran silently until Ctrl-C (or --duration-s) and then exited 0
    device = Device(omnigen_like(), flood=flood)
    proc = against(device, "monitor", "--period-ms", "20", "--duration-s", "60", "--no-stop")
    assert_one_error_line(proc, "no valid telemetry for 2.3 s after `telemetry 20` was answered ok", fragment)
    assert proc.elapsed_s < 10


def test_calibrate_motors_names_a_huge_speed_as_typed():
    # the line quoted int(round(1e308)): 309 digits
    proc = against(Device(omnigen_like()), "calibrate", "motors", "--robot", ROBOT_FILE, "--free-mm", "3000",
                   "--speed-mm-s", "1e308")
    assert_one_error_line(proc, "--speed-mm-s: above the robot's drive.max_speed_mm_s (got 1e+308; expected at most 120")


# ---- omnigen sim --pty when its terminal closes ----------------------------------------------------------
@pytest.mark.simavr
@pytest.mark.parametrize("extra", [(), ("--control",)], ids=["pty", "pty-control"])
def test_sim_pty_whose_terminal_closes_saves_its_eeprom_and_exits_as_hung_up(tmp_path, extra):
    """SIGHUP to the whole process group (the terminal closing): the simulator was killed by it
    before it saved --eeprom (both ways a pty session runs: the harness alone, or under the
    control channel); now it ends as for SIGTERM, the image saved, exit status 128 + 1."""
    import signal
    import subprocess
    import sys
    eeprom = tmp_path / "ee.bin"
    proc = subprocess.Popen([sys.executable, "-m", "omnigen.cli", "sim", "--pty", "--robot", ROBOT_FILE,
                             "--line-mm", "150", "--eeprom", eeprom, *extra], cwd=REPO, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        port = proc.stdout.readline().strip()
        assert port.startswith("/dev/"), proc.stderr.read() if proc.poll() is not None else port
        time.sleep(0.3)
        os.killpg(proc.pid, signal.SIGHUP)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    assert proc.returncode == 128 + signal.SIGHUP, err
    assert "Traceback" not in err and eeprom.stat().st_size == 4096
    assert not os.path.exists(port)


@pytest.mark.parametrize("argv, marker", [
    (("drive", "--radius-mm", "inf", "--speed-mm-s", "10", "--duration-s", "60"), b"drive inf 10\n"),
    (("monitor", "--duration-s", "60"), b"telemetry 100\n"),
], ids=["drive-duration", "monitor"])
@pytest.mark.parametrize("signame", ["SIGTERM", "SIGHUP"])
def test_a_link_command_ended_by_a_signal_stops_the_robot_on_its_way_out(argv, marker, signame):
    """SIGTERM (a service manager, `kill`) or SIGHUP (the terminal closing) ended the process by
    default: a `drive --duration-s` drove on until the robot's deadman, `monitor` left a drive
    of before going. Now each is raised where the command is, as Ctrl-C is: the stop byte goes
    out, the status is 128 + the signal."""
    import signal
    import subprocess
    import sys
    telemetry = b"tlm " + STATUS[7:].encode() + b"\n"
    device = Device(omnigen_like(other=b"ok\n"), flood=telemetry if argv[0] == "monitor" else b"")
    try:
        proc = subprocess.Popen([sys.executable, "-m", "omnigen.cli", *argv, "--port", device.port], cwd=REPO,
                                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "PYTHONPATH": str(REPO)})
        end = time.monotonic() + 30
        while marker not in device.raw and time.monotonic() < end and proc.poll() is None:
            time.sleep(0.05)
        assert marker in device.raw, proc.communicate(timeout=10)
        sent = len(device.raw)
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=20)
        time.sleep(0.2)
    finally:
        device.close()
    assert proc.returncode == 128 + getattr(signal, signame), err
    assert err == "" and bytes([protocol.STOP_BYTE]) in device.raw[sent:]


@pytest.mark.parametrize("radius", ["1e308", "99999999999999999999", "4294967297"])
def test_tables_for_a_radius_whose_curvature_rounds_to_zero_is_one_error_line(tmp_path, radius):
    # was a ZeroDivisionError traceback in the layout (a curvature step of 0)
    proc = run_omnigen("tables", "--radius-min-mm", radius, "--out", tmp_path / "t")
    assert_one_error_line(proc, "--radius-min-mm:", "its curvature 2^32/R rounds to 0", "at most 4294967296 mm")
    assert not (tmp_path / "t").exists()


def test_monitor_says_the_first_refusal_not_the_one_on_its_way_out():
    # `telemetry 100` refused, then `telemetry 0` on the way out refused too: the line named the second
    proc = against(Device(omnigen_like(other=b"error:23\n")), "monitor", "--duration-s", "5")
    assert_one_error_line(proc, "`telemetry 100`: refused by the robot: error 23 (range)")


def test_a_refusal_with_a_code_no_firmware_has_says_so():
    proc = against(Device(omnigen_like(other=b"error:77\n")), "config", "--robot", ROBOT_FILE, "modules.FL.trim_us=2")
    assert_one_error_line(proc, "error 77: unknown code, no omnigen firmware sends it")


def test_calibrate_servos_whose_terminal_fails_under_the_screen_is_one_error_line(monkeypatch):
    # curses.error out of the screen (a terminal too small for it: addwstr() returned ERR) was a
    # traceback; the screen itself is the terminal's, so its failure is played here
    import curses
    from omnigen.commands import calibrate

    def small(ui):
        raise curses.error("addwstr() returned ERR")
    monkeypatch.setattr(calibrate, "needs_a_terminal", lambda command, instead: None)
    monkeypatch.setattr(curses, "wrapper", small)
    proc = against(Device(omnigen_like()), "calibrate", "servos", "--robot", ROBOT_FILE)
    assert_one_error_line(proc, "calibrate servos: the terminal failed (got addwstr() returned ERR",
                          "trims restored to FL +0.0 µs")


def test_a_true_robot_file_as_robot_and_a_robot_file_as_true_robot_say_which_is_which(tmp_path):
    true = tmp_path / "true.toml"
    true.write_text("[motor_gain]\nleft = 1.05\n")
    proc = run_omnigen("status", "--port", NO_PORT, "--robot", true)
    assert_one_error_line(proc, "motor_gain: unknown key", "this is a true-robot file, `omnigen sim --true-robot FILE`")
    proc = run_omnigen("sim", "--model", "--line-mm", "100", "--true-robot", ROBOT_FILE)
    assert_one_error_line(proc, "name: unknown section", "this is a robot file, --robot takes it")


@pytest.mark.simavr
def test_sim_pty_control_answers_a_line_of_binary_bytes_and_goes_on():
    # `\x00\xff` on stdin was a UnicodeEncodeError traceback on the way to the harness
    import subprocess
    import sys
    proc = subprocess.run([sys.executable, "-m", "omnigen.cli", "sim", "--pty", "--control", "--robot", ROBOT_FILE,
                           "--line-mm", "150"], cwd=REPO, input=b"\x00\xff\nstate\x01\n\xc3\nquit now\nstate\nquit\n",
                          capture_output=True, timeout=120, env={**os.environ, "PYTHONPATH": str(REPO)})
    replies = proc.stdout.decode().splitlines()[2:]     # the pty's path, the hello
    assert proc.returncode == 0 and b"Traceback" not in proc.stderr, proc.stderr
    import json
    errors = [json.loads(r).get("error", "") for r in replies[:3]]
    assert [e.split(":")[0] for e in errors] == [r"not a command line (got '\x00\xff'", r"not a command line (got 'state\x01'",
                                                 r"not a command line (got '\xc3'"], errors
    # `quit now`, as `reset now` always was, is refused (it was taken for `quit`) and the run goes on
    assert json.loads(replies[3]) == {"ok": False, "error": "quit takes no arguments"}
    assert replies[4].startswith('{"ok":true,"cycle":') and len(replies) == 6


def test_save_robot_into_a_read_only_robot_file_is_refused_before_the_port_opens(tmp_path):
    # the save renames a new file over it, which the file's own mode does not stop: it was
    # replaced (and made writable), for its owner and for root alike
    robot = tmp_path / "r.toml"
    robot.write_text(ROBOT_FILE.read_text())
    robot.chmod(0o444)
    proc = run_omnigen("config", "--port", NO_PORT, "--robot", robot, "--save-robot", robot)
    assert_one_error_line(proc, "--save-robot: read-only", "mode 444", "chmod u+w")
    assert robot.read_text() == ROBOT_FILE.read_text() and robot.stat().st_mode & 0o777 == 0o444


def test_drive_duration_whose_robot_falls_silent_names_the_drive_not_the_stop_after_it():
    # the stop on the way out found no answer either, and its `sync` was the line said
    answered = omnigen_like()
    drives = []

    def answer(line: str):
        if line.startswith("drive"):
            drives.append(line)
        return answered(line) if len(drives) < 2 else None
    proc = against(Device(answer), "drive", "--radius-mm", "inf", "--speed-mm-s", "10", "--duration-s", "5")
    assert_one_error_line(proc, "no answer to `drive inf 10` within 0.2 s")
    assert proc.elapsed_s < 4


def test_dump_never_overwrites_a_robot_file_but_refreshes_a_backup(tmp_path):
    # `--dump FILE` onto the --robot file (or the --save-robot one) replaced the robot file with a
    # settings backup, exit 0
    robot = tmp_path / "r.toml"
    robot.write_text(ROBOT_FILE.read_text())
    proc = run_omnigen("config", "--port", NO_PORT, "--robot", robot, "--dump", robot)
    assert_one_error_line(proc, f"--dump: {robot} exists and is a robot file", "a backup never overwrites")
    assert robot.read_text() == ROBOT_FILE.read_text()
    backup = tmp_path / "b.toml"
    for _ in range(2):                  # a new file, then the backup it wrote, refreshed
        proc = against(Device(omnigen_like()), "config", "--robot", robot, "--dump", backup)
        assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("argv, shown", [
    (("status", "--port", "x\ny"), "--port x\\ny at 38400 baud: no such port"),
    (("angles", "--robot", "r\n.toml", "--radius-mm", "500"), "r\\n.toml: (file): not found"),
    (("status", "--port", "\x01\x1b[2J"), "--port \\x01\\x1b[2J at"),
])
def test_a_newline_or_control_byte_in_what_an_error_quotes_keeps_it_one_line(argv, shown):
    # a path typed as $'a\nb' split the error into two lines (and an escape sequence reached the terminal)
    proc = run_omnigen(*argv)
    assert_one_error_line(proc, shown)
