"""Twin of firmware/core/bytes.c: the one CRC every record and message carries."""
from __future__ import annotations

import binascii


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF): core/bytes.c crc16."""
    return binascii.crc_hqx(bytes(data), 0xFFFF)
