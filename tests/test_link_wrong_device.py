"""The host tools against the wrong device or the wrong input: a port whose far end answers
nothing, garbage, its own lines echoed, another firmware's lines, well-formed lines with values
no omnigen firmware sends, or hangs up mid-reply (a pseudo-terminal opened here, a thread
playing the device); ports that are not serial ports; numbers the line cannot carry. Each is one
`error:` line naming what came and what to do, exit status 2, within the reply timeout."""
from __future__ import annotations

import os
import select
import threading
import time
import tty

import pytest
from conftest import REPO, assert_one_error_line, run_omnigen
from test_link_timeout import COMMANDS, EARLIER, EXTRA, NO_PORT

from omnigen.link import protocol

ROBOT_FILE = REPO / "robots" / "zheng2013.toml"


# ---- numbers refused before the port opens --------------------------------------------------------------
@pytest.mark.parametrize("command", [c for c in COMMANDS if c not in EARLIER], ids=" ".join)
def test_a_baud_the_firmware_never_runs_at_is_refused_before_the_port_opens(command):
    # 2**64: pyserial's own baud setting overflowed a C long with a traceback
    proc = run_omnigen(*command, "--port", NO_PORT, *EXTRA.get(command, ()), "--baud", str(2**64))
    assert_one_error_line(proc, f"--baud: not a rate the omnigen firmware runs at (got {2**64}", "38400")
    assert "no such port" not in proc.stderr


@pytest.mark.parametrize("baud, what", [("0", "not positive"), ("-9600", "not positive"),
                                        ("4000000000", "not a rate"), ("115200", "not a rate")])
def test_bad_bauds_name_the_rates_that_work(baud, what):
    proc = run_omnigen("status", "--port", NO_PORT, "--baud", baud)
    assert_one_error_line(proc, f"--baud: {what}", ", ".join(map(str, protocol.BAUD_RATES)))


def test_the_rates_are_the_robot_files():
    from omnigen.model.robot import SCHEMA
    assert protocol.BAUD_RATES == SCHEMA["mcu"]["baud"].choices
    assert protocol.DEFAULT_BAUD == SCHEMA["mcu"]["baud"].default


@pytest.mark.parametrize("how, option", [
    (("--crab-deg", "1e308", "--speed-mm-s", "10"), "--crab-deg"),           # was an OverflowError traceback
    (("--crab-deg", "-21474836.48", "--speed-mm-s", "10"), "--crab-deg"),
    (("--radius-mm", "1e308", "--speed-mm-s", "10"), "--radius-mm"),          # was a 309-digit line: error:10
    (("--radius-mm", "-2147483648", "--speed-mm-s", "10"), "--radius-mm"),
    (("--radius-mm", "inf", "--speed-mm-s", "-1e10"), "--speed-mm-s"),
])
def test_drive_numbers_beyond_the_line_are_refused_before_the_port_opens(how, option):
    proc = run_omnigen("drive", "--port", NO_PORT, *how)
    assert_one_error_line(proc, f"{option}: beyond the firmware's numbers")


def test_the_largest_numbers_the_line_carries_reach_the_port():
    proc = run_omnigen("drive", "--port", NO_PORT, "--radius-mm", "-2147483647", "--speed-mm-s", "2147483647.4")
    assert_one_error_line(proc, "no such port")
    proc = run_omnigen("drive", "--port", NO_PORT, "--crab-deg", "21474836.47", "--speed-mm-s", "0")
    assert_one_error_line(proc, "no such port")


def test_calibrate_servos_without_a_terminal_is_one_error_line_before_the_port_opens():
    # was a curses traceback (cbreak() returned ERR) after the robot had been told to hold straight
    proc = run_omnigen("calibrate", "servos", "--port", NO_PORT)
    assert_one_error_line(proc, "calibrate servos: needs a terminal", "--set MODULE=TRIM", "--measured-deg")
    proc = run_omnigen("calibrate", "servos", "--port", NO_PORT, "--set", "FL=1")
    assert_one_error_line(proc, "no such port")          # no screen: no terminal needed


@pytest.mark.parametrize("argv", [
    ("angles", "--robot", "/dev/zero", "--radius-mm", "500"),
    ("status", "--port", NO_PORT, "--robot", "/dev/urandom"),
    ("upload", "--port", NO_PORT, "/dev/zero"),
    ("config", "--port", NO_PORT, "--load", "/dev/zero"),
    ("config", "--port", NO_PORT, "--diff", "/dev/zero"),
    ("sim", "--eeprom", "/dev/zero"),
], ids=lambda a: " ".join(a[:1] + a[-2:]))
def test_an_input_that_never_ends_is_one_error_line_not_a_hang(argv):
    # each read the device to its end, for ever
    t0 = time.monotonic()
    proc = run_omnigen(*argv)
    assert_one_error_line(proc, "more than 16777216 bytes", "/dev/")
    assert "no such port" not in proc.stderr and "Errno" not in proc.stderr
    assert time.monotonic() - t0 < 10
