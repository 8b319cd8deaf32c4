"""Start-up figures of the link tools (a benchmark, not a test): the median of N process runs of

- `omnigen stop --port PTY`: from the process's start to its first byte at the far end of a
  pseudo-terminal (nothing answers there: the run is ended once the byte is in);
- `omnigen --help`: the whole run.

    .venv/bin/python tools/startup_bench.py [N]
"""
from __future__ import annotations

import os
import select
import statistics
import subprocess
import sys
import time
import tty


def first_byte_s() -> float:
    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "omnigen.cli", "stop", "--port", name],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        ready, _, _ = select.select([master], [], [], 10.0)
        t = time.perf_counter() - t0
        if not ready:
            raise SystemExit("omnigen stop wrote nothing within 10 s")
        first = os.read(master, 1)
        assert first in (b"\x03", b"\x18"), first     # the stop byte (before: the cancel byte)
        return t
    finally:
        proc.kill()
        proc.wait()
        os.close(master)
        os.close(slave)


def help_s() -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "omnigen.cli", "--help"], stdout=subprocess.DEVNULL, check=True)
    return time.perf_counter() - t0


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    stop = [first_byte_s() for _ in range(n)]
    helps = [help_s() for _ in range(n)]
    print(f"omnigen stop, start -> first byte (the stop byte): median {statistics.median(stop):.3f} s of {n} "
          f"(min {min(stop):.3f}, max {max(stop):.3f})")
    print(f"omnigen --help, whole run: median {statistics.median(helps):.3f} s of {n} "
          f"(min {min(helps):.3f}, max {max(helps):.3f})")


if __name__ == "__main__":
    main()
