"""A line longer than the firmware's line buffer (docs/protocol.md, "A line too long for the
buffer ends at a field"): the firmware ends it at its last whole field with ` cut=1`, the host
reads the fields it has, and a command that needs one left out says so. The real buffer (224)
is reached only by a sensors build's version line with a 32-character robot name and a
kilometre of counts; a test build with a shorter buffer (-DFW_TEST_LINE_CHARS) reaches it at
boot, and the rule is checked against a model of it over the whole field space."""
from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import REPO, assert_one_error_line
from hypothesis import example, given, settings
from hypothesis import strategies as st

from omnigen.link import protocol
from omnigen.model import robot as robot_mod
from omnigen.run import cosim, harness, sim
from omnigen.run import toolchain as build
from omnigen.gen import generate

SENSORS_ROBOT = REPO / "robots" / "zheng2013_sensors.toml"
LONG_NAME = "a_robot_name_of_thirty_two_chars"
TEST_LINE_CHARS = 170            # the version line at boot is 176 with LONG_NAME, a status line 158
CUT_MARK = " cut=1"


def cut_line(full: str, line_chars: int) -> str:
    """The firmware's rule (end_line in firmware/protocol.c) on a line (no newline): whole if it
    fits with its newline, else ended at the last space at or before line_chars - 7, then ` cut=1`."""
    if len(full) + 1 <= line_chars:
        return full
    end = full.rindex(" ", 0, line_chars - len(CUT_MARK))
    return full[:end] + CUT_MARK


@pytest.fixture(scope="module")
def long_named(tmp_path_factory):
    """The sensors robot under a 32-character name: its file, its robot."""
    path = tmp_path_factory.mktemp("robot") / "long_named.toml"
    path.write_text(SENSORS_ROBOT.read_text().replace('name = "zheng2013_sensors"', f'name = "{LONG_NAME}"'))
    return path, robot_mod.load(path)


@pytest.fixture(scope="module")
def short_buffer_elf(long_named, tmp_path_factory):
    path, robot = long_named
    out = tmp_path_factory.mktemp("short")
    generate.write_generated(generate.generated_files(robot, path.name, None), out / "gen",
                             generate.inputs_record(robot, path.name))
    return build.compile_firmware(out / "gen", out, extra_cflags=(f"-DFW_TEST_LINE_CHARS={TEST_LINE_CHARS}",))


def lines_at_boot(elf, robot) -> dict[str, str]:
    """The version and status lines half a second after power-on."""
    with harness.Control(elf, robot=robot, args=cosim.harness_args(robot)) as c:
        c.run_for(0.5)
        out = {}
        for cmd, prefix in ((b"version\n", "version "), (b"?\n", "status ")):
            c.uart(cmd)
            c.run_for(0.2)
            out[prefix.strip()] = next(line for line in c.lines() if line.startswith(prefix))
    return out


@pytest.mark.simavr
def test_a_line_too_long_ends_at_its_last_whole_field(long_named, short_buffer_elf):
    path, robot = long_named
    full = lines_at_boot(sim.firmware_for(robot, None, path.name), robot)
    short = lines_at_boot(short_buffer_elf, robot)
    assert len(full["version"]) + 1 > TEST_LINE_CHARS >= len(full["status"]) + 1
    # the C's cut is the model's, and it dropped whole fields: the gyro's imu= here
    assert short["version"] == cut_line(full["version"], TEST_LINE_CHARS)
    assert short["version"].endswith(" trim=0,0 cut=1") and len(short["version"]) + 1 <= TEST_LINE_CHARS
    assert short["status"] == full["status"]                  # a line that fits is untouched
    fields = protocol.parse_fields(short["version"], "version")
    assert fields["cut"] == 1 and fields["robot"] == LONG_NAME and "imu" not in fields
    assert {k: v for k, v in protocol.parse_fields(full["version"], "version").items() if k != "imu"} == \
        {k: v for k, v in fields.items() if k != "cut"}


@pytest.mark.simavr
def test_a_command_that_needs_a_field_cut_off_says_so(long_named, short_buffer_elf, tmp_path):
    path, robot = long_named
    with harness.Control(short_buffer_elf, robot=robot, pty=True, eeprom=tmp_path / "ee.bin",
                         args=[*cosim.harness_args(robot), "--pace", "4"]) as c:
        p = subprocess.run([sys.executable, "-m", "omnigen.cli", "calibrate", "gyro", "--port", c.pty,
                            "--robot", str(path), "--bias-only"], capture_output=True, text=True, timeout=120)
    assert_one_error_line(p, "the firmware cut its version line (cut=1", "before its imu= field",
                          f"robot name '{LONG_NAME}' (32 characters)", "at most 24 characters")


_NAME = st.text("abcdefghijklmnopqrstuvwxyz0123456789_-", min_size=1, max_size=32)
_I32 = st.integers(-2**31, 2**31 - 1)
_U32 = st.integers(0, 2**32 - 1)


@settings(max_examples=300, deadline=None)
@example(name=LONG_NAME, enc=(1_234_567, -1_234_567), trim=(-1000, 1000),
         imu=(0x68, 0xFF, -32768, 4_294_967_295, 4_294_967_295, 4_294_967_295, 1, -2**31, -2**31))
@given(name=_NAME, enc=st.tuples(_I32, _I32), trim=st.tuples(st.integers(-1000, 1000), st.integers(-1000, 1000)),
       imu=st.tuples(st.integers(0, 255), st.integers(0, 255), st.integers(-32768, 32767), _U32, _U32, _U32,
                     st.integers(0, 1), _I32, _I32))
def test_any_version_line_the_buffer_cuts_is_read_as_its_whole_fields(name, enc, trim, imu):
    """Every version line a sensors build can send, at its widest values, cut by the firmware's rule
    at the real buffer: the host reads it, whole or as the fields before the cut, never garbled."""
    who, flags, *n = imu
    full = (f"version fw=0.1.0 tables=2 sched=3 config=2 ee=2 set=1 robot={name} sha=6df9f1bc36e548bc "
            f"id=F0CC8DA3C6697DFE enc={enc[0]},{enc[1]} trim={trim[0]},{trim[1]} "
            f"imu={who:02X},{flags:02X},{','.join(map(str, n))}")
    line = cut_line(full, protocol.SENT_LINE_CHARS)
    assert len(line) + 1 <= protocol.SENT_LINE_CHARS
    whole = protocol.parse_fields(full, "version")
    got = protocol.parse_fields(line, "version")
    if line == full:
        assert got == whole
    else:
        assert got.pop("cut") == 1 and got == {k: whole[k] for k in got} and "robot" in got


def test_the_documented_limit_holds_for_a_24_character_name():
    """docs/protocol.md: a 24-character name with 7-digit counts, an hour's gyro reads (none
    failed, no bus reset) and the bias and heading at their widest fits."""
    hour = 50 * 3600
    full = (f"version fw=0.1.0 tables=2 sched=3 config=2 ee=2 set=1 robot={'n' * 24} sha=6df9f1bc36e548bc "
            f"id=F0CC8DA3C6697DFE enc=-9999999,-9999999 trim=-1000,-1000 "
            f"imu=68,FF,-32768,{hour},0,0,1,-2147483648,-2147483648")
    assert len(full) + 1 <= protocol.SENT_LINE_CHARS
    assert cut_line(full, protocol.SENT_LINE_CHARS) == full


def test_a_cut_mark_anywhere_but_last_or_not_1_is_no_firmwares_line():
    ok = "version fw=0.1.0 tables=2 sched=3 config=2 ee=2 set=1 robot=r sha=6df9f1bc36e548bc id=F0CC8DA3C6697DFE"
    assert protocol.parse_fields(ok + " cut=1", "version")["cut"] == 1
    for bad in (ok + " cut=2", ok + " cut=1 enc=0,0", ok + " cut=1 cut=1"):
        with pytest.raises(ValueError, match="unexpected field"):
            protocol.parse_fields(bad, "version")
    with pytest.raises(ValueError, match=r"missing fields \['id'\] .*\(the firmware cut the line"):
        protocol.parse_fields(ok.rsplit(" ", 1)[0] + " cut=1", "version")
