"""The receive path on the host: the interrupt's ring (firmware/core/rx.c, loss marks, the
realtime stop byte) into the line parser, with the main loop reading the ring only now and then
(tests/c/rxline.h checks every line: one that lost a byte on the way executes nothing; one that
did not parses as it was sent). Floods at every pace, hardware overruns, stops and cancels."""
from __future__ import annotations

import random

import pytest
from ctest import build_host, execute
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from omnigen.link import protocol

STOP, CANCEL = protocol.STOP_BYTE, protocol.CANCEL_BYTE


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    return build_host("rxline_driver", tmp_path_factory.mktemp("rx"), core=("rx.c", "line.c", "bytes.c"))


def feed(driver, pace: int, budget: int, hw: int, wire: bytes) -> list[tuple[int, int, int]]:
    """The check's replies; a failed check aborts the driver, which fails here with its stderr."""
    proc = execute(driver, stdin=bytes([pace - 1, budget - 1, hw]) + wire, timeout=60)
    return [tuple(int(v) for v in line.split()) for line in proc.stdout.decode().splitlines()]


def test_a_paste_of_valid_lines_never_runs_a_fragment(driver):
    """201 valid lines at full line rate into a main loop that takes a few bytes per visit: every
    reply is `ok` (a whole line) or error:12 (it lost bytes), never a command made of pieces."""
    lines = b"".join(f"drive inf {v}\n".encode() for v in (12, 0) * 100) + b"stop\n"
    for pace, budget in ((1, 1), (4, 1), (16, 3), (64, 8), (8, 64)):
        replies = feed(driver, pace, budget, 0, lines)
        codes = {r[0] for r in replies}
        assert codes <= {0, 12}, (pace, budget, codes)
        lost = sum(r[2] for r in replies)
        assert all(r[0] == 12 for r in replies if r[2]), (pace, budget)
        if pace >= budget * 4:
            assert lost > 0          # the ring overflowed: the check saw losses, and each was caught


def test_hardware_overruns_are_caught_like_ring_overflows(driver):
    lines = b"".join(f"drive {r} 50\n".encode() for r in range(400, 900, 5))
    replies = feed(driver, 1, 64, 0x80 | 5, lines)
    assert any(r[2] for r in replies) and all(r[0] == 12 for r in replies if r[2])


def test_the_stop_byte_drops_what_came_before_it(driver):
    # "drive inf 100" not yet taken when the stop arrives: it never runs; what follows does
    wire = b"drive inf 100\n" + bytes([STOP]) + b"?\n"
    replies = feed(driver, 64, 1, 0, wire)            # the loop takes nothing until the end
    assert [r[:2] for r in replies] == [(0, 6)]        # only `?`
    # a half line before the stop is voided too
    assert [r[:2] for r in feed(driver, 1, 64, 0, b"drive inf" + bytes([STOP]) + b"stop\n")] == [(0, 2)]


def test_the_cancel_byte_voids_a_half_line_silently(driver):
    replies = feed(driver, 1, 64, 0, b"drive inf 100" + bytes([CANCEL]) + b"sync 7\n")
    assert [r[:2] for r in replies] == [(0, 12)]       # no reply for the half line, sync (kind 12) runs


def _wire(draw_items):
    out = bytearray()
    for kind, v in draw_items:
        if kind == 0:
            out += f"drive {v % 2000 - 1000} {v % 120}\n".encode()
        elif kind == 1:
            out += b"stop\n"
        elif kind == 2:
            out += bytes([STOP])
        elif kind == 3:
            out += bytes([CANCEL])
        elif kind == 4:
            out += bytes([v % 256])
        else:
            out += f"telemetry {v % 100}\n?\n".encode()
    return bytes(out)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(1, 64), st.integers(1, 64), st.integers(0, 255),
       st.lists(st.tuples(st.integers(0, 5), st.integers(0, 10**6)), max_size=200))
def test_any_flood_any_pace(driver, pace, budget, hw, items):
    """Whatever arrives at whatever pace: the check inside the driver aborts on a fragment parsed
    as a command or a whole line parsed otherwise than sent."""
    feed(driver, pace, budget, hw, _wire(items))


def test_random_binary_floods(driver):
    rng = random.Random(4)
    for _ in range(40):
        wire = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 4000)))
        feed(driver, rng.randint(1, 64), rng.randint(1, 64), rng.randrange(256), wire)


@pytest.fixture(scope="module")
def matcher(tmp_path_factory):
    return build_host("stopmatch_driver", tmp_path_factory.mktemp("stop"), core=("rx.c", "line.c", "bytes.c"),
                      sanitize=True)


def test_the_interrupts_stop_matcher_agrees_with_the_parser(matcher):
    """Every line of up to 6 bytes over the bytes that matter, `stop` padded past the length
    limit, and 2·10^6 random bytes with hardware losses: the interrupt's matcher fires exactly on
    the lines line_parse() takes as `stop` (the driver aborts on the first disagreement)."""
    out = {}
    for seed in (1, 7):
        for line in execute(matcher, (seed, 1_000_000), timeout=120).stdout.decode().splitlines():
            part, _, n_lines, _, n_stops = line.split()
            out[part] = (int(n_lines), int(n_stops))
            assert int(n_lines) > 1000 and int(n_stops) > 0, line
    # 14^0 + ... + 14^6 lines; `stop` padded: every (lead, trail) fitting 64 characters, twice
    assert out["exhaustive"][0] == sum(14 ** k for k in range(7))
    assert out["padded"][1] == 2 * sum(1 for lead in range(72) for trail in range(80 - 4 - lead) if lead + 4 + trail <= 64)


def test_a_stop_line_drops_what_came_before_it_and_is_answered_once(driver):
    """Behind lines the loop has not taken (it takes nothing until the end): only the stop's `ok`,
    then what follows; a half line before it is dropped too; two stop lines, two `ok`s."""
    wire = b"drive inf 100\n?\nversion\n  StOp \r\n?\n"
    assert [r[:2] for r in feed(driver, 64, 1, 0, wire)] == [(0, 2), (0, 6)]
    assert [r[:2] for r in feed(driver, 64, 1, 0, b"drive inf" + b"stop\n")] == [(15, 0)]   # one line: `drive` short of an argument
    assert [r[:2] for r in feed(driver, 64, 1, 0, b"drive inf\x18stop\nstop\n")] == [(0, 2), (0, 2)]
    # a loss inside the stop line (pattern 0x8a: before wire byte 2) makes it no stop (error:12)
    assert [r[:2] for r in feed(driver, 1, 64, 0x8a, b"\nstop\n")][-1] == (12, 0)
