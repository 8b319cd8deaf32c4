"""Reading a file the user named, bounded: a path to a device that never ends (/dev/zero,
/dev/urandom) is an error line, not a hang that fills the memory. Every input omnigen takes (a
robot file, a schedule image, a settings backup, an EEPROM image) is far below the bound."""
from __future__ import annotations

import errno
from pathlib import Path

INPUT_MAX_BYTES = 16 * 1024 * 1024


class TooLarge(OSError):
    """More bytes than an input of omnigen's can have: an OSError, so each reader's own
    `cannot read` line (with its strerror) says it."""

    def __init__(self, limit: int):
        super().__init__(errno.EFBIG, f"more than {limit} bytes: not a file omnigen reads (a device "
                                      "or a pipe that does not end?)")

    def __str__(self) -> str:          # the reason alone, as the error lines quote it
        return self.strerror


def read_bytes(path: str | Path, limit: int = INPUT_MAX_BYTES) -> bytes:
    with open(path, "rb") as f:
        data = f.read(limit + 1)
    if len(data) > limit:
        raise TooLarge(limit)
    return data


def read_text(path: str | Path, encoding: str = "utf-8", limit: int = INPUT_MAX_BYTES) -> str:
    """The file's text (UnicodeDecodeError as bytes.decode raises it)."""
    return read_bytes(path, limit).decode(encoding)
