"""The harness's control channel (`omnigen-sim --control`, docs/harness.md#control-channel) and its
Python client, omnigen.run.harness.Control, against the harness's fixture firmware: time moves only
inside `run`, inputs land at the cycle the client ran to, state/EEPROM/output read back, resets and
power cuts as the firmware sees them, refused commands name what was wrong."""
from __future__ import annotations

import json
import subprocess
import time

import pytest
import serial

from omnigen.run import harness

pytestmark = pytest.mark.simavr

BYTE_CYCLES = 4576              # simavr: 11 bits a byte at 38400 baud, 16 MHz (docs/harness.md)


@pytest.fixture(scope="module")
def fixture_elf():
    subprocess.run(["make", "-s", "harness"], check=True)
    return "build/harness/fixture.elf"


@pytest.fixture
def ctl(fixture_elf):
    with harness.Control(fixture_elf) as c:
        yield c


def ask(ctl, text: str, max_s: float = 0.2) -> list[str]:
    """Send a line to the fixture and run until its answer is out."""
    ctl.lines()                                                 # what came before: not ours
    ctl.uart(text.encode("latin-1") + b"\n")
    lines = []
    end = ctl.cycle + ctl.cycles(max_s)
    while not lines and ctl.cycle < end:
        ctl.run_to(end, until=("tx",))
        lines += ctl.lines()
    return lines


def test_time_moves_only_inside_run(ctl):
    assert ctl.freq_hz == 16_000_000 and ctl.cycle == 0
    assert ctl.state()["cycle"] == 0
    r = ctl.run_to(123_457)
    # the core stops at the first instruction boundary at or after the target
    assert r["stop"] == "cycle" and 123_457 <= r["cycle"] < 123_457 + 8
    assert ctl.state()["cycle"] == r["cycle"]
    r2 = ctl.run_for(0.001)
    assert r2["cycle"] >= r["cycle"] + 16_000


def test_uart_input_lands_at_the_cycle_run_to_and_output_reads_back(ctl):
    ctl.run_to(3_200_000)
    assert ctl.lines() == ["boot:mcucsr=01 ee0=FF"]          # power-on at start
    ctl.events()
    sent_at = ctl.cycle
    assert ask(ctl, "hello \x01") == ["echo:hello \x01"]
    ev = ctl.events()
    rx = [e for e in ev if e["ev"] == "uart_rx"]
    assert [(e["t"], e["src"], e["text"]) for e in rx] == [(sent_at, "control", "hello \x01\n")]
    tx = [e for e in ev if e["ev"] == "uart_tx"]
    assert tx[-1]["line"] == "echo:hello \x01"
    # the reply cannot start before the 8 bytes have arrived at the line rate
    assert tx[-1]["t"] >= sent_at + 8 * BYTE_CYCLES
    assert ctl.tx().startswith(b"boot:mcucsr=01 ee0=FF\r\n")
    assert ctl.events() == [] or all(e["t"] >= tx[-1]["t"] for e in ctl.events())


def test_run_until_pwm_stops_at_the_switch(ctl):
    ctl.run_to(3_200_000)
    assert ctl.motors_on()
    ctl.events()
    ctl.uart(b"!moff\n")
    r = ctl.run_for(0.1, until=("pwm",))
    assert r["stop"] == "pwm"
    st = ctl.state()["motor"]
    assert [m["pwm"] for m in st] == [0, 1]                   # stopped at the first of the two writes
    ctl.run_for(0.001)
    assert not ctl.motors_on()
    pwm = [e for e in ctl.events() if e["ev"] == "pwm"]
    assert [(e["ch"], e["on"]) for e in pwm] == [(0, 0), (1, 0)] and pwm[0]["t"] <= r["cycle"]


def test_ir_poke_and_pin_levels(ctl):
    ctl.run_to(1_600_000)
    assert ask(ctl, "!ir") == ["ir:1111"]
    ctl.ir(2, 0)
    ctl.ir("PA0", 0)
    assert ctl.state()["ir"] == [0, 1, 0, 1]
    assert ask(ctl, "!ir") == ["ir:0101"]
    assert [(e["ch"], e["level"]) for e in ctl.events() if e["ev"] == "ir"] == [(2, 0), (0, 0)]


def test_eeprom_read_and_write(ctl):
    ctl.run_to(1_600_000)
    assert ask(ctl, "!ew 17 165") == ["ew:ok"]
    assert ctl.eeprom(16, 3) == b"\xff\xa5\xff"
    ctl.eeprom_write(100, b"\x12\x34")
    assert ask(ctl, "!er 101") == ["er:101=52"]
    assert len(ctl.eeprom()) == 4096


def test_reset_and_power_cut_as_the_firmware_sees_them(ctl):
    ctl.run_to(1_600_000)
    ask(ctl, "!ew 0 7")
    # the firmware's write is durable once its write time (3.4 ms from EEWE) is over; the reply
    # is out ~2 ms after EEWE, so wait out the rest before the reset (a reset inside it: below)
    ctl.run_for(0.004)
    ctl.lines()
    ctl.reset()
    ctl.run_for(0.05)
    assert ctl.lines() == ["boot:mcucsr=02 ee0=07"]          # EXTRF, EEPROM kept
    ctl.power()
    ctl.run_for(0.05)
    assert ctl.lines() == ["boot:mcucsr=01 ee0=07"]          # PORF, EEPROM kept
    causes = [e["cause"] for e in ctl.events() if e["ev"] == "reset"]
    assert causes == ["control", "power"]
    r = ctl.run_for(0.05, until=("reset",))
    assert r["stop"] == "cycle"


def test_a_reset_inside_the_firmwares_eeprom_write_leaves_the_byte_erased(ctl):
    ctl.run_to(1_600_000)
    ask(ctl, "!ew 0 7")                    # answered while the byte is still being written
    assert ctl.eeprom(0, 1) == b"\x07"     # simavr stored it at once ...
    ctl.events()
    ctl.reset()
    ctl.run_for(0.05)
    assert ctl.lines() == ["boot:mcucsr=02 ee0=FF"]          # ... a reset inside the 3.4 ms tears it
    torn = [e for e in ctl.events() if e["ev"] == "eeprom_torn"]
    assert [(e["addr"], e["by"]) for e in torn] == [(0, "reset")]


def test_a_poke_over_a_byte_being_written_is_not_torn(ctl):
    ctl.run_to(1_600_000)
    ask(ctl, "!ew 0 7")                    # still being written ...
    ctl.eeprom_write(0, b"\x09")           # ... when the control channel writes over it
    ctl.reset()
    ctl.run_for(0.05)
    assert ctl.lines() == ["boot:mcucsr=02 ee0=09"]          # the poke is not a firmware write
    assert [e for e in ctl.events() if e["ev"] == "eeprom_torn"] == []


def test_until_reset_catches_the_watchdog(ctl):
    ctl.run_to(1_600_000)
    ctl.uart(b"!wdt\n")
    r = ctl.run_for(1.0, until=("reset",))
    assert r["stop"] == "reset"
    assert [e["cause"] for e in ctl.events() if e["ev"] == "reset"] == ["watchdog"]


@pytest.mark.parametrize("line, fragment", [
    ("run", "expected a cycle"),
    ("run 12x", "expected a cycle"),
    ("run +5 until tx,bogus", "unknown event 'bogus'"),
    ("uart 123", "hex digits"),
    ("uart zz", "hex digits"),
    ("ir 9 0", "SENSOR: 0..3"),
    ("ir 0 2", "SENSOR"),
    ("pin PZ9 1", "pin PXn"),
    ("ee 4090 100", "4096-byte EEPROM"),
    ("ee_write 0 abc", "ee_write ADDR HEX"),
    ("reset now", "takes no arguments"),
    ("fly", "unknown command 'fly'"),
])
def test_refused_commands_name_the_problem_and_change_nothing(ctl, line, fragment):
    ctl.run_to(1000)
    before = ctl.state()["cycle"]
    with pytest.raises(harness.ControlError, match=fragment):
        ctl.command(line)
    assert ctl.state()["cycle"] == before                      # the channel goes on


def test_raw_protocol_is_one_json_line_per_command(fixture_elf):
    proc = subprocess.run([str(harness.harness_binary()), "--elf", fixture_elf, "--control"],
                          input="run 1000\n\nstate\nbogus\nquit\nstate\n", capture_output=True,
                          text=True, timeout=30)
    replies = [json.loads(line) for line in proc.stdout.splitlines()]
    assert proc.returncode == 0, proc.stderr
    assert [r["ok"] for r in replies] == [True, True, True, False, True]   # hello .. quit; none after
    assert replies[0]["hello"] == "omnigen-sim control" and replies[0]["protocol"] == 1


def test_trace_copy_holds_every_event_once(fixture_elf, tmp_path):
    trace = tmp_path / "t.jsonl"
    with harness.Control(fixture_elf, trace=trace) as c:
        c.run_to(800_000)
        first = c.events()
        c.run_to(1_600_000)
    events = [json.loads(line) for line in trace.read_text().splitlines()]
    assert events[:len(first)] == first
    assert events[0]["ev"] == "start" and events[-1]["ev"] == "end"
    assert events[-1]["reason"] == "quit"
    tr = harness.parse_trace(trace.read_text())
    assert len(tr.servo[0][0]) == 5                            # 0.1 s of 20 ms frames


def test_paced_pty_mode_takes_commands_as_they_arrive(fixture_elf):
    with harness.Control(fixture_elf, pty=True) as c:
        assert c.pty.startswith("/dev/")
        with pytest.raises(harness.ControlError, match="paced"):
            c.run_to(10**9)
        with serial.Serial(c.pty, 38400, timeout=2) as port:
            time.sleep(0.2)
            port.reset_input_buffer()                          # the boot line
            c.ir(1, 0)
            port.write(b"!ir\n")
            assert port.readline() == b"ir:1011\r\n"
            c.reset()
            assert port.readline() == b"boot:mcucsr=02 ee0=FF\r\n"
        assert c.state()["cycle"] > 0


def test_pace_runs_the_pty_faster_and_the_sim_clock_follows_it(fixture_elf):
    """--pace 4: the pty run goes at most 4 simulated seconds a wall second from its start (held
    back to that, never ahead; a loaded machine may run it slower); the client's clock reads
    simulated time, so its sleep lasts simulated seconds whatever the pace."""
    from omnigen.link.session import WallClock, robot_clock
    started = time.monotonic()                # before the harness: its pace counts from later
    with harness.Control(fixture_elf, pty=True, args=["--pace", "4"]) as c:
        clock = c.clock()
        sim0 = clock.monotonic()
        clock.sleep(1.0)
        sim = clock.monotonic()
        wall = time.monotonic() - started
        assert sim - sim0 >= 1.0
        # never ahead of the pace (a run held up by a loaded machine catches up, up to it);
        # the pace is checked every simulated millisecond
        assert sim <= 4 * wall + 0.002, (sim, wall)
        from omnigen.link import session as link
        with robot_clock(clock):
            assert link._ROBOT_CLOCKS[-1] is clock          # what a link opened here times by
        assert isinstance(link._ROBOT_CLOCKS[-1], WallClock)


@pytest.mark.parametrize("value", ["0", "-1", "fast", "2000"])
def test_a_bad_pace_is_one_error_line(fixture_elf, value):
    proc = subprocess.run([str(harness.harness_binary()), "--elf", fixture_elf, "--pty", "--pace", value],
                          capture_output=True, text=True, timeout=20)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip().splitlines() == [f"omnigen-sim: error: bad value '{value}' for --pace"
                                                 + (" (0 < X <= 1000)" if value in ("0", "2000") else "")]


def test_sim_pty_control_takes_commands_on_stdin():
    """`omnigen sim --pty --control`: the harness's commands on stdin while a client uses the pty
    (an obstacle poked, a reset), one JSON reply each on stdout."""
    import os
    import sys

    from conftest import REPO
    proc = subprocess.Popen([sys.executable, "-m", "omnigen.cli", "sim", "--pty", "--control", "--line", "150"],
                            cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, bufsize=1, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        port_name = proc.stdout.readline().strip()
        assert port_name.startswith("/dev/"), proc.stderr.read() if proc.poll() is not None else port_name
        assert json.loads(proc.stdout.readline())["hello"] == "omnigen-sim control"
        with serial.Serial(port_name, 38400, timeout=2) as port:
            time.sleep(0.5)
            proc.stdin.write("ir 0 0\n")
            proc.stdin.flush()
            assert json.loads(proc.stdout.readline())["ok"]
            time.sleep(0.1)
            port.reset_input_buffer()
            port.write(b"?\n")
            status = port.readline().decode()
            assert " ir=1000 " in status, status              # FL sees the obstacle
            proc.stdin.write("state\n")
            proc.stdin.flush()
            assert json.loads(proc.stdout.readline())["ir"] == [0, 1, 1, 1]
        proc.stdin.write("quit\n")
        proc.stdin.flush()
        assert json.loads(proc.stdout.readline())["ok"]
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_sim_control_needs_pty():
    from conftest import assert_one_error_line, run_omnigen
    assert_one_error_line(run_omnigen("sim", "--control", "--line", "150"), "--control", "--pty")
