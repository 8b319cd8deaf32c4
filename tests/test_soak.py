"""Soak of the line protocol in simavr: random and garbled lines through the UART (harness
script) while the built-in spiral runs — valid commands mixed with truncations, overlong lines,
binary bytes, bad numbers and hex, `data` lines with wrong CRCs. Nothing may reset the MCU
(watchdog), no servo pulse may leave its limits, every line gets exactly one reply (the code its
kind of garbage must get), and the firmware's `bad` counter equals the bad lines sent, at every
`?` along the way.

CI runs 1,000 lines; `make soak` (OMNIGEN_SOAK_LINES=10000) the full 10,000."""
from __future__ import annotations

import os
import random
import struct
import time

import ctest
import numpy as np
import pytest
from conftest import REPO

from omnigen.gen import board
from omnigen.run import harness, sim
from omnigen.link import session as link, protocol
from omnigen.plan import schedule
from omnigen.twin import sched as S
from omnigen.model.robot import load

pytestmark = pytest.mark.simavr

ROBOT = load(REPO / "robots" / "zheng2013.toml")
LINES = int(os.environ.get("OMNIGEN_SOAK_LINES", "1000"))
BYTE_S = 11 / 38400          # simavr sends 11 bits per byte (docs/harness.md)
STATUS_REPLY_BYTES = 200     # a status line and its ok
START_S = 0.3                # `run` here, the soak after it
CODE = {c.name: c.number for c in protocol.CODES}
KEYWORDS = ("drive", "stop", "run", "pause", "resume", "version", "telemetry", "load", "data")
# bytes a line may not hold; not the realtime bytes (the stop byte, the cancel byte), whose own
# effects tests/test_protocol.py checks
BINARY = bytes(b for b in range(256) if ((b < 0x20 and b not in (0x09, 0x0a, 0x0d)) or b > 0x7e)
               and b not in (protocol.STOP_BYTE, protocol.CANCEL_BYTE))


def valid_line(rng: random.Random) -> bytes:
    """Well-formed lines that leave the run going: queries, refusals, a restart now and then."""
    kind = rng.random()
    if kind < 0.12:
        return b"?"
    if kind < 0.15:
        return b"version"
    if kind < 0.25:
        return rng.choice([b"", b"  ", b"\t"])
    if kind < 0.35:
        return b"resume"                                     # refused: the run is not paused
    if kind < 0.50:
        r = rng.choice([rng.randint(3, 300), -rng.randint(3, 300)])  # tighter than radius_min
        return b"drive %d %d" % (r, rng.randint(-100, 100))
    if kind < 0.58:
        return b"drive inf %d" % rng.randint(1000, 99999)   # faster than max_speed
    if kind < 0.66:
        return b"LOAD %d %d %04X" % (S.FORMAT_VERSION, S.MIN_BYTES + S.SEGMENT_BYTES * rng.randint(0, 100),
                                     rng.getrandbits(16))                    # refused: a run is active
    if kind < 0.80:
        off = rng.randint(0, 2000)
        data = rng.randbytes(rng.randint(1, 16))
        return link.data_line(off, data).encode()           # refused: no upload
    if kind < 0.90:
        return b"telemetry 0"
    if kind < 0.91:
        return b"run"                                        # restarts the run
    return b"Version" if kind < 0.95 else b"?"


def bad_line(rng: random.Random) -> tuple[bytes, int]:
    """A malformed line and the one `line`-kind error it must get."""
    kind = rng.randrange(9)
    if kind == 0:                                            # unknown word
        return bytes([rng.choice(b"xqz")]) + bytes(rng.choice(b"abcdefghijklmnop") for _ in range(rng.randint(0, 8))), \
            CODE["UNKNOWN_COMMAND"]
    if kind == 1:                                            # a keyword cut short
        w = rng.choice(KEYWORDS).encode()
        return w[:rng.randint(1, len(w) - 1)], CODE["UNKNOWN_COMMAND"]
    if kind == 2:                                            # trailing arguments cut off
        return rng.choice([b"drive", b"drive 500", b"telemetry", b"load", b"load 1", b"load 1 74", b"data",
                           b"data 0", b"data 0 4F53"]), CODE["MISSING_ARGUMENT"]
    if kind == 3:
        return rng.choice([b"stop now", b"? ?", b"run 1", b"drive 500 100 7", b"data 0 00 0000 1"]), \
            CODE["EXTRA_ARGUMENT"]
    if kind == 4:
        return rng.choice([b"drive 5x0 100", b"drive 500 1e2", b"telemetry 1.5", b"telemetry -1", b"load x 74 ABCD",
                           b"data -1 00 0000", b"data 65536 00 0000", b"drive --5 5"]), CODE["BAD_NUMBER"]
    if kind == 5:                                            # overlong, printable
        n = rng.randint(protocol.LINE_MAX_CHARS + 1, 220)
        return bytes(rng.randint(0x20, 0x7e) for _ in range(n)), CODE["TOO_LONG"]
    if kind == 6:                                            # binary bytes (and stray CRs) in a short line
        body = bytearray(rng.randint(0x20, 0x7e) for _ in range(rng.randint(0, 30)))
        for _ in range(rng.randint(1, 4)):
            body.insert(rng.randint(0, len(body)), rng.choice(BINARY + b"\r"))
        if body.endswith(b"\r"):
            body += b"x"                                     # a CR LF would be a terminator
        return bytes(body), CODE["BAD_BYTE"]
    if kind == 7:                                            # a data line garbled: CRC off
        off, data = rng.randint(0, 2000), rng.randbytes(rng.randint(1, 16))
        crc = link.crc16(struct.pack("<H", off) + data) ^ rng.randint(1, 0xFFFF)
        return b"data %d %s %04X" % (off, data.hex().encode(), crc), CODE["CHUNK_CRC"]
    return rng.choice([b"data 0 ABC 1234", b"data 0 4G 1234", b"data 0 00 12345", b"load 1 74 AB",
                       b"data 0 " + b"00" * 17 + b" 0000"]), CODE["BAD_HEX"]


def make_soak(n_lines: int, seed: int = 2013):
    """(uart script, [(line, expected code or None for a valid line)], end time)."""
    rng = random.Random(seed)
    t = START_S + 0.2
    script, plan = [(START_S, b"run\n")], []
    for _ in range(n_lines):
        if rng.random() < 0.45:
            line, code = bad_line(rng)
        else:
            line, code = valid_line(rng), None
        data = line + b"\n"
        script.append((round(t, 6), data))
        plan.append((line, code))
        # the host's pace: the line itself, and room for a long answer to drain
        t += len(data) * BYTE_S * 1.05 + 0.002
        if line.strip().lower() in (b"?", b"version"):
            t += STATUS_REPLY_BYTES * BYTE_S
    script.append((round(t + 0.05, 6), b"?\n"))
    plan.append((b"?", None))
    return script, plan, t + 0.4


@pytest.fixture(scope="module")
def spiral_elf():
    sched = schedule.schedule_for(ROBOT, schedule.default_path(ROBOT))
    return sched, sim.firmware_for(ROBOT, sched, "robots/zheng2013.toml")


def test_generated_garbage_is_what_it_claims(tmp_path):
    """The soak's expectations checked against the host build of the parser itself."""
    exe = ctest.build_host("line_driver", tmp_path, core=("line.c", "bytes.c"), sanitize=True)
    _, plan, _ = make_soak(3000, seed=7)
    out = ctest.execute(exe, stdin=b"".join(l + b"\n" for l, _ in plan))
    codes = [int(r.split()[0]) for r in out.stdout.decode().splitlines()]
    assert len(codes) == len(plan)
    for (line, want), got in zip(plan, codes):
        if want is None:
            assert got == 0, line
        else:
            assert got == want, (line, got, want)


def test_soak(spiral_elf):
    sched, elf = spiral_elf
    script, plan, t_end = make_soak(LINES)
    assert t_end < START_S + sched.duration_s, "the soak must finish while the spiral runs"
    t0 = time.monotonic()
    tr = harness.run(elf, t_end, robot=ROBOT, uart=script)
    wall = time.monotonic() - t0
    assert tr.resets == [], tr.resets                         # no watchdog (or any) reset
    assert tr.end["uart_rx_pending"] == 0
    # servo pulses inside their limits (the spiral starts at its tightest, clamped, curvature)
    lo, hi = board.servo_ocr_limits(ROBOT)
    widths = np.concatenate([w for _, w in tr.servo])
    ocr = widths // 8 - 1
    assert ocr.min() >= lo and ocr.max() <= hi, (ocr.min(), ocr.max(), lo, hi)
    # one reply per line, in order, with the code its kind must get
    replies = [l for l in tr.lines() if l == "ok" or l.startswith("error:")]
    statuses = [protocol.parse_status(l) for l in tr.lines() if l.startswith("status")]
    assert len(replies) == len(plan) + 1                      # + the `run` at the start
    assert replies[0] == "ok"
    n_bad = 0
    bad_before_status = []
    for (line, want), got in zip(plan, replies[1:]):
        if want is None:
            assert got == "ok" or int(got[6:]) >= 20, (line, got)
        else:
            assert got == f"error:{want}", (line, got, want)
            n_bad += 1
        if line.strip().lower() == b"?":
            bad_before_status.append(n_bad)
    assert [s["bad"] for s in statuses] == bad_before_status
    final = statuses[-1]
    assert final["bad"] == n_bad and final["ovr"] == 0 and final["late"] == 0
    assert final["mode"] == "run" and final["rst"] == "por" and final["s"] > 50   # the run went on
    refused = sum(1 for (_, w), g in zip(plan, replies[1:]) if w is None and g != "ok")
    assert final["ref"] == refused
    kinds = {}
    for _, w in plan:
        if w is not None:
            kinds[w] = kinds.get(w, 0) + 1
    print(f"\nsoak: {len(plan)} lines ({n_bad} bad: {dict(sorted(kinds.items()))}, {refused} refused) over "
          f"{t_end - START_S:.1f} s simulated in {wall:.1f} s wall; resets {len(tr.resets)}, "
          f"servo OCR {ocr.min()}..{ocr.max()} within {lo}..{hi}, bad={final['bad']} ovr={final['ovr']} "
          f"late={final['late']} mode={final['mode']} s={final['s']} mm")
