"""The firmware's line parser (firmware/core/line.c) on the host: every command, every error
path, over-long lines, binary garbage, partial lines — exactly one reply per line, never a crash
(built with AddressSanitizer and UBSan). Also: its reply codes equal omnigen.link.protocol's table,
and docs/protocol.md's generated part is current."""
from __future__ import annotations

import re

import ctest
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omnigen.link import protocol

REPO, CORE = ctest.REPO, ctest.CORE

KIND = {"empty": 0, "drive": 1, "stop": 2, "run": 3, "pause": 4, "resume": 5, "status": 6,
        "version": 7, "telemetry": 8, "load": 9, "data": 10, "crab": 11, "sync": 12, "forget": 13,
        "set": 14, "get": 15, "defaults": 16, "stage": 17, "commit": 18}
CODE = {c.name: c.number for c in protocol.CODES}


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    d = tmp_path_factory.mktemp("line")
    # The parser itself with the host's strict flags ...
    for unit in ("line.c", "bytes.c"):
        ctest.compile_object(CORE / unit, d / unit.replace(".c", ".o"))
    # ... and the driver around it (tests/c/line_driver.c) with the sanitizers too.
    return ctest.build_host("line_driver", d, core=("line.c", "bytes.c"), sanitize=True)


def feed(driver, data: bytes, lost: list[int] | None = None) -> list[tuple]:
    args = [",".join(map(str, lost))] if lost else []
    proc = ctest.execute(driver, args, data, timeout=60)
    assert not proc.stderr, proc.stderr.decode(errors="replace")
    return [tuple(int(v) for v in line.split()) for line in proc.stdout.decode().splitlines()]


def one(driver, line: bytes) -> tuple:
    replies = feed(driver, line)
    assert len(replies) == 1, (line, replies)
    return replies[0]


def kappa_q32(radius: int) -> int:
    """round(2^32 / |R|) half up, with the sign of R: the parser's contract (line.h)."""
    q = ((1 << 32) + abs(radius) // 2) // abs(radius)
    return q if radius > 0 else -q


def test_parser_builds_with_strict_host_warnings(driver):
    assert driver.exists()


@pytest.mark.parametrize("text,kind", [
    (b"stop", "stop"), (b"run", "run"), (b"pause", "pause"), (b"resume", "resume"),
    (b"?", "status"), (b"version", "version"), (b"STOP", "stop"), (b"Version", "version"),
    (b"  run \t", "run"), (b"", "empty"), (b"   \t ", "empty"), (b"forget", "forget"),
    (b"defaults", "defaults"), (b"commit", "commit"), (b" Commit ", "commit"),
])
def test_commands_without_arguments(driver, text, kind):
    for end in (b"\n", b"\r\n"):
        assert one(driver, text + end) == (0, KIND[kind], 0, 0, 0, 0, 0, 0, 0, 0, 0)


@pytest.mark.parametrize("text,kind,setting,value", [
    (b"set 0 -25600", "set", 0, -25600), (b"SET 23 10500", "set", 23, 10500), (b"set 255 2147483647", "set", 255, 2147483647),
    (b"get 7", "get", 7, 0), (b"get 0", "get", 0, 0), (b"stage 3 -7", "stage", 3, -7),
    (b"STAGE 255 2147483647", "stage", 255, 2147483647),
])
def test_set_and_get(driver, text, kind, setting, value):
    assert one(driver, text + b"\n") == (0, KIND[kind], 0, 0, 0, 0, 0, 0, 0, setting, value)


@pytest.mark.parametrize("text,code", [
    (b"set 256 1", "BAD_NUMBER"), (b"set -1 1", "BAD_NUMBER"), (b"set 1 x", "BAD_NUMBER"), (b"set 1", "MISSING_ARGUMENT"),
    (b"get", "MISSING_ARGUMENT"), (b"get 1 2", "EXTRA_ARGUMENT"), (b"defaults 1", "EXTRA_ARGUMENT"),
    (b"set 1 2147483648", "BAD_NUMBER"), (b"stage 1", "MISSING_ARGUMENT"), (b"stage 256 1", "BAD_NUMBER"),
    (b"stage 1 2 3", "EXTRA_ARGUMENT"), (b"commit 1", "EXTRA_ARGUMENT"),
])
def test_set_and_get_refused(driver, text, code):
    assert one(driver, text + b"\n") == (CODE[code], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)


@pytest.mark.parametrize("text,straight,radius,speed", [
    (b"drive 500 100", 0, 500, 100),
    (b"drive -500 100", 0, -500, 100),
    (b"drive +327 -120", 0, 327, -120),
    (b"drive inf 120", 1, 0, 120),
    (b"drive -inf -5", 1, 0, -5),
    (b"drive +INF 0", 1, 0, 0),
    (b"DRIVE\t3\t-0", 0, 3, 0),
    (b"drive 2147483647 -2147483647", 0, 2147483647, -2147483647),
    (b"drive -2147483647 1", 0, -2147483647, 1),
])
def test_drive(driver, text, straight, radius, speed):
    k = 0 if straight else kappa_q32(radius)
    assert one(driver, text + b"\n") == (0, KIND["drive"], straight, radius, k, speed, 0, 0, 0, 0, 0)


@pytest.mark.parametrize("period", [0, 1, 20, 999, 60000])
def test_telemetry(driver, period):
    assert one(driver, b"telemetry %d\n" % period) == (0, KIND["telemetry"], 0, 0, 0, 0, period, 0, 0, 0, 0)


@pytest.mark.parametrize("text,phi,speed", [(b"crab 2400 100", 2400, 100), (b"CRAB -1250 -60", -1250, -60),
                                            (b"crab 0 0", 0, 0), (b"crab 99999 5", 99999, 5)])
def test_crab(driver, text, phi, speed):
    assert one(driver, text + b"\n") == (0, KIND["crab"], 0, 0, 0, speed, 0, phi, 0, 0, 0)


@pytest.mark.parametrize("token", [0, 1, 4242, 65535])
def test_sync_carries_its_token(driver, token):
    assert one(driver, b"sync %d\n" % token) == (0, KIND["sync"], 0, 0, 0, 0, 0, 0, token, 0, 0)


def test_the_cancel_byte_voids_the_partial_line_silently(driver):
    cancel = bytes([protocol.CANCEL_BYTE])
    assert feed(driver, b"drive inf 100" + cancel) == []                 # nothing, and no reply
    assert [r[:2] for r in feed(driver, b"drive inf 100" + cancel + b"stop\n")] == [(0, KIND["stop"])]
    # a line's framing error goes with it
    assert [r[:2] for r in feed(driver, b"\x01xx" + cancel + b"run\n")] == [(0, KIND["run"])]


@pytest.mark.parametrize("text,code", [
    (b"fly", "UNKNOWN_COMMAND"), (b"drives 1 2", "UNKNOWN_COMMAND"), (b"dr", "UNKNOWN_COMMAND"),
    (b"??", "UNKNOWN_COMMAND"), (b"telemetryy 5", "UNKNOWN_COMMAND"), (b"500 100", "UNKNOWN_COMMAND"),
    (b"drive", "MISSING_ARGUMENT"), (b"drive 500", "MISSING_ARGUMENT"), (b"telemetry", "MISSING_ARGUMENT"),
    (b"drive 500 100 7", "EXTRA_ARGUMENT"), (b"stop now", "EXTRA_ARGUMENT"), (b"? ?", "EXTRA_ARGUMENT"),
    (b"telemetry 5 5", "EXTRA_ARGUMENT"), (b"run a b c", "EXTRA_ARGUMENT"), (b"run a b c d e", "EXTRA_ARGUMENT"),
    (b"fly 1 2 3 4", "UNKNOWN_COMMAND"), (b"fly 1 2 3 4 5 6 7", "UNKNOWN_COMMAND"),
    (b"crab 100", "MISSING_ARGUMENT"), (b"crab 1.5 10", "BAD_NUMBER"), (b"sync 65536", "BAD_NUMBER"),
    (b"sync -1", "BAD_NUMBER"), (b"sync", "MISSING_ARGUMENT"),
    (b"drive 500.0 100", "BAD_NUMBER"), (b"drive 5x 100", "BAD_NUMBER"), (b"drive 500 1e2", "BAD_NUMBER"),
    (b"drive - 100", "BAD_NUMBER"), (b"drive + 100", "BAD_NUMBER"), (b"drive 0x10 5", "BAD_NUMBER"),
    (b"drive 2147483648 5", "BAD_NUMBER"), (b"drive -2147483648 5", "BAD_NUMBER"),
    (b"drive 99999999999999999999 5", "BAD_NUMBER"), (b"drive infinity 5", "BAD_NUMBER"),
    (b"drive --5 5", "BAD_NUMBER"), (b"drive 500 inf", "BAD_NUMBER"), (b"drive nan 5", "BAD_NUMBER"),
    (b"telemetry -1", "BAD_NUMBER"), (b"telemetry x", "BAD_NUMBER"), (b"telemetry 1.5", "BAD_NUMBER"),
    (b"drive 0 100", "RADIUS"), (b"drive 2 100", "RADIUS"), (b"drive -2 100", "RADIUS"),
    (b"drive 1 100", "RADIUS"), (b"drive -0 5", "RADIUS"),
    (b"telemetry 60001", "PERIOD"), (b"telemetry 2147483647", "PERIOD"),
])
def test_error_paths(driver, text, code):
    r = one(driver, text + b"\n")
    assert r == (CODE[code], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), (text, r)


def test_line_length_limit(driver):
    body = b"drive 500 100" + b" " * (protocol.LINE_MAX_CHARS - 13)
    assert len(body) == protocol.LINE_MAX_CHARS
    assert one(driver, body + b"\n")[0] == 0
    assert one(driver, body + b"\r\n")[0] == 0            # the CR LF is the terminator
    assert one(driver, body + b" \n")[0] == CODE["TOO_LONG"]
    # rejected whole, however long, and the next line is unaffected
    replies = feed(driver, b"x" * 5000 + b"\n" + b"stop\n")
    assert [r[0] for r in replies] == [CODE["TOO_LONG"], 0]
    assert replies[1][1] == KIND["stop"]


@pytest.mark.parametrize("garbage", [b"\x00", b"\x80", b"\xff", b"\x7f", b"\x1b", b"\r", b"\x0b"])
def test_bad_bytes(driver, garbage):
    for line in (garbage + b"stop\n", b"st" + garbage + b"op\n", b"stop" + garbage + b"\n"):
        if line == b"stop\r\n":
            continue                                      # that is a CR LF
        assert one(driver, line)[0] == CODE["BAD_BYTE"], line


def test_first_error_of_a_line_wins(driver):
    # a bad byte early, then too long: BAD_BYTE; too long first, then a bad byte: TOO_LONG
    assert one(driver, b"\x01" + b"a" * 100 + b"\n")[0] == CODE["BAD_BYTE"]
    assert one(driver, b"a" * 100 + b"\x01\n")[0] == CODE["TOO_LONG"]


def test_cr_alone_is_not_a_terminator(driver):
    assert feed(driver, b"stop\r") == []
    assert [r[0] for r in feed(driver, b"stop\rrun\n")] == [CODE["BAD_BYTE"]]
    assert [r[0] for r in feed(driver, b"stop\r\r\n")] == [CODE["BAD_BYTE"]]


def test_overrun_marks_only_its_line(driver):
    data = b"stop\nrun\npause\n"
    replies = feed(driver, data, lost=[6])                # inside "run"
    assert [r[0] for r in replies] == [0, CODE["OVERRUN"], 0]
    replies = feed(driver, data, lost=[5])                # just before "run": that line lost bytes
    assert [r[0] for r in replies] == [0, CODE["OVERRUN"], 0]


def test_partial_lines_wait_for_their_newline(driver):
    assert feed(driver, b"drive 5") == []
    assert feed(driver, b"drive 500 100") == []
    assert feed(driver, b"x" * 200) == []
    assert one(driver, b"drive 5" + b"00 100\n") == (0, KIND["drive"], 0, 500, kappa_q32(500), 100, 0, 0, 0, 0, 0)


def test_many_lines_one_reply_each(driver):
    lines = [b"stop", b"drive 400 80", b"fly", b"", b"telemetry 100", b"x" * 80, b"?", b"drive 1 1"]
    replies = feed(driver, b"\n".join(lines * 50) + b"\n")
    assert len(replies) == len(lines) * 50
    expected = [0, 0, CODE["UNKNOWN_COMMAND"], 0, 0, CODE["TOO_LONG"], 0, CODE["RADIUS"]] * 50
    assert [r[0] for r in replies] == expected


@settings(max_examples=60, deadline=None)
@given(st.binary(min_size=0, max_size=3000))
def test_binary_garbage_one_reply_per_newline(driver, data):
    replies = feed(driver, data)
    assert len(replies) == data.count(b"\n")
    valid = {0} | {c.number for c in protocol.CODES}
    assert all(r[0] in valid for r in replies)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.one_of(
    st.tuples(st.integers(-2**31 + 1, 2**31 - 1), st.integers(-2**31 + 1, 2**31 - 1)),
    st.binary(max_size=90).filter(lambda b: b"\n" not in b)), min_size=1, max_size=40))
def test_valid_lines_survive_garbage_lines(driver, items):
    """Drive lines between random garbage lines are parsed exactly as on their own."""
    data = b"".join(b"drive %d %d\n" % it if isinstance(it, tuple) else it + b"\n" for it in items)
    replies = feed(driver, data)
    assert len(replies) == len(items)
    for it, r in zip(items, replies):
        if not isinstance(it, tuple):
            continue
        radius, speed = it
        if -2 <= radius <= 2:
            assert r[0] == CODE["RADIUS"]
        else:
            assert r == (0, KIND["drive"], 0, radius, kappa_q32(radius), speed, 0, 0, 0, 0, 0)


@settings(max_examples=200, deadline=None)
@given(st.integers(3, 2**31 - 1), st.booleans())
def test_kappa_is_rounded_exactly(driver, radius, negative):
    r = -radius if negative else radius
    assert one(driver, b"drive %d 1\n" % r)[4] == kappa_q32(r)


def test_kappa_edge_radii(driver):
    for r in (3, 4, 5, 7, 8, 327, 328, 65536, 65537, 2**31 - 1):
        for s in (r, -r):
            assert one(driver, b"drive %d 1\n" % s)[4] == kappa_q32(s)


def test_the_reply_codes_header_is_generated_from_the_python_table(tmp_path):
    copy = tmp_path / "reply_codes.h"
    copy.write_text((CORE / "reply_codes.h").read_text(encoding="utf-8"), encoding="utf-8")
    assert protocol.write_reply_codes(copy) is False, "firmware/core/reply_codes.h is stale: run make docs-protocol"
    assert protocol.write_reply_codes(tmp_path / "new.h") is True
    for c in protocol.CODES:                                   # kind = tens digit
        assert protocol.KINDS[c.number // 10][0] == c.kind


def test_protocol_doc_is_generated_from_the_table(tmp_path):
    doc = REPO / "docs" / "protocol.md"
    copy = tmp_path / "protocol.md"
    copy.write_text(doc.read_text())
    assert protocol.write_docs(copy) is False, "docs/protocol.md is stale: run make docs-protocol"
    text = doc.read_text()
    for c in protocol.CODES:
        assert f"`error:{c.number}`" in text
    for cmd in protocol.COMMANDS:
        assert f"`{cmd.syntax}`" in text


STATUS = ("status t=12 mode=drive s=10.5 k=8589935 phi=0 v=-99 ir=0100 obst=1 bad=2 ref=3 ovr=0 "
          "late=0 rst=por+wdt src=stored sst=ok scrc=1A2B ee=ok up=done upn=602 stg=ee bat=11980")


def test_status_line_decoder():
    f = protocol.parse_status(STATUS)
    assert f["mode"] == "drive" and f["s"] == 10.5 and f["v"] == -99 and f["ir"] == "0100"
    assert protocol.parse_status(STATUS.replace("status", "tlm", 1))["t"] == 12
    for bad in ("status t=1", STATUS + " t=5", STATUS.replace("mode=drive", "mode=fly"),
                STATUS.replace("s=10.5", "s=nan"), STATUS.replace("t=12", "t=1_2"), STATUS.replace("ir=0100", "ir=01x0"),
                STATUS.replace("scrc=1A2B", "scrc=1A2"), STATUS.replace("upn=602", "upn=+602"), STATUS + " zz=1"):
        with pytest.raises(ValueError):
            protocol.parse_status(bad)
    assert "too long" not in protocol.describe("ok")
    assert protocol.describe("error:10").startswith("error 10 (line)")


@pytest.mark.parametrize("baud,ubrr,u2x", [(38400, 25, False), (250000, 3, False), (9600, 103, False),
                                           (500000, 1, False), (19200, 51, False), (76800, 12, False)])
def test_uart_divisor(baud, ubrr, u2x):
    got_ubrr, got_u2x, err = protocol.uart_divisor(16_000_000, baud)
    assert (got_ubrr, got_u2x) == (ubrr, u2x)
    assert abs(err) <= protocol.UART_MAX_ERROR_PCT
    assert 16_000_000 / (16 * (ubrr + 1)) == pytest.approx(baud * (1 + err / 100), rel=1e-12)


def test_115200_is_refused_by_the_error_bound():
    _, _, err = protocol.uart_divisor(16_000_000, 115200)
    assert abs(err) > protocol.UART_MAX_ERROR_PCT


@settings(max_examples=500, deadline=None)
@given(st.one_of(st.text(max_size=300), st.binary(max_size=300).map(lambda b: b.decode("latin-1")),
                 st.lists(st.sampled_from(STATUS.split() + ["x=", "=", "t=-1", "s=1e9", "k=99999999999999999999"]),
                          max_size=25).map(" ".join)))
def test_the_host_status_parser_parses_or_refuses_cleanly(line):
    """Arbitrary lines: a parse with every field of its documented type, or a ValueError."""
    try:
        f = protocol.parse_status(line)
    except ValueError:
        return
    assert set(f) == {name for name, _, _ in protocol.STATUS_FIELDS}
