"""The EEPROM layout of firmware/store.h (layout 2), mirrored: records, placement, what is in force.

Tests (and people) build and read EEPROM images with it; a test compares the constants with the C.

    0x000  settings, copy 0 (64 B)         0x080  schedule pointer, copy 0 (16 B)
    0x040  settings, copy 1 (64 B)         0x090  schedule pointer, copy 1 (16 B)
    0x100  the schedule area (3840 B): the image in force at one end, an upload at the other
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

from . import sched
from .. import target
from .bytes import crc16

EEPROM_BYTES = target.EEPROM_CHIP_BYTES
LAYOUT_VERSION = 2
SETTINGS_COPIES = (0x000, 0x040)
SETTINGS_BYTES = 64
POINTER_COPIES = (0x080, 0x090)
POINTER = struct.Struct("<2sBBHHH4sH")   # 'OP', layout version, seq, start, bytes, image CRC, 0, record CRC
AREA = 0x100
AREA_BYTES = EEPROM_BYTES - AREA
# the sequence numbers wrap: copy 1 is newer when it is 1..127 ahead of copy 0
SEQ_AHEAD = range(1, 128)


def pointer_record(seq: int, start: int, image: bytes | None) -> bytes:
    """A pointer copy naming `image` at `start` in the area (None: no schedule, as `forget` writes)."""
    n = len(image) if image else 0
    crc = sched.image_crc(image) if image else 0
    body = POINTER.pack(b"OP", LAYOUT_VERSION, seq & 0xFF, start if image else 0, n, crc, b"\0" * 4, 0)[:-2]
    return body + struct.pack("<H", crc16(body))


def eeprom_image(image: bytes, start: int = 0, copy: int = 0, seq: int = 1, base: bytes | None = None) -> bytes:
    """A 4096-byte EEPROM holding `image` at `start` of the schedule area, named by pointer copy
    `copy` (on top of `base`, default erased 0xFF): what a finished upload leaves."""
    if start < 0 or start + len(image) > AREA_BYTES:
        raise ValueError(f"{len(image)}-byte image at {start} leaves the {AREA_BYTES}-byte schedule area")
    ee = bytearray(base if base is not None else b"\xff" * EEPROM_BYTES)
    ee[AREA + start:AREA + start + len(image)] = image
    rec = pointer_record(seq, start, image)
    ee[POINTER_COPIES[copy]:POINTER_COPIES[copy] + len(rec)] = rec
    return bytes(ee)


@dataclass(frozen=True)
class Pointer:
    copy: int
    seq: int
    start: int
    bytes: int
    image_crc: int


def _record(ee: bytes, copy: int) -> Pointer | None:
    at = POINTER_COPIES[copy]
    raw = bytes(ee[at:at + POINTER.size])
    magic, version, seq, start, n, icrc, _, crc = POINTER.unpack(raw)
    if magic != b"OP" or version != LAYOUT_VERSION or crc != crc16(raw[:-2]):
        return None
    if n and not (sched.MIN_BYTES <= n <= AREA_BYTES and start <= AREA_BYTES - n):
        return None
    return Pointer(copy, seq, start, n, icrc)


def pointer_in_force(ee: bytes) -> Pointer | None:
    """The newer valid pointer copy (store_init), or None."""
    recs = {c: r for c in (0, 1) if (r := _record(ee, c)) is not None}
    if not recs:
        return None
    first = 1 if 1 in recs and (0 not in recs or (recs[1].seq - recs[0].seq) % 256 in SEQ_AHEAD) else 0
    return recs[first]


def stored_image(ee: bytes) -> bytes | None:
    """The bytes the pointer in force names, or None when it names none."""
    p = pointer_in_force(ee)
    if p is None or p.bytes == 0:
        return None
    return bytes(ee[AREA + p.start:AREA + p.start + p.bytes])


def place(in_force: Pointer | None, n: int) -> int | None:
    """Where store.c puts an upload of n bytes (its `place`): the free end of the area with more
    room, beside the image in force; None when neither end holds it (`load` answers error:46)."""
    if in_force is None or in_force.bytes == 0:
        return 0
    below, above = in_force.start, AREA_BYTES - in_force.start - in_force.bytes
    if n <= above and (above >= below or n > below):
        return AREA_BYTES - n
    if n <= below:
        return 0
    return None
