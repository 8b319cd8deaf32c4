"""Schedule formats 2 and 3 and the executor: the Python twin of firmware/core/sched.c.

Bit-exact with the C, function for function (same names, same integer arithmetic), so a
schedule can be stepped on the host exactly as the firmware steps it. The format
(docs/schedule.md):

- header, HEADER_BYTES: magic "OS", version, sizes, the planned acceleration, length, duration,
  the limits it was planned for, the plan hash of the robot parameters and the robot's name;
- segments, SEGMENT_BYTES each: flags (kind ARC or CRAB, REVERSE, COARSE, CUSP), settle ticks,
  length, speed (the step it ramps to), a (ARC: kappa0_q32; CRAB: phi in 0.01 deg), b (ARC slope);
- CRC-16/CCITT-FALSE of everything before it.

Format 3 adds the REPEAT record (kind 2): the P segments before it (its period, ending with a
cusp) driven K more times. An image without one is written as format 2, byte for byte what it
was before the record existed; the firmware reads both.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

from .bytes import crc16
from .fixmul import fixmul_u32_u16_shr16

FORMAT_VERSION = 3                         # the newest format: what the firmware reports
FORMAT_PLAIN = 2                           # an image without REPEAT records
MAGIC = b"OS"
# The image's header and segment record, little-endian: (field, struct format, what it holds),
# in order. The firmware's offsets (core/sched_format.h, SCHED_AT_*) and docs/schedule.md's
# tables are generated from these.
HEADER_FIELDS = (
    ("magic", "2s", 'magic `"OS"`'),
    ("version", "B", "format version: 2 (`SCHED_FORMAT_PLAIN`), or 3 (`SCHED_FORMAT_VERSION`) when REPEAT "
                     "records are among the records"),
    ("header_bytes", "B", "header size (64)"),
    ("segment_bytes", "B", "segment record size (14)"),
    ("reserved", "B", "reserved, 0"),
    ("count", "H", "record count N ≥ 1 (segments, and REPEAT records in format 3)"),
    ("image_bytes", "H", "image size in bytes = 64 + 14·N + 2 (≤ 65535), CRC included"),
    ("accel", "H", "the planned acceleration: step_q16 change per tick (≤ this firmware's `drive.accel_mm_s2`)"),
    ("length", "I", "total length driven (a REPEAT's passes included), mm·2⁸ (16.7 km)"),
    ("ticks", "I", "planned duration in ticks, no obstacle holds (informative)"),
    ("max_speed", "H", "`drive.max_speed_mm_s` it was planned for (informative)"),
    ("max_wheel", "H", "`motor.max_wheel_speed_mm_s` it was planned for (informative)"),
    ("plan_hash", "8s", "the plan hash of the robot parameters (docs/link.md, \"Schedule identity\")"),
    ("name", "32s", "the robot's name, NUL-padded (informative)"),
)
SEGMENT_FIELDS = (
    ("flags", "B", "flags: bits 0–1 kind (0 arc, 1 crab, 2 REPEAT), 0x04 reverse, 0x08 coarse unit, 0x10 cusp "
                   "at its end, 0x20 heading (crab only: `b` holds the plan's heading); other bits 0"),
    ("settle", "B", "settle: ticks the servos get at the cusp (≥ 1 with a cusp)"),
    ("length", "H", "`length_u`: length in the segment's unit (coarse 1/16 mm, else 1/256 mm); REPEAT: the period"),
    ("step", "H", "`step_q12`: the speed it ramps to, mm per tick ·2¹²; REPEAT: the passes more"),
    ("a", "i", "arc: `kappa0_q32`, κ·2³² at the start (+ half a unit of slope, below); crab: φ in 0.01°"),
    ("b", "i", "arc: `slope`, κ_q32 increment per unit ·2¹⁶; crab: with the heading flag the plan's chassis heading "
               "in 0.01° from the schedule's start (counter-clockwise, not wrapped), else 0 (unknown)"),
)
# What each segment field may hold (docs/schedule.md's range column).
SEGMENT_RANGES = {"length": "1 … 65535", "step": "1 … 32767 (0.0122 … 399.99 mm/s)", "a": "\\|κ\\| ≤ 0.25 /mm",
                  "b": "int32 (crab without the heading flag: 0)"}
HEADER = struct.Struct("<" + "".join(f for _, f, _ in HEADER_FIELDS))
HEADER_BYTES = HEADER.size                 # 64
SEGMENT = struct.Struct("<" + "".join(f for _, f, _ in SEGMENT_FIELDS))
SEGMENT_BYTES = SEGMENT.size               # 14
CRC_BYTES = 2
MIN_BYTES = HEADER_BYTES + SEGMENT_BYTES + CRC_BYTES
MAX_IMAGE_BYTES = 0xFFFF
PLAN_HASH_BYTES = 8
NAME_BYTES = 32

KIND_MASK, KIND_ARC, KIND_CRAB, KIND_REPEAT = 0x03, 0x00, 0x01, 0x02
NO_REPEAT = 0xFFFF
FLAG_REVERSE, FLAG_COARSE, FLAG_CUSP = 0x04, 0x08, 0x10
FLAGS_KNOWN = 0x1F                         # what every firmware reads
# A crab's `b` is the plan's heading (0.01 deg from the schedule's start): read by a firmware
# with a gyro (its heading hold), which alone accepts the flag; without it b = 0, "unknown".
FLAG_HEADING = 0x20
FINE_SHIFT, COARSE_SHIFT = 8, 12           # length units: 1/256 mm, 1/16 mm
MAX_SEGMENT_U = 0xFFFF
STEP_Q12_MAX = 0x7FFF                      # 8 mm per tick
KAPPA_LIMIT_Q32 = 1 << 30                  # the format's |kappa|: 0.25 /mm

# sched_status_t
(STATUS_OK, STATUS_VERSION, STATUS_SIZE, STATUS_CRC, STATUS_FOREIGN, STATUS_LIMITS,
 STATUS_PENDING) = range(7)
STATUS_NAMES = ("SCHED_OK", "SCHED_ERR_VERSION", "SCHED_ERR_SIZE", "SCHED_ERR_CRC",
                "SCHED_ERR_FOREIGN", "SCHED_ERR_LIMITS", "SCHED_PENDING")
# sched_state_t
SETTLE, DRIVE, END = range(3)

U32 = 0xFFFFFFFF


# ---- the format as the firmware's header, generated from the constants above --------------------
FORMAT_H = "firmware/core/sched_format.h"     # committed: core/sched.h includes it
_C_TYPES = {"B": "u8", "H": "u16", "I": "u32", "i": "i32"}


def _offsets(fields) -> list[tuple[str, int, str, str]]:
    """(name, offset, type, doc) per field."""
    out, at = [], 0
    for name, fmt, doc in fields:
        n = struct.calcsize("<" + fmt)
        out.append((name, at, _C_TYPES.get(fmt, f"{n} bytes"), doc))
        at += n
    return out


def format_header() -> str:
    """firmware/core/sched_format.h: the image's format (versions, offsets, sizes, flags)."""
    def enum(prefix: str, fields, size_name: str, size: int, extra: list[str]) -> list[str]:
        rows = [f"    {prefix}{name.upper()} = {at}, /* {kind}: {doc} */" for name, at, kind, doc in _offsets(fields)]
        return ["enum {", *rows, f"    {size_name} = {size}{',' if extra else ''}", *extra, "};"]
    kinds = [("KIND_MASK", KIND_MASK), ("KIND_ARC", KIND_ARC), ("KIND_CRAB", KIND_CRAB), ("KIND_REPEAT", KIND_REPEAT),
             ("FLAG_REVERSE", FLAG_REVERSE), ("FLAG_COARSE", FLAG_COARSE), ("FLAG_CUSP", FLAG_CUSP),
             ("FLAGS_KNOWN", FLAGS_KNOWN), ("FLAG_HEADING", FLAG_HEADING)]
    lines = ["/* generated by omnigen from omnigen/twin/sched.py (make docs-schedule-format) — do not edit */",
             "#ifndef CORE_SCHED_FORMAT_H", "#define CORE_SCHED_FORMAT_H", "",
             f"#define SCHED_FORMAT_VERSION {FORMAT_VERSION} /* the newest format read; the version reply says it */",
             f"#define SCHED_FORMAT_PLAIN {FORMAT_PLAIN}   /* also read: no REPEAT record */",
             f"#define SCHED_MAGIC0 '{chr(MAGIC[0])}'", f"#define SCHED_MAGIC1 '{chr(MAGIC[1])}'", "",
             "/* Header (little-endian), SCHED_HEADER_BYTES: */",
             *enum("SCHED_AT_", HEADER_FIELDS, "SCHED_HEADER_BYTES", HEADER_BYTES, []),
             f"enum {{ SCHED_PLAN_HASH_BYTES = {PLAN_HASH_BYTES}, SCHED_NAME_BYTES = {NAME_BYTES} }};", "",
             "/* Segment record (SCHED_SEGMENT_BYTES; its meaning: core/sched.h): */",
             *enum("SCHED_AT_SEG_", SEGMENT_FIELDS, "SCHED_SEGMENT_BYTES", SEGMENT_BYTES,
                   [f"    SCHED_CRC_BYTES = {CRC_BYTES}"]),
             "enum {", *[f"    SCHED_{n} = 0x{v:02X}{',' if i < len(kinds) - 1 else ''}" for i, (n, v) in enumerate(kinds)],
             "};",
             f"enum {{ SCHED_FINE_SHIFT = {FINE_SHIFT}, SCHED_COARSE_SHIFT = {COARSE_SHIFT} }};",
             f"enum {{ SCHED_NO_REPEAT = 0x{NO_REPEAT:04X} }}; /* no record has this index */",
             "/* Smallest image: header, one segment, CRC. */",
             "enum { SCHED_MIN_BYTES = SCHED_HEADER_BYTES + SCHED_SEGMENT_BYTES + SCHED_CRC_BYTES };", "",
             "#endif", ""]
    return "\n".join(lines)


def write_format_header(path) -> bool:
    """Write the format header; True if the file changed."""
    from pathlib import Path
    path, text = Path(path), format_header()
    if path.is_file() and path.read_text(encoding="utf-8") == text:
        return False
    path.write_text(text, encoding="utf-8")
    return True


def _s32(v: int) -> int:
    v &= U32
    return v - (1 << 32) if v & 0x80000000 else v


# ---- segments ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Segment:
    """One segment record as the generator writes it."""
    length_u: int               # 1..65535 units (1/256 mm, or 1/16 mm when coarse)
    step_q12: int               # the speed it ramps to: mm per tick * 2^12 (1..32767)
    a: int = 0                  # ARC: kappa0_q32; CRAB: phi in 0.01 deg
    b: int = 0                  # ARC: slope (kappa_q32 per unit * 2^16); CRAB: the plan's heading
    kind: int = KIND_ARC
    reverse: bool = False
    coarse: bool = False
    cusp: bool = False          # stop at its end, settle, go on from rest
    settle: int = 0             # ticks of steering at the cusp
    heading: bool = False       # CRAB: b is the plan's heading, 0.01 deg from the start

    @property
    def flags(self) -> int:
        return (self.kind | (FLAG_REVERSE if self.reverse else 0) | (FLAG_COARSE if self.coarse else 0)
                | (FLAG_CUSP if self.cusp else 0) | (FLAG_HEADING if self.heading else 0))

    @property
    def shift(self) -> int:
        return COARSE_SHIFT if self.coarse else FINE_SHIFT

    @property
    def length_q16(self) -> int:
        return self.length_u << self.shift

    @property
    def length_mm(self) -> float:
        return self.length_q16 / 65536

    def pack(self) -> bytes:
        return SEGMENT.pack(self.flags, self.settle, self.length_u, self.step_q12, self.a, self.b)

    @property
    def is_repeat(self) -> bool:
        return self.kind == KIND_REPEAT

    @property
    def period(self) -> int:
        """REPEAT: the records it drives again."""
        return self.length_u

    @property
    def passes(self) -> int:
        """REPEAT: how many more times."""
        return self.step_q12

    @classmethod
    def unpack(cls, raw: bytes) -> "Segment":
        flags, settle, length_u, step, a, b = SEGMENT.unpack(raw)
        return cls(length_u, step, a, b, flags & KIND_MASK, bool(flags & FLAG_REVERSE),
                   bool(flags & FLAG_COARSE), bool(flags & FLAG_CUSP), settle, bool(flags & FLAG_HEADING))


def repeat(period: int, passes: int) -> Segment:
    """The REPEAT record: the `period` records before it driven `passes` more times."""
    return Segment(period, passes, 0, 0, KIND_REPEAT)


def expand(records) -> list[Segment]:
    """The segments a sequence of records drives, in order (the REPEATs' passes written out)."""
    out: list[Segment] = []
    since = 0                       # segments since the last REPEAT
    for r in records:
        if r.is_repeat:
            if not 0 < r.period <= since:
                raise FormatRangeError(f"a REPEAT of {r.period} records where {since} segments precede it")
            out.extend(out[-r.period:] * r.passes)
            since = 0
        else:
            out.append(r)
            since += 1
    return out


@dataclass
class Seg:
    """struct sched_seg: a segment decoded."""
    len_q16: int
    step_q16: int
    a: int
    b: int
    flags: int
    settle: int


def sched_decode(raw: bytes) -> Seg:
    flags, settle, length_u, step_q12, a, b = SEGMENT.unpack(raw)
    shift = COARSE_SHIFT if flags & FLAG_COARSE else FINE_SHIFT
    return Seg(length_u << shift, step_q12 << 4, a, b, flags, settle)


def sched_value_at(g: Seg, d: int) -> int:
    """ARC curvature (1/mm * 2^32) or CRAB angle at d (mm * 2^16) into the segment."""
    if g.flags & KIND_MASK != KIND_ARC:
        return g.a
    u = (d >> (COARSE_SHIFT if g.flags & FLAG_COARSE else FINE_SHIFT)) & 0xFFFF
    hi = (g.b >> 16) * u
    lo = ((g.b & 0xFFFF) * u) >> 16
    return _s32(g.a + hi + lo)


# ---- limits and the check ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Limits:
    """sched_limits_t: what the firmware allows whatever an image says."""
    plan_hash: bytes
    max_step_q16: int
    max_wheel_step_q16: int
    kappa_max_q32: int
    crab_max_cdeg: int
    accel_max_q16: int
    heading: bool = False       # a firmware with a gyro: a crab's heading flag is accepted


def wheel_step_q16(step_q16: int, ratios_q14) -> int:
    """The faster side's wheel step for a chassis step, as the firmware computes it."""
    return fixmul_u32_u16_shr16(step_q16 << 2, max(ratios_q14))


def sched_segment_ok(g: Seg, lim: Limits, ratio_at) -> bool:
    """ratio_at(kappa_q32) -> the two sides' speed ratios Q14 (kin_lookup's, omnigen.twin.kin)."""
    known = FLAGS_KNOWN | (FLAG_HEADING if lim.heading else 0)
    if (g.flags & ~known & 0xFF or g.len_q16 == 0 or g.step_q16 == 0 or g.step_q16 > lim.max_step_q16
            or (g.flags & FLAG_CUSP and g.settle == 0)):
        return False
    kind = g.flags & KIND_MASK
    if kind == KIND_ARC:
        if g.flags & FLAG_HEADING:
            return False
        end = sched_value_at(g, g.len_q16)
        if abs(g.a) > lim.kappa_max_q32 or abs(end) > lim.kappa_max_q32:
            return False
        return all(wheel_step_q16(g.step_q16, ratio_at(k)) <= lim.max_wheel_step_q16 for k in (g.a, end))
    if kind == KIND_CRAB:
        return (g.b == 0 or g.flags & FLAG_HEADING) and abs(g.a) <= lim.crab_max_cdeg and g.step_q16 <= lim.max_wheel_step_q16
    return False


def check(image: bytes, lim: Limits, ratio_at) -> int:
    """sched_check_begin + sched_check_step to the end: the status the firmware reaches (the
    first problem in byte order)."""
    size = len(image)
    if size < MIN_BYTES or size > MAX_IMAGE_BYTES or (size - HEADER_BYTES - CRC_BYTES) % SEGMENT_BYTES:
        return STATUS_SIZE
    count = (size - HEADER_BYTES - CRC_BYTES) // SEGMENT_BYTES
    expect = {0: MAGIC[0], 1: MAGIC[1], 3: HEADER_BYTES, 4: SEGMENT_BYTES, 5: 0}
    accel_over = False              # reported after the plan hash: foreign comes first
    for at in range(HEADER_BYTES):
        b = image[at]
        if at in expect and b != expect[at] or at == 2 and b not in (FORMAT_PLAIN, FORMAT_VERSION):
            return STATUS_VERSION
        if at == 7 and image[6] | b << 8 != count:
            return STATUS_SIZE
        if at == 9 and image[8] | b << 8 != size:
            return STATUS_SIZE
        if at == 11:
            accel_over = not 0 < (image[10] | b << 8) <= lim.accel_max_q16
        if 24 <= at < 32 and b != lim.plan_hash[at - 24]:
            return STATUS_FOREIGN
        if at == 31 and accel_over:
            return STATUS_LIMITS
    prev, plain = 0, 0
    for i in range(count):
        at = HEADER_BYTES + i * SEGMENT_BYTES
        g = sched_decode(image[at:at + SEGMENT_BYTES])
        if g.flags & KIND_MASK == KIND_REPEAT:
            period, passes = struct.unpack_from("<HH", image, at + 2)
            if (image[2] != FORMAT_VERSION or g.flags != KIND_REPEAT or g.settle or g.a or g.b or not period
                    or not passes or period > plain or not prev & FLAG_CUSP):
                return STATUS_LIMITS
            plain = 0
            continue
        plain += 1
        if not sched_segment_ok(g, lim, ratio_at):
            return STATUS_LIMITS
        mode = g.flags & (KIND_MASK | FLAG_REVERSE)
        if i > 0 and not prev & FLAG_CUSP and mode != prev & (KIND_MASK | FLAG_REVERSE):
            return STATUS_LIMITS
        prev = g.flags
    if crc16(image[:-CRC_BYTES]) != struct.unpack_from("<H", image, size - CRC_BYTES)[0]:
        return STATUS_CRC
    return STATUS_OK


# ---- the image --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Header:
    accel_q16: int
    length_q8: int
    ticks: int
    max_speed_mm_s: int
    max_wheel_mm_s: int
    plan_hash: bytes
    name: str
    count: int = 0
    image_bytes: int = 0


class FormatRangeError(ValueError):
    """A schedule the format cannot hold."""


def encode(segments, accel_q16: int, ticks: int, max_speed_mm_s: float, max_wheel_mm_s: float,
           plan_hash: bytes, name: str) -> bytes:
    """Header, segments, CRC. Raises FormatRangeError for what the format cannot hold."""
    segments = list(segments)
    if not segments:
        raise FormatRangeError("no segments")
    driven = expand(segments)
    compact = len(driven) != len(segments) or any(r.is_repeat for r in segments)
    size = HEADER_BYTES + SEGMENT_BYTES * len(segments) + CRC_BYTES
    if size > MAX_IMAGE_BYTES:
        raise FormatRangeError(f"{len(segments)} segments make a {size}-byte image (the format holds "
                               f"<= {MAX_IMAGE_BYTES} bytes)")
    length_q8 = sum(seg.length_q16 >> 8 for seg in driven)
    if length_q8 > U32:
        raise FormatRangeError(f"length {length_q8 / 256:.0f} mm beyond the format's {U32 / 256:.0f} mm")
    if not 0 < accel_q16 <= 0xFFFF:
        raise FormatRangeError(f"acceleration step {accel_q16} outside 1..65535")
    name_b = name.encode("ascii")[:NAME_BYTES]
    body = bytearray(HEADER.pack(MAGIC, FORMAT_VERSION if compact else FORMAT_PLAIN, HEADER_BYTES, SEGMENT_BYTES, 0, len(segments), size,
                                 accel_q16, length_q8, min(ticks, U32), min(int(round(max_speed_mm_s)), 0xFFFF),
                                 min(int(round(max_wheel_mm_s)), 0xFFFF), bytes(plan_hash),
                                 name_b.ljust(NAME_BYTES, b"\0")))
    for i, seg in enumerate(segments):
        if seg.is_repeat:
            if not 1 <= seg.passes <= 0xFFFF or not segments[i - 1].cusp:
                raise FormatRangeError(f"a REPEAT of {seg.passes} passes after a segment with no cusp")
            body += seg.pack()
            continue
        if not 1 <= seg.length_u <= MAX_SEGMENT_U:
            raise FormatRangeError(f"segment length {seg.length_u} units out of 1..{MAX_SEGMENT_U}")
        if not 1 <= seg.step_q12 <= STEP_Q12_MAX:
            raise FormatRangeError(f"speed {seg.step_q12 / 4096 * 50:.1f} mm/s out of the format's "
                                   f"{50 / 4096:.4f}..{STEP_Q12_MAX / 4096 * 50:.1f} mm/s")
        if not -(1 << 31) <= seg.b < (1 << 31) or not -(1 << 31) <= seg.a < (1 << 31):
            raise FormatRangeError("a segment field does not fit int32")
        if seg.heading and seg.kind != KIND_CRAB:
            raise FormatRangeError("the heading flag on a segment that is not a crab")
        if seg.kind == KIND_ARC:
            end = sched_value_at(sched_decode(seg.pack()), seg.length_q16)
            for k in (seg.a, end):
                if abs(k) > KAPPA_LIMIT_Q32:
                    raise FormatRangeError(f"curvature {k / 2**32:.4g} /mm beyond the format's "
                                           f"±{KAPPA_LIMIT_Q32 / 2**32:g} /mm")
        body += seg.pack()
    body += struct.pack("<H", crc16(body))
    return bytes(body)


def header(image: bytes) -> Header:
    (_, _, _, _, _, count, size, accel, length_q8, ticks, vmax, wmax, plan_hash,
     name) = HEADER.unpack_from(image, 0)
    return Header(accel, length_q8, ticks, vmax, wmax, bytes(plan_hash),
                  name.rstrip(b"\0").decode("ascii", "replace"), count, size)


def check_format(image: bytes) -> int:
    """What needs no robot: the version, the sizes and the CRC (STATUS_OK or the first failure)."""
    size = len(image)
    if size < MIN_BYTES or size > MAX_IMAGE_BYTES or (size - HEADER_BYTES - CRC_BYTES) % SEGMENT_BYTES:
        return STATUS_SIZE if size < 6 or image[:2] == MAGIC else STATUS_VERSION
    if image[:2] != MAGIC or image[2] not in (FORMAT_PLAIN, FORMAT_VERSION) or image[3] != HEADER_BYTES or image[4] != SEGMENT_BYTES:
        return STATUS_VERSION
    h = header(image)
    if h.count != (size - HEADER_BYTES - CRC_BYTES) // SEGMENT_BYTES or h.image_bytes != size:
        return STATUS_SIZE
    if crc16(image[:-CRC_BYTES]) != struct.unpack_from("<H", image, size - CRC_BYTES)[0]:
        return STATUS_CRC
    return STATUS_OK


def segments(image: bytes) -> list[Segment]:
    """The image's records (a REPEAT among them in format 3; expand() gives what is driven)."""
    count = header(image).count
    return [Segment.unpack(image[HEADER_BYTES + i * SEGMENT_BYTES:HEADER_BYTES + (i + 1) * SEGMENT_BYTES])
            for i in range(count)]


def image_crc(image: bytes) -> int:
    return struct.unpack_from("<H", image, len(image) - CRC_BYTES)[0]


# ---- the executor ------------------------------------------------------------------------------------
@dataclass
class Out:
    """sched_out_t"""
    ds_q16: int = 0
    a: int = 0
    flags: int = 0


class Sched:
    """sched_t and its functions, over an image already checked."""

    def __init__(self, image: bytes):
        self.image = bytes(image)
        self.count = header(self.image).count
        self.accel_q16 = header(self.image).accel_q16
        self.start(0)

    def _record_at(self, rec: int) -> int:
        return HEADER_BYTES + rec * SEGMENT_BYTES

    def _resolve(self) -> None:
        """cursor_resolve: the cursor onto the next segment's record (past or back over REPEATs)."""
        while self.rec < self.count and self.image[self._record_at(self.rec)] & KIND_MASK == KIND_REPEAT:
            period, passes = struct.unpack_from("<HH", self.image, self._record_at(self.rec) + 2)
            if self.rep_at != self.rec:
                self.rep_at, self.rep_left = self.rec, passes
            if self.rep_left:
                self.rep_left -= 1
                self.rec = (self.rec - period) & 0xFFFF
            else:
                self.rep_at = NO_REPEAT
                self.rec += 1

    def _read_next(self) -> Seg:
        at = self._record_at(self.rec)
        g = sched_decode(self.image[at:at + SEGMENT_BYTES])
        self.rec += 1
        self._resolve()
        return g

    def has_next(self) -> bool:
        return self.nxt is not None or self.rec < self.count

    def prefetch(self) -> int:
        """sched_prefetch: 1 if it decoded the next segment."""
        if self.nxt is not None or self.state == END or self.rec >= self.count:
            return 0
        self.nxt = self._read_next()
        return 1

    def start(self, settle_ticks: int) -> None:
        self.index = 0
        self.pos_q16 = self.lead_q16 = self.step_q16 = self.done_q8 = 0
        self.nxt = None
        self.rec, self.rep_at, self.rep_left = 0, NO_REPEAT, 0
        self.seg = self._read_next()
        self.settle = settle_ticks
        self.state = SETTLE if settle_ticks else DRIVE

    def hold(self) -> None:
        self.step_q16 = 0

    def position_q8(self) -> int:
        return (self.done_q8 + (self.pos_q16 >> 8)) & U32

    def _enter_next(self) -> None:
        self.done_q8 += self.seg.len_q16 >> 8
        self.seg = self.nxt if self.nxt is not None else self._read_next()
        self.nxt = None
        self.index = (self.index + 1) & 0xFFFF

    def _chain_ends(self) -> bool:
        return bool(self.seg.flags & FLAG_CUSP) or not self.has_next()

    def _lead_value(self, at: int) -> int:
        if at < self.seg.len_q16:
            return sched_value_at(self.seg, at)
        if self._chain_ends():
            return sched_value_at(self.seg, self.seg.len_q16)
        if self.nxt is None:
            self.nxt = self._read_next()
        return sched_value_at(self.nxt, min(at - self.seg.len_q16, self.nxt.len_q16))

    def tick(self, lead_q8: int) -> tuple[int, Out]:
        """sched_tick: (state, out)."""
        out = Out(0, 0, self.seg.flags)
        if self.state == END:
            out.a = sched_value_at(self.seg, self.seg.len_q16)
            return END, out
        if self.state == SETTLE:
            out.a = sched_value_at(self.seg, 0)
            self.settle -= 1
            if self.settle == 0:
                self.state = DRIVE
            return self.state, out
        step, target, accel = self.step_q16, self.seg.step_q16, self.accel_q16
        if step < target:
            step = step + accel if target - step > accel else target
        else:
            step = step - accel if step - target > accel else target
        self.step_q16 = step
        at = self.pos_q16 + fixmul_u32_u16_shr16(step << 8, lead_q8)
        at = max(at, self.lead_q16)
        self.lead_q16 = at
        out.a = self._lead_value(at)
        if step < self.seg.len_q16 - self.pos_q16:
            self.pos_q16 += step
            out.ds_q16 = step
            return DRIVE, out
        left = step
        while True:
            room = self.seg.len_q16 - self.pos_q16
            if left < room:
                self.pos_q16 += left
                break
            if self._chain_ends():
                out.ds_q16 = step - left + room
                self.pos_q16 = self.seg.len_q16
                if not self.has_next():
                    self.state = END
                else:
                    settle = self.seg.settle
                    self._enter_next()
                    self.pos_q16 = self.lead_q16 = self.step_q16 = 0
                    self.settle = settle
                    self.state = SETTLE
                return self.state, out
            left -= room
            self.lead_q16 = self.lead_q16 - self.seg.len_q16 if self.lead_q16 > self.seg.len_q16 else 0
            self._enter_next()
            self.pos_q16 = 0
        out.ds_q16 = step
        return DRIVE, out
