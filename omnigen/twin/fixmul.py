"""Twin of firmware/core/fixmul.h: the tick's one fixed-point multiply."""
from __future__ import annotations

import sys


def fixmul_u32_u16_shr16(x, r):
    """floor(x · r / 2^16) for a uint32 x and a uint16 r (scalars or numpy int64 arrays).

    numpy is not imported here: the link's tools (`omnigen stop`) load this module and must start
    fast; an array can only exist if numpy is loaded already."""
    np = sys.modules.get("numpy")
    if np is not None and (isinstance(x, np.ndarray) or isinstance(r, np.ndarray)):
        return ((np.asarray(x, dtype=np.int64) & 0xFFFFFFFF) * np.asarray(r, dtype=np.int64)) >> 16
    return ((x & 0xFFFFFFFF) * r) >> 16
