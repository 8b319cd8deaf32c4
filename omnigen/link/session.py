"""The host end of the robot's serial link (pyserial): request/response, status decoding,
telemetry and schedule upload (docs/link.md, docs/protocol.md).

Every line sent gets exactly one reply, `ok` or `error:N` (after its `status`/`version`/`sync`
line when it has one); `tlm` telemetry lines (and a sensors build's `pose` lines) may arrive
between them at any time and are queued apart (`telemetry`, `poses`). Connecting sends the cancel byte (the firmware drops whatever half line it holds, silently:
a line half typed in a terminal never runs) and `sync N` with a fresh N, reading until that N comes
back: every reply after it belongs to the request it follows. After a reply that did not come in
time the link synchronises again the same way before the next request, so replies never go out
of step. Upload lines: `load V N CRC`, then `data OFF HEX CRC` chunks in order (`load_line`,
`data_line`); the firmware answers a chunk once its bytes are queued for the EEPROM, which is
the flow control.
"""
from __future__ import annotations

import collections
import math
import contextlib
import errno
import os
import random
import signal
import struct
import sys
import termios
import time
from dataclasses import dataclass

import serial

from ..model import identity
from . import protocol
from ..twin import sched, store
from ..twin.bytes import crc16
from ..errors import UserError

CHUNK_BYTES = protocol.DATA_MAX_BYTES
REPLY_TIMEOUT_S = 1.0
CHUNK_TIMEOUT_S = 2.0        # a chunk is answered once the EEPROM queue has room (<= ~0.3 s)
RETRIES = 3
# After a `set`: the firmware writes its 64-byte settings copy between ticks (8.5 ms a byte on
# silicon, ~0.6 s with the read-back); a stored schedule's run defers it to the run's end.
SETTINGS_WRITE_S = 3.0
EEPROM_BYTE_S = 0.0085       # ATmega128 EEPROM write time per byte (datasheet, typical)
LINE_KIND = range(10, 20)    # errors of a malformed line: nothing was executed, safe to send again
# The longest line the firmware sends is ~200 characters; bytes beyond this without a line end are
# another device's (or noise), dropped so that a flood without newlines cannot fill the memory.
PARTIAL_MAX_BYTES = 4096


class WallClock:
    """The clock the host times the robot's own time by (a settle wait, refreshes inside the
    deadman, when to stop a run): wall time, which a real robot keeps."""

    @staticmethod
    def monotonic() -> float:
        return time.monotonic()

    @staticmethod
    def sleep(seconds: float) -> None:
        time.sleep(seconds)


# What a link opened now times the robot by (the last one pushed). A client of a simulated robot
# paced faster than real time (`omnigen-sim --pty --pace X`) pushes the simulated clock
# (`robot_clock`); reply timeouts stay in wall time whatever it is.
_ROBOT_CLOCKS: list = [WallClock()]


@contextlib.contextmanager
def robot_clock(clock):
    """`with robot_clock(clock):` the links opened inside time the robot by `clock`
    (monotonic(), sleep(seconds)), e.g. omnigen.run.harness.Control.clock()."""
    _ROBOT_CLOCKS.append(clock)
    try:
        yield clock
    finally:
        _ROBOT_CLOCKS.remove(clock)


def load_line(image: bytes, version: int | None = None) -> str:
    """`load V N CRC` for an image (V: the image's own format byte unless given)."""
    v = image[2] if version is None and len(image) > 2 else (version or 0)
    return f"load {v} {len(image)} {crc16(image):04X}"


def data_line(offset: int, data: bytes) -> str:
    """`data OFF HEX CRC`: the CRC covers the offset (2 bytes, little-endian) and the bytes."""
    return f"data {offset} {data.hex().upper()} {crc16(struct.pack('<H', offset) + data):04X}"


def data_lines(image: bytes, chunk: int = CHUNK_BYTES) -> list[tuple[int, str]]:
    return [(off, data_line(off, image[off:off + chunk])) for off in range(0, len(image), chunk)]


# ---- the link --------------------------------------------------------------------------------------
class LinkError(UserError):
    """The port or the robot did not do what was asked (one `error:` line at the CLI)."""


@dataclass(frozen=True)
class Reply:
    lines: list          # status/version/other lines before the reply
    reply: str           # "ok" or "error:N"

    @property
    def ok(self) -> bool:
        return self.reply == "ok"

    @property
    def code(self) -> int:
        return 0 if self.ok else int(self.reply.split(":", 1)[1])


def _is_reply(line: str) -> bool:
    return line == "ok" or (line.startswith("error:") and line[6:].isdigit() and len(line) <= 9)


def shown(text: str, limit: int = 40) -> str:
    """A line (or bytes as latin-1) for an error line: quoted, non-ASCII and control bytes escaped
    (a wrong device's binary stays one readable line), cut at `limit` characters."""
    return ascii(text[:limit]) + (f" (and {len(text) - limit} more)" if len(text) > limit else "")


def open_port(port: str, baud: int, boot_s: float = 0.0) -> tuple[serial.Serial, bool]:
    """The robot's port, opened so as not to reset the board where the OS allows, and whether
    this open may have reset it anyway.

    An Arduino Mega's USB-serial chip turns DTR coming on into a pulse on the MCU's reset (its
    bootloader runs, then the firmware boots with the motors stopped). So: no hardware handshake
    (dsrdtr, rtscts off); on POSIX DTR is held where the open leaves it and HUPCL is cleared, so
    neither this close nor the next open moves DTR; Windows opens with DTR off, which raises
    nothing. A POSIX open raises DTR itself when the last close dropped it, which is what a set
    HUPCL says (the port's first open since it appeared, or after a program that sets HUPCL):
    that open may have reset the board. After it, `boot_s` of silence (a byte in the Mega's
    bootloader's window would keep it there) and whatever the boot sent is dropped."""
    ser = serial.Serial(None, baud, timeout=0.05, write_timeout=2.0, exclusive=True, dsrdtr=False, rtscts=False)
    ser.port = port
    ser.dtr = os.name != "nt"
    ser.open()
    may_have_reset = False
    if os.name == "posix":
        try:
            attrs = termios.tcgetattr(ser.fd)
            may_have_reset = bool(attrs[2] & termios.HUPCL)
            if may_have_reset:
                attrs[2] &= ~termios.HUPCL
                termios.tcsetattr(ser.fd, termios.TCSANOW, attrs)
        except termios.error:       # not a terminal after all: nothing to keep DTR on
            pass
    if may_have_reset and boot_s > 0:
        time.sleep(boot_s)
        ser.reset_input_buffer()
    return ser, may_have_reset


class Link:
    """An open serial link to the robot, synchronised on open."""

    def __init__(self, port: str, baud: int = protocol.DEFAULT_BAUD, timeout_s: float = REPLY_TIMEOUT_S,
                 first: bytes = b"", boot_s: float = 0.0):
        """`first`: bytes written as soon as the port is open, before the link synchronises (the
        stop byte of `omnigen stop`: the motors go off before any reply is awaited). `boot_s`: a
        board that resets when its port opens (open_port) is left this long to boot first."""
        self.port_name, self.baud, self.timeout_s = port, baud, timeout_s
        self.clock = _ROBOT_CLOCKS[-1]
        self.telemetry: collections.deque = collections.deque(maxlen=10000)
        self.poses: collections.deque = collections.deque(maxlen=10000)   # `pose` lines (host time, text)
        self.noise: collections.deque = collections.deque(maxlen=1000)   # the last lines that were no reply
        self._buf = bytearray()
        self._dropped = 0               # bytes dropped from a line that never ended (PARTIAL_MAX_BYTES)
        self._sent: list[str] = []      # the last lines written (is a wrong device echoing them?)
        self._in_step = False
        self.stop_on_error = True       # an exception out of `with Link(...)` stops the motors
        where = self.where
        fix = ("expected the robot's serial port, e.g. /dev/ttyUSB0: ls /dev/ttyUSB* /dev/ttyACM*, or the path "
               "`omnigen sim --pty` prints")
        if not port.strip():
            raise LinkError(f"--port: empty (got {port!r}; {fix})")
        if os.path.isdir(port) or os.path.isfile(port):
            what = "a directory" if os.path.isdir(port) else "a regular file"
            raise LinkError(f"{where}: {what}, not a serial port ({fix})")
        try:
            self.ser, self.may_have_reset = open_port(port, baud, boot_s)
        except (serial.SerialException, OSError) as e:
            code = e.errno if isinstance(getattr(e, "errno", None), int) else None
            text = str(e)
            if code == errno.ENOENT or "No such file" in text:
                raise LinkError(f"{where}: no such port (check that the USB-serial adapter is plugged in "
                                "and the port name: ls /dev/ttyUSB* /dev/ttyACM*)") from None
            if code in (errno.EBUSY, errno.EAGAIN) or "exclusively lock" in text or "busy" in text.lower():
                raise LinkError(f"{where}: port busy (another program has it open: close the other "
                                "terminal, monitor or `omnigen` and try again)") from None
            if code == errno.EACCES or "Permission denied" in text:
                raise LinkError(f"{where}: permission denied (add your user to the dialout group: "
                                "sudo usermod -aG dialout $USER, then log in again)") from None
            if code == errno.ENOTTY or "Inappropriate ioctl" in text:     # /dev/null, a disk: no line settings
                raise LinkError(f"{where}: not a serial port (got {text}; {fix})") from None
            raise LinkError(f"{where}: cannot open the port (got {text}; check the port name and the "
                            "adapter)") from None
        try:
            if first:
                self.write_raw(first)
            self.sync()
            self.version = self._version()
        except BaseException:
            self.close()
            raise

    @property
    def where(self) -> str:
        return f"--port {self.port_name} at {self.baud} baud"

    # -- plumbing --
    def close(self) -> None:
        try:
            self.ser.close()
        except Exception:       # a port that vanished cannot be closed either: nothing to do
            pass

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None and self.stop_on_error:
            self.stop_on_the_way_out()
        self.close()

    def stop_on_the_way_out(self) -> None:
        """Whatever went wrong, the motors stopped if the port still takes bytes: the stop byte
        (it has no reply, so nothing is left unread for the port's next user, and a robot that
        stopped answering cannot hold the exit up)."""
        try:
            self.write_raw(bytes([protocol.STOP_BYTE]))
        except LinkError:       # the port is gone: nothing can reach the robot
            pass

    def _lost(self, what: str, e: Exception) -> LinkError:
        return LinkError(f"{self.where}: the port went away while {what} (got {e}; check the cable and "
                         "the USB-serial adapter)")

    def write_raw(self, data: bytes) -> None:
        try:
            self.ser.write(data)
            self.ser.flush()
        except serial.SerialTimeoutException:
            raise LinkError(f"{self.where}: writing timed out (check the cable and that the robot is "
                            "powered)") from None
        except (serial.SerialException, OSError, termios.error) as e:     # tcdrain of a port gone
            raise self._lost("writing", e) from None

    def _write(self, line: str) -> None:
        self._sent = [*self._sent[-3:], line]
        self.write_raw(line.encode("ascii") + b"\n")

    def _readline(self, deadline: float) -> str | None:
        """The next complete line (latin-1, without CR LF), or None at the deadline."""
        while True:
            i = self._buf.find(b"\n")
            if i >= 0:
                raw = bytes(self._buf[:i])
                del self._buf[:i + 1]
                return raw.rstrip(b"\r").decode("latin-1")
            if time.monotonic() >= deadline:
                return None
            try:
                self._buf += self.ser.read(max(1, self.ser.in_waiting))
            except (serial.SerialException, OSError, TypeError, termios.error) as e:
                raise self._lost("reading", e) from None
            if len(self._buf) > PARTIAL_MAX_BYTES and b"\n" not in self._buf:
                self._dropped += len(self._buf) - PARTIAL_MAX_BYTES // 2
                del self._buf[:-(PARTIAL_MAX_BYTES // 2)]

    def _heard(self, heard=()) -> str:
        """What came instead of an answer (`heard`: the lines that did), for the error line: our
        own lines echoed back, the last line (another device's, garbled bytes), bytes with no
        line end, or nothing."""
        own = {line.strip("\x18\x03") for line in heard} & set(self._sent)
        if own:
            return (f"got our own line {shown(sorted(own)[0])} back and no reply after it: the port echoes "
                    "what it is sent (a loopback, TX wired to RX, or a terminal), not the omnigen firmware")
        if heard:
            return f"got {shown(heard[-1])}"
        if self._buf or self._dropped:
            return (f"got {len(self._buf) + self._dropped} bytes without a line end, the last "
                    f"{shown(bytes(self._buf[-40:]).decode('latin-1'))}")
        return "got nothing"

    def _silent(self, what: str, timeout_s: float, heard=()) -> LinkError:
        return LinkError(f"{self.where}: no answer to `{what}` within {timeout_s:g} s ({self._heard(heard)}; "
                         "check that the robot is powered and runs the omnigen firmware, that TX and RX are "
                         "crossed, and that --baud equals mcu.baud of the robot file)")

    def sync(self, attempts: int = 2) -> None:
        """Void any half line (the cancel byte), then `sync N` until N comes back and its `ok`:
        whatever came before (late replies, telemetry, noise) is dropped."""
        heard, bare = [], 0
        for _ in range(attempts):
            token = random.randrange(65536)
            self.write_raw(bytes([protocol.CANCEL_BYTE]))
            self._write(f"sync {token}")
            deadline = time.monotonic() + self.timeout_s
            echoed = False
            while (line := self._readline(deadline)) is not None:
                if line == f"sync {token}":
                    echoed = True
                    heard.append(line)
                elif echoed and _is_reply(line):
                    self._in_step = True
                    return
                elif line.startswith("tlm "):
                    self.telemetry.append((time.monotonic(), line))
                elif line.startswith("pose "):
                    self.poses.append((time.monotonic(), line))
                elif _is_reply(line):
                    bare += 1                       # a late reply, or a device that answers anything so
                elif not line.startswith("sync "):
                    self.noise.append(line)
                    heard.append(line)
        if bare and not heard:
            raise LinkError(f"{self.where}: no answer to `sync` within {attempts * self.timeout_s:g} s (got {bare} "
                            "bare ok/error replies and never the `sync N` line before them: not the omnigen "
                            "firmware; check the port, and that the robot runs the omnigen firmware: omnigen flash)")
        raise self._silent("sync", attempts * self.timeout_s, heard)

    def _version(self) -> dict:
        r = self.request("version")
        if not r.ok:
            raise LinkError(f"{self.where}: `version` answered {shown(r.reply)} ({protocol.describe(r.reply)}; "
                            "expected a `version fw=...` line, then ok: is this the omnigen firmware? flash it: "
                            "omnigen flash)")
        for line in r.lines:
            if line.startswith("version "):
                try:
                    return protocol.parse_fields(line, "version")
                except ValueError as e:
                    raise LinkError(f"{self.where}: `version`: a garbled answer ({e}; check the baud rate "
                                    "and the cable)") from None
        got = ", ".join(map(shown, r.lines[-3:])) or "only ok"
        raise LinkError(f"{self.where}: `version`: no version line in the answer (got {got}; "
                        "expected `version fw=...`: is this the omnigen firmware?)")

    def request(self, line: str, timeout_s: float | None = None) -> Reply:
        """Send one line and collect everything up to its reply (telemetry set aside). A reply
        that does not come in time leaves the link to be synchronised before the next request."""
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        if not self._in_step:
            self.sync()
        self._write(line)
        deadline = time.monotonic() + timeout_s
        lines = []
        while (got := self._readline(deadline)) is not None:
            if got.startswith("tlm "):
                self.telemetry.append((time.monotonic(), got))
            elif got.startswith("pose "):
                self.poses.append((time.monotonic(), got))
            elif _is_reply(got):
                return Reply(lines, got)
            else:
                lines.append(got)
        self._in_step = False
        raise self._silent(line, timeout_s, lines)

    def command(self, line: str, timeout_s: float | None = None) -> Reply:
        """request(), and a refusal becomes a LinkError naming the code and its meaning."""
        r = self.request(line, timeout_s)
        if not r.ok:
            raise LinkError(f"`{line}`: refused by the robot: {protocol.describe(r.reply)}")
        return r

    def stop(self) -> None:
        """The one stop of every command: the realtime stop byte (motors off in the receive
        interrupt), then `stop` for its reply."""
        self.stop_now()
        self.command("stop")

    def stop_now(self) -> None:
        """The realtime stop byte: motors off in the receive interrupt, lines not yet executed
        dropped (so the link synchronises again before the next request)."""
        self.write_raw(bytes([protocol.STOP_BYTE]))
        self._in_step = False

    def status(self) -> dict:
        r = self.request("?")
        if not r.ok:            # the firmware answers `?` whatever its state
            raise LinkError(f"{self.where}: `?` answered {shown(r.reply)} ({protocol.describe(r.reply)}; expected a "
                            "`status t=...` line, then ok: is this the omnigen firmware?)")
        for line in r.lines:
            if line.startswith("status "):
                try:
                    return protocol.parse_status(line)
                except ValueError as e:
                    raise LinkError(f"{self.where}: `?`: a garbled status line ({e}; check the baud rate "
                                    "and the cable, and that host and firmware are of one omnigen)") from None
        got = ", ".join(map(shown, r.lines[-3:])) or "only ok"
        raise LinkError(f"{self.where}: `?`: no status line in the answer (got {got}; expected "
                        "`status t=...`: is this the omnigen firmware?)")

    def read_telemetry(self, timeout_s: float) -> tuple[float, str] | None:
        """The next queued or arriving `tlm` line (host time, text), or None."""
        if self.telemetry:
            return self.telemetry.popleft()
        deadline = time.monotonic() + timeout_s
        while (got := self._readline(deadline)) is not None:
            if got.startswith("tlm "):
                return time.monotonic(), got
            if got.startswith("pose "):
                self.poses.append((time.monotonic(), got))
            else:
                self.noise.append(got)
        return None

    # -- settings (omnigen.twin.settings: the ids, ranges and conversions) --
    def get_setting(self, spec) -> int | None:
        """`get N` for a settings.Spec: the value in force in firmware units, None when this
        firmware has no such setting (error 26)."""
        r = self.request(f"get {spec.id}")
        if r.code == 26:
            return None
        if not r.ok:
            raise LinkError(f"{spec.setting.key}: `get {spec.id}` refused by the robot: {protocol.describe(r.reply)}")
        for line in r.lines:
            try:
                n, v = protocol.parse_val(line)
            except ValueError:
                continue
            if n == spec.id:
                if not spec.lo <= v <= spec.hi:
                    # the firmware refuses such a value, and holds none: its ranges are this robot file's
                    raise LinkError(f"{spec.setting.key}: the robot reports {v} ({spec.setting.fw_unit}: got "
                                    f"{shown(line)}; expected {spec.lo} .. {spec.hi}, what a firmware built from "
                                    "this robot file holds: check --port and --baud, or flash it: omnigen flash)")
                return v
        got = ", ".join(map(shown, r.lines[-3:])) or "only ok"
        raise LinkError(f"{self.where}: `get {spec.id}`: no `val {spec.id} V` line in the answer (got "
                        f"{got}; check the baud rate and the cable)")

    def settings(self, specs) -> dict[int, int | None]:
        """Every setting of `specs` the firmware has, by id (None: not in this firmware)."""
        return {sp.id: self.get_setting(sp) for sp in specs if sp.available}

    def set_setting(self, spec, value: int) -> None:
        """`set N V`: applied at once, written to EEPROM later (wait_settings_stored)."""
        self._setting_reply(spec, value, self.request(f"set {spec.id} {int(value)}"), "set")

    def commit_settings(self, changes) -> None:
        """`stage N V` for each (spec, value), then `commit`: applied together and written as one
        EEPROM copy, so a reset or power loss leaves all of them old or all new."""
        for spec, value in changes:
            self._setting_reply(spec, value, self.request(f"stage {spec.id} {int(value)}"), "stage")
        r = self.request("commit")
        if not r.ok:
            raise LinkError(f"{self.where}: `commit` refused by the robot: {protocol.describe(r.reply)}"
                            + (" (a run is in progress: stop it first)" if r.code == 33 else ""))

    def _setting_reply(self, spec, value: int, r, verb: str) -> None:
        if r.ok:
            return
        key = spec.setting.key
        if r.code == 13:
            raise LinkError(f"{key}: the robot's firmware has no `{verb}` (error 13: an older firmware; "
                            "reflash it: omnigen flash)")
        if r.code == 25:
            raise LinkError(f"{key}: the robot refuses {int(value)} {spec.setting.fw_unit} (error 25: outside what "
                            "its firmware accepts; it was built from another robot file: pass that one as --robot)")
        if r.code == 26:
            raise LinkError(f"{key}: the robot's firmware has no such setting (error 26: fixed at build; "
                            "regenerate and reflash: omnigen flash)")
        raise LinkError(f"{key}: `{verb} {spec.id} {int(value)}` refused by the robot: {protocol.describe(r.reply)}")

    def reset_settings(self) -> None:
        """`defaults`: every setting back to the values the firmware was built with."""
        self.command("defaults")

    def wait_settings_stored(self, timeout_s: float = SETTINGS_WRITE_S) -> dict:
        """The status once the settings are no longer being written (`stg` other than `wr`): with
        a change, `stg=ee`. A robot still writing after `timeout_s` is a LinkError saying why."""
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.status()
            if st["stg"] != "wr":
                return st
            if time.monotonic() > deadline:
                why = (" (a stored schedule runs: the EEPROM is written after it; stop it with `omnigen stop`)"
                       if st["mode"] in ("run", "pause", "abort") else "")
                raise LinkError(f"{self.where}: the robot did not store its settings within {timeout_s:g} s "
                                f"(still stg=wr{why}; the new values are in force until the next reset, "
                                "run the command again to store them)")
            time.sleep(0.05)

    # -- upload --
    def upload(self, image: bytes, progress=None, name: str = "schedule", replace: bool = False) -> dict:
        """Send a schedule image into the robot's EEPROM; returns the status once it is in
        force. progress(bytes_acknowledged, total) is called after every chunk. replace: drop
        the schedule in force first when both do not fit."""
        check_upload_image(image, name, self.version)
        r = self.request(load_line(image))
        if r.code == 46 and replace:
            self.command("forget")
            self._wait_saved(name, want=None)
            r = self.request(load_line(image))
        if not r.ok:
            hint = (" (the EEPROM keeps the schedule in force until the new one is checked, and both do "
                    "not fit: upload with --replace to drop it first)") if r.code == 46 else ""
            raise LinkError(f"{name}: `load` refused by the robot: {protocol.describe(r.reply)}{hint}")
        for off, line in data_lines(image):
            for attempt in range(RETRIES + 1):
                try:
                    r = self.request(line, CHUNK_TIMEOUT_S)
                except LinkError as e:
                    if attempt == RETRIES or "went away" in str(e):
                        raise
                    continue            # a lost reply: the firmware acknowledges a repeat
                if r.ok:
                    break
                if r.code in LINE_KIND and attempt < RETRIES:
                    continue            # garbled on the way: nothing was executed
                raise LinkError(f"{name}: chunk at byte {off} refused by the robot: {protocol.describe(r.reply)}")
            if progress:
                progress(min(len(image), off + CHUNK_BYTES), len(image))
        return self._wait_saved(name, want=sched.image_crc(image), image_bytes=len(image))

    def _wait_saved(self, name: str, want: int | None, image_bytes: int = 0) -> dict:
        """Status until the upload (or `forget`) is in force; the last bytes, the read-back and
        the pointer switch take a few EEPROM-write times more."""
        wait_s = 3.0 + 2 * (CHUNK_BYTES * 2 + store.POINTER.size) * EEPROM_BYTE_S + image_bytes * 0.0005
        deadline = time.monotonic() + wait_s
        while True:
            st = self.status()
            if want is None and st["up"] != "save":
                return st
            if want is not None and st["up"] == "done":
                if st["src"] != "stored" or st["scrc"] != want:
                    raise LinkError(f"{name}: the robot reports src={st['src']} scrc={st['scrc']:04X} after "
                                    f"the upload (expected src=stored scrc={want:04X})")
                return st
            if want is not None and st["up"] == "idle":
                raise LinkError(f"{name}: the robot reports no upload since its reset (up=idle; it reset during "
                                "the upload, check its power, or the device on the port is not the omnigen "
                                "firmware): upload again")
            if want is not None and st["up"] != "save":
                raise LinkError(f"{name}: the robot abandoned the upload (up={st['up']}; the EEPROM "
                                "read-back did not match: the previous schedule stays in force)")
            if time.monotonic() > deadline:
                raise LinkError(f"{name}: the robot did not finish saving within {wait_s:.1f} s (still "
                                "up=save; check the link and try again)")
            time.sleep(0.05)


def check_upload_image(image: bytes, name: str, version: dict | None = None) -> None:
    """A schedule image this firmware would accept (format, size, identity), else a UserError
    saying why (nothing sent)."""
    status = sched.check_format(image)
    if status != sched.STATUS_OK:
        what = {sched.STATUS_VERSION: "not an omnigen schedule image of this format (magic, version or "
                                      "sizes)",
                sched.STATUS_SIZE: "its header sizes disagree with the file size",
                sched.STATUS_CRC: "its CRC does not match (a damaged file)"}[status]
        raise UserError(f"{name}: {what} (got {len(image)} bytes; expected a file written by "
                        "`omnigen schedule --out DIR`: DIR/schedule.bin)")
    if len(image) > store.AREA_BYTES:
        raise UserError(f"{name}: {len(image)} bytes, the EEPROM's schedule area holds {store.AREA_BYTES} "
                        "(expected a shorter path, or a larger --tolerance-mm for fewer segments)")
    if version is None:
        return
    # the firmware reads formats 2 up to the one it reports; format 3 only adds the REPEAT record
    fw_format = int(version.get("sched", -1))
    if not sched.FORMAT_PLAIN <= image[2] <= fw_format:
        raise UserError(f"{name}: schedule format {image[2]}, the robot's firmware reads formats "
                        f"{sched.FORMAT_PLAIN}..{version.get('sched')} (build and flash the firmware with this "
                        "omnigen)")
    h = sched.header(image)
    if h.plan_hash.hex().upper() != str(version.get("id", "")).upper():
        raise UserError(f"{name}: planned for robot {h.name!r} (plan id {h.plan_hash.hex().upper()}), but the "
                        f"robot runs firmware for {version.get('robot')!r} (plan id {version.get('id')}): plan "
                        "it with that robot's file (`omnigen schedule --robot FILE`)")


# --timeout-s, the wait for one reply: a robot answers within milliseconds (the longest, a chunk
# behind the EEPROM queue, ~0.3 s), so a day is far beyond any reply; it keeps every deadline and
# the port's read timeout a finite number the OS takes (1e300 s overflows select()).
REPLY_TIMEOUT_MAX_S = 24 * 3600.0


def check_timeout_s(timeout_s: float) -> None:
    """--timeout-s, before the port opens: finite, positive, at most a day."""
    if not (math.isfinite(timeout_s) and 0 < timeout_s <= REPLY_TIMEOUT_MAX_S):
        what = ("not a number" if math.isnan(timeout_s) else "not positive" if timeout_s <= 0
                else "not finite" if math.isinf(timeout_s) else "above a day")
        raise UserError(f"--timeout-s: {what} (got {timeout_s:g}; expected the seconds to wait for each reply, "
                        f"more than 0 and at most {REPLY_TIMEOUT_MAX_S:g} (a day), e.g. 1)")


def check_baud(baud: int) -> None:
    """--baud, before the port opens: one of the rates the firmware runs at (any other never
    reaches it; a huge one the OS cannot even set)."""
    if baud not in protocol.BAUD_RATES:
        rates = ", ".join(map(str, protocol.BAUD_RATES))
        what = "not positive" if baud <= 0 else "not a rate the omnigen firmware runs at"
        raise UserError(f"--baud: {what} (got {baud}; expected the robot file's mcu.baud, one of {rates}; "
                        f"default {protocol.DEFAULT_BAUD})")


def open_link(port: str, baud: int, timeout_s: float, robot=None, first: bytes = b"") -> "Link":
    """The link to `robot` (a loaded robot file, or None when unknown). A board whose port's
    opening resets it (an Arduino Mega: open_port) is given its boot time when the open may have
    reset it, and the user is told on stderr, since a run in progress ended."""
    from ..model.boards import board_for
    check_timeout_s(timeout_s)
    check_baud(baud)
    board = board_for(robot.mcu.part) if robot is not None else None
    resets = board is not None and board.resets_on_open
    try:
        link = Link(port, baud, timeout_s, first=first, boot_s=board.boot_s if resets else 0.0)
    except LinkError as e:
        text = str(e)
        if robot is None and "no answer to `sync`" in text and text.endswith(")"):
            # the robot unknown: it may be a board that was reset by this open and is still booting
            raise LinkError(text[:-1] + "; an Arduino Mega resets when its port is first opened: pass its robot "
                            "file as --robot, so that the link waits for it to boot)") from None
        raise
    if resets and link.may_have_reset:
        print(f"note: --port {port}: opening it raised DTR, which resets the {board.title}: the firmware "
              "restarted (motors stopped, servos straight ahead, a run in progress ended); omnigen leaves the "
              "port with DTR held and HUPCL off, so later opens do not reset it until the board is plugged in "
              "again", file=sys.stderr)
    return link


def check_identity(version: dict, robot) -> str | None:
    """None when the firmware is for this robot file's parameters, else what differs (one line)."""
    want = identity.plan_id(robot)
    if str(version.get("id", "")).upper() == want and version.get("robot") == robot.name:
        return None
    return (f"the robot runs firmware for {version.get('robot')!r} (plan id {version.get('id')}), the robot "
            f"file {robot.path} describes {robot.name!r} (plan id {want})")


# ---- a session cut short: signals, the stop on the way out ------------------------------------------------------------------------------------------
class Hangup(Exception):
    """The terminal closed (SIGHUP) or the process was asked to end (SIGTERM): raised where the
    program is, so that its clean-up (stopping the robot) runs as for Ctrl-C."""

    @property
    def status(self) -> int:
        return 128 + int(self.args[0])


def _raise_hangup(signum, frame):
    raise Hangup(signum)


@contextlib.contextmanager
def hangup_raises():
    """SIGHUP and SIGTERM raise Hangup inside (their default would end the process at once,
    leaving the robot driving until its deadman)."""
    old = {s: signal.signal(s, _raise_hangup) for s in (signal.SIGHUP, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def safe_stop(link) -> None:
    """On the way out, whatever went wrong: stop the robot if the link still works."""
    try:
        link.stop()
    except (LinkError, OSError):
        pass


def run_stopping(link, body, interrupted: str = "", say=print, stop_after: bool = True):
    """body()'s value, the robot stopped if Ctrl-C, SIGHUP or SIGTERM cut it short (`interrupted`
    said for Ctrl-C) and, with stop_after, on any way out of it (an error too). Cut short: the
    exit status, 130 for Ctrl-C, 128 + the signal for a hangup."""
    try:
        with hangup_raises():
            return body()
    except KeyboardInterrupt:
        safe_stop(link)
        if interrupted:
            say(interrupted)
        return 130
    except Hangup as e:
        safe_stop(link)
        return e.status
    finally:
        if stop_after:
            safe_stop(link)
