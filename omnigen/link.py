"""The host end of the robot's serial link (pyserial): request/response, status decoding,
telemetry and schedule upload (docs/link.md, docs/protocol.md).

Every line sent gets exactly one reply, `ok` or `error:N` (after its `status`/`version` line
when it has one); `tlm` telemetry lines may arrive between them at any time and are queued
apart. Upload lines: `load V N CRC`, then `data OFF HEX CRC` chunks in order (see
`load_line`, `data_line`); the firmware answers a chunk once its bytes are queued for the
EEPROM, which is the flow control. Also here: the EEPROM layout of firmware/store.h, so tests
(and people) can build and read EEPROM images.
"""
from __future__ import annotations

import collections
import errno
import struct
import time
from dataclasses import dataclass

from . import protocol, schedule
from .errors import UserError

# ---- EEPROM layout (firmware/store.h; a test compares) -------------------------------------------
EEPROM_BYTES = 4096
STORE_FORMAT_VERSION = 1
POINTER = struct.Struct("<2sBBBBHHH")   # 'OP', version, seq, slot, 0, image bytes, image CRC, record CRC
POINTER_COPIES = (0x000, 0x010)
SLOT_BASES = (0x040, 0x040 + 2016)
SLOT_BYTES = 2016

CHUNK_BYTES = protocol.DATA_MAX_BYTES
REPLY_TIMEOUT_S = 1.0
CHUNK_TIMEOUT_S = 2.0        # a chunk is answered once the EEPROM queue has room (<= ~0.3 s)
RETRIES = 3
EEPROM_BYTE_S = 0.0085       # ATmega128 EEPROM write time per byte (datasheet, typical)


def crc16(data: bytes) -> int:
    return schedule.crc16(data)


def load_line(image: bytes, version: int | None = None) -> str:
    """`load V N CRC` for an image (V: the image's own format byte unless given)."""
    v = image[2] if version is None and len(image) > 2 else (version or 0)
    return f"load {v} {len(image)} {crc16(image):04X}"


def data_line(offset: int, data: bytes) -> str:
    """`data OFF HEX CRC`: the CRC covers the offset (2 bytes, little-endian) and the bytes."""
    return f"data {offset} {data.hex().upper()} {crc16(struct.pack('<H', offset) + data):04X}"


def data_lines(image: bytes, chunk: int = CHUNK_BYTES) -> list[tuple[int, str]]:
    return [(off, data_line(off, image[off:off + chunk])) for off in range(0, len(image), chunk)]


def pointer_record(seq: int, slot: int, image: bytes) -> bytes:
    body = POINTER.pack(b"OP", STORE_FORMAT_VERSION, seq & 0xFF, slot, 0, len(image), crc16(image), 0)[:-2]
    return body + struct.pack("<H", crc16(body))


def eeprom_image(image: bytes, slot: int = 0, copy: int = 0, seq: int = 1,
                 base: bytes | None = None) -> bytes:
    """A 4096-byte EEPROM holding `image` in `slot`, named by pointer copy `copy` (on top of
    `base`, default erased 0xFF): what a finished upload leaves."""
    if len(image) > SLOT_BYTES:
        raise ValueError(f"{len(image)}-byte image exceeds a {SLOT_BYTES}-byte slot")
    ee = bytearray(base if base is not None else b"\xff" * EEPROM_BYTES)
    ee[SLOT_BASES[slot]:SLOT_BASES[slot] + len(image)] = image
    rec = pointer_record(seq, slot, image)
    ee[POINTER_COPIES[copy]:POINTER_COPIES[copy] + len(rec)] = rec
    return bytes(ee)


@dataclass(frozen=True)
class Stored:
    copy: int
    seq: int
    slot: int
    image: bytes


def stored_schedule(ee: bytes) -> Stored | None:
    """What firmware/store.c's store_init puts in force: the newest valid pointer copy whose
    slot holds a valid image, else the other one, else None (the built-in schedule)."""
    recs = {}
    for copy, at in enumerate(POINTER_COPIES):
        raw = ee[at:at + POINTER.size]
        magic, version, seq, slot, _, size, _, crc = POINTER.unpack(raw)
        if (magic == b"OP" and version == STORE_FORMAT_VERSION and slot <= 1 and 26 <= size <= SLOT_BYTES
                and crc == crc16(raw[:-2])):
            recs[copy] = Stored(copy, seq, slot, bytes(ee[SLOT_BASES[slot]:SLOT_BASES[slot] + size]))
    # sequence numbers wrap: copy 1 goes first when it is 1..127 ahead of copy 0
    first = 1 if 1 in recs and (0 not in recs or (recs[1].seq - recs[0].seq) % 256 in range(1, 128)) else 0
    order = [recs[c] for c in (first, 1 - first) if c in recs]
    for r in order:
        if schedule.check_image(r.image) == schedule.STATUS_OK:
            return r
    return None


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
    return line == "ok" or (line.startswith("error:") and line[6:].isdigit())


class Link:
    """An open serial link to the robot, synchronised (a `version` exchange) on open."""

    def __init__(self, port: str, baud: int = protocol.DEFAULT_BAUD, timeout_s: float = REPLY_TIMEOUT_S):
        import serial
        self.port_name, self.baud, self.timeout_s = port, baud, timeout_s
        self.telemetry: collections.deque = collections.deque(maxlen=10000)
        self.noise: list[str] = []
        self._buf = bytearray()
        where = f"--port {port} at {baud} baud"
        try:
            self.ser = serial.Serial(port, baud, timeout=0.05, write_timeout=2.0, exclusive=True)
        except serial.SerialException as e:
            code = e.errno if isinstance(e.errno, int) else None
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
            raise LinkError(f"{where}: cannot open the port (got {text}; check the port name and the "
                            "adapter)") from None
        try:
            self.version = self._sync()
        except BaseException:
            self.ser.close()
            raise

    # -- plumbing --
    def close(self) -> None:
        self.ser.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _write(self, line: str) -> None:
        import serial
        try:
            self.ser.write(line.encode("ascii") + b"\n")
        except serial.SerialTimeoutException:
            raise LinkError(f"--port {self.port_name} at {self.baud} baud: writing `{line}` timed out "
                            "(check the cable and that the robot is powered)") from None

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
            self._buf += self.ser.read(max(1, self.ser.in_waiting))

    def _silent(self, what: str, timeout_s: float) -> LinkError:
        got = f"got garbled bytes {self.noise[-1][:40]!r}" if self.noise else "got nothing"
        return LinkError(f"--port {self.port_name} at {self.baud} baud: no answer to `{what}` within "
                         f"{timeout_s:g} s ({got}; check that the robot is powered and runs the omnigen "
                         "firmware, that TX and RX are crossed, and that --baud equals mcu.baud of the robot file)")

    def _sync(self) -> dict:
        """End whatever half line the firmware holds, then `version` until its answer comes."""
        self.ser.reset_input_buffer()
        self._write("")
        for _ in range(2):
            self._write("version")
            deadline = time.monotonic() + self.timeout_s
            version = None
            while (line := self._readline(deadline)) is not None:
                if line.startswith("version "):
                    try:
                        version = protocol.parse_fields(line, "version")
                    except ValueError:
                        self.noise.append(line)
                elif line.startswith("tlm "):
                    continue
                elif version is not None and _is_reply(line):
                    return version
                elif not _is_reply(line):
                    self.noise.append(line)
        raise self._silent("version", 2 * self.timeout_s)

    def request(self, line: str, timeout_s: float | None = None) -> Reply:
        """Send one line and collect everything up to its reply (telemetry set aside)."""
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        self._write(line)
        deadline = time.monotonic() + timeout_s
        lines = []
        while (got := self._readline(deadline)) is not None:
            if got.startswith("tlm "):
                self.telemetry.append((time.monotonic(), got))
            elif _is_reply(got):
                return Reply(lines, got)
            else:
                lines.append(got)
        raise self._silent(line, timeout_s)

    def command(self, line: str, timeout_s: float | None = None) -> Reply:
        """request(), and a refusal becomes a LinkError naming the code and its meaning."""
        r = self.request(line, timeout_s)
        if not r.ok:
            raise LinkError(f"`{line}`: refused by the robot: {protocol.describe(r.reply)}")
        return r

    def status(self) -> dict:
        r = self.command("?")
        for line in r.lines:
            if line.startswith("status "):
                return protocol.parse_status(line)
        raise LinkError(f"`?`: no status line in the answer (got {r.lines!r}; expected `status t=...`)")

    def read_telemetry(self, timeout_s: float) -> tuple[float, str] | None:
        """The next queued or arriving `tlm` line (host time, text), or None."""
        if self.telemetry:
            return self.telemetry.popleft()
        deadline = time.monotonic() + timeout_s
        while (got := self._readline(deadline)) is not None:
            if got.startswith("tlm "):
                return time.monotonic(), got
            self.noise.append(got)
        return None

    # -- upload --
    def upload(self, image: bytes, progress=None, name: str = "schedule") -> dict:
        """Send a schedule image into the robot's EEPROM; returns the status once it is in
        force. progress(bytes_acknowledged, total) is called after every chunk."""
        check_upload_image(image, name, int(self.version["sched"]))
        self.command(load_line(image))
        done = 0
        for off, line in data_lines(image):
            for attempt in range(RETRIES + 1):
                try:
                    r = self.request(line, CHUNK_TIMEOUT_S)
                except LinkError:
                    if attempt == RETRIES:
                        raise
                    continue            # a lost reply: the firmware acknowledges a repeat
                if r.ok:
                    break
                if r.code == 17 and attempt < RETRIES:
                    continue            # garbled on the way
                raise LinkError(f"{name}: chunk at byte {off} refused by the robot: {protocol.describe(r.reply)}")
            done = min(len(image), off + CHUNK_BYTES)
            if progress:
                progress(done, len(image))
        # The last bytes, the read-back, the open and the pointer switch take a few
        # EEPROM-write times more.
        wait_s = 3.0 + 2 * (CHUNK_BYTES * 2 + POINTER.size) * EEPROM_BYTE_S + len(image) * 0.0005
        deadline = time.monotonic() + wait_s
        want = struct.unpack_from("<H", image, len(image) - 2)[0]
        while True:
            st = self.status()
            if st["up"] == "done":
                if st["src"] != "stored" or st["scrc"] != want:
                    raise LinkError(f"{name}: the robot reports src={st['src']} scrc={st['scrc']:04X} after "
                                    f"the upload (expected src=stored scrc={want:04X})")
                return st
            if st["up"] != "save":
                raise LinkError(f"{name}: the robot abandoned the upload (up={st['up']}; the EEPROM "
                                "read-back did not match: the previous schedule stays in force)")
            if time.monotonic() > deadline:
                raise LinkError(f"{name}: the robot did not finish saving within {wait_s:.1f} s after the "
                                "last chunk (still up=save; check the link and try again)")
            time.sleep(0.05)


def check_upload_image(image: bytes, name: str, firmware_version: int | None = None) -> None:
    """A schedule image the firmware would accept, else a UserError saying why (nothing sent)."""
    status = schedule.check_image(image)
    if status != schedule.STATUS_OK:
        what = {schedule.STATUS_VERSION: "not an omnigen schedule image of this format (magic, version or "
                                         "segment size)",
                schedule.STATUS_SIZE: "its header length disagrees with the file size",
                schedule.STATUS_CRC: "its CRC does not match (a damaged file)"}[status]
        raise UserError(f"{name}: {what} (got {len(image)} bytes; expected a file written by "
                        "`omnigen schedule --out DIR`: DIR/schedule.bin)")
    if firmware_version is not None and image[2] != firmware_version:
        raise UserError(f"{name}: schedule format {image[2]}, the robot's firmware reads format "
                        f"{firmware_version} (regenerate it with the omnigen that built the firmware)")
    if len(image) > SLOT_BYTES:
        raise UserError(f"{name}: {len(image)} bytes, an EEPROM slot holds {SLOT_BYTES} (expected a shorter "
                        "path, or a larger --tolerance-mm for fewer segments)")
