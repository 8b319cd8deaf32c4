"""The C allocator's settings for a run that computes with large numpy temporaries.

glibc's malloc serves a block above its mmap threshold with a fresh mapping and returns it to
the system when freed, and gives back the top of the heap once more than its trim threshold is
free there. A planning run makes and drops arrays of megabytes (the tables' sweep, the
planner's nodes x knots matrices, the linear programme) one after the other, so their pages
are handed back and faulted in again, each fault costing microseconds in a virtual machine: a
cold `omnigen generate` took 80,000 page faults, half of them for memory it had already held.
With blocks up to 32 MiB from the heap and up to 64 MiB of free heap kept, it takes half as
many; its peak memory is the same and its results are (no number depends on where a block is).
"""
from __future__ import annotations

# mallopt's parameters (glibc's malloc.h)
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 << 20     # glibc's largest on 64-bit systems
TRIM_THRESHOLD_BYTES = 64 << 20


def keep_freed_memory() -> bool:
    """Keep freed blocks for reuse (glibc's mallopt); False where the C library has no mallopt
    or refuses (another libc: its own defaults stay)."""
    import ctypes
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) & bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
