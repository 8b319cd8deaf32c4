"""--timeout-s of every command that talks to a robot (omnigen.link.session.check_timeout_s): the
wait for one reply, finite, positive and at most a day; anything else one error line before the
port opens."""
from __future__ import annotations

import argparse
import math

import pytest
from conftest import REPO, assert_one_error_line, run_omnigen
from hypothesis import example, given, settings, strategies as st

from omnigen import cli
from omnigen.errors import UserError
from omnigen.link import session

NO_PORT = "/dev/omnigen-no-such-port"
SENSORS = REPO / "robots" / "zheng2013_sensors.toml"
# what each command needs besides --port to get as far as opening it
EXTRA = {("drive",): ("--speed-mm-s", "10", "--radius-mm", "inf"), ("calibrate", "motors"): ("--free-mm", "900"),
         ("calibrate", "gyro"): ("--robot", SENSORS),
         ("calibrate", "servos"): ("--set", "FL=1")}        # without it, the jog screen: a terminal first
# checked before --timeout-s: upload reads its schedule file first, teleop wants a terminal; both
# reach the same check in open_link
EARLIER = {("upload",), ("teleop",)}


def _commands_with_timeout() -> list[tuple[str, ...]]:
    def walk(parser, prefix):
        for a in parser._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sub in a.choices.items():
                    yield from walk(sub, (*prefix, name))
        if any("--timeout-s" in a.option_strings for a in parser._actions):
            yield prefix
    return list(walk(cli.build_parser(), ()))


COMMANDS = _commands_with_timeout()


def test_the_link_commands_are_all_here():
    assert len(COMMANDS) >= 10 and EARLIER <= set(COMMANDS) and set(EXTRA) <= set(COMMANDS)


@pytest.mark.parametrize("command", [c for c in COMMANDS if c not in EARLIER], ids=" ".join)
@pytest.mark.parametrize("value,what", [("nan", "not a number"), ("-1", "not positive"), ("0", "not positive"),
                                        ("inf", "not finite"), ("1e300", "above a day"),
                                        ("86400.5", "above a day")])
def test_a_bad_timeout_is_refused_before_the_port_opens(command, value, what):
    proc = run_omnigen(*command, "--port", NO_PORT, *EXTRA.get(command, ()), "--timeout-s", value)
    assert_one_error_line(proc, f"--timeout-s: {what}", "at most 86400 (a day)")
    assert "no such port" not in proc.stderr


def test_a_day_is_taken():
    proc = run_omnigen("status", "--port", NO_PORT, "--timeout-s", "86400")
    assert_one_error_line(proc, "no such port")


@settings(max_examples=200, deadline=None)
@given(st.floats())
@example(0.0)
@example(-0.0)
@example(86400.0)
@example(math.nextafter(86400.0, math.inf))
@example(5e-324)
def test_check_timeout_s_takes_exactly_a_positive_time_up_to_a_day(timeout_s):
    try:
        session.check_timeout_s(timeout_s)
        taken = True
    except UserError as e:
        assert str(e).startswith("--timeout-s: ") and "\n" not in str(e)
        taken = False
    assert taken == (0 < timeout_s <= session.REPLY_TIMEOUT_MAX_S)
