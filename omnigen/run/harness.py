"""Run a compiled ELF in the simavr harness (harness/, docs/harness.md) and read its trace.

The harness is C linked against libsimavr; `harness_binary()` builds it with host gcc from the
shipped sources when it is missing or older than them, so an installed omnigen can simulate
too. `run()` writes the scripts, runs it unpaced for a simulated time and parses the JSON-lines
trace into arrays.
"""
from __future__ import annotations

import fcntl
import json
import os
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import progress
from ..model.chassis import MODULES
from ..errors import UserError
from ..resources import harness_dir
from ..target import F_CPU_HZ
from .toolchain import HARNESS_CC, HARNESS_CFLAGS, HARNESS_LDLIBS, elf_part



def harness_binary(build_dir: str | Path = "build") -> Path:
    """build/harness/omnigen-sim, (re)built from the shipped sources when stale."""
    out = Path(build_dir) / "harness" / "omnigen-sim"
    sources = sorted(harness_dir().glob("*.c"))
    headers = sorted(harness_dir().glob("*.h"))
    newest = max(p.stat().st_mtime for p in sources + headers)
    if _current(out, newest):
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    # one build at a time (parallel test workers, two commands at once): the others wait for it
    with open(out.parent / ".omnigen-sim.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if _current(out, newest):
            return out
        tmp = out.with_name(f"{out.name}.tmp{os.getpid()}")     # renamed into place: make's build too
        proc = subprocess.run([HARNESS_CC, *HARNESS_CFLAGS, "-o", str(tmp), *map(str, sources), *HARNESS_LDLIBS],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            raise UserError(f"building the simulator harness failed (got: {proc.stderr.strip().splitlines()[-1:]}; "
                            "expected gcc and libsimavr-dev installed: apt-get install gcc libsimavr-dev)")
        os.replace(tmp, out)
    return out


def _current(out: Path, newest_source: float) -> bool:
    try:
        return out.stat().st_mtime >= newest_source
    except OSError:
        return False


def part_args(elf: str | Path) -> list[str]:
    """The harness's part options for an ELF: the simavr core of the part it was linked for, and
    the addresses of what that core leaves out (the reset flags, EECR: omnigen.mcu's
    harness_addrs). [] for a file that names no known part: the harness then says what is wrong."""
    try:
        part = elf_part(Path(elf))
    except UserError:
        return []
    a = part.harness_addrs
    return ["--mcu", part.simavr_core, "--reset-flags", hex(a["RESET_FLAGS"]), "--eecr", hex(a["EECR"])]


def pin_args(robot) -> list[str]:
    """The harness's pin lists from the robot's wiring (module order FL, FR, RL, RR), and its
    line rate (on a pty, input at another rate is refused)."""
    p = robot.pins
    mods = MODULES
    return ["--servo", ",".join(p.servo[m].name for m in mods),
            "--motor", f"{p.motor_left.name},{p.motor_right.name}",
            "--dir", ",".join(p.dir[m].name for m in mods),
            "--ir", ",".join(p.ir[m].name for m in mods),
            "--ir-idle", "1" if robot.ir.active_low else "0",
            "--baud", str(robot.mcu.baud)]


def _escape(data: bytes) -> str:
    """Bytes as the UART script's text: printable ASCII as is, everything else \\xNN."""
    out = []
    for b in data:
        if 32 <= b < 127 and b not in (ord("\\"),):
            out.append(chr(b))
        else:
            out.append(f"\\x{b:02x}")
    return "".join(out)


def adc_script(points) -> str:
    """The --adc-script text of analog inputs [(t_s, channel 0..7, millivolts)]."""
    return "".join(f"{float(t)!r} {int(ch)} {float(mv)!r}\n" for t, ch, mv in points)


@dataclass
class Trace:
    freq_hz: int
    servo: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)   # per ch: (t_cycles, width_cycles)
    motor: list[dict[str, np.ndarray]] = field(default_factory=list)          # per ch: t, duty, high, pulse_duty
    dir: list[list[tuple[int, int]]] = field(default_factory=list)            # per ch: (t, level)
    probe: list[tuple[int, str, int]] = field(default_factory=list)           # (t, pin, level)
    uart_tx: list[tuple[int, str]] = field(default_factory=list)              # (t, line)
    uart_rx: list[tuple[int, bytes]] = field(default_factory=list)            # (t, bytes handed to the UART)
    pwm: list[tuple[int, int, int]] = field(default_factory=list)             # (t, motor ch, on): COM writes
    adc: list[tuple[int, int, float, int]] = field(default_factory=list)      # (t, ch, mV, code): a new code sampled
    resets: list[tuple[int, str]] = field(default_factory=list)
    eeprom_torn: list[tuple[int, int]] = field(default_factory=list)          # (t, address) left erased
    isr: list[tuple[int, int, int]] = field(default_factory=list)               # (first cycle, cycle after, vector)
    end: dict = field(default_factory=dict)

    def lines(self) -> list[str]:
        return [line for _, line in self.uart_tx]


def parse_trace(text: str) -> Trace:
    return trace_of_events([json.loads(line) for line in text.splitlines() if line.strip()])


def trace_of_events(events: list[dict]) -> Trace:
    """A Trace from the trace's events (the `start` event first), as a file or `events` gives them."""
    start = events[0]
    tr = Trace(freq_hz=start["freq_hz"])
    n_servo, n_motor, n_dir = len(start["servo"]), len(start["motor"]), len(start["dir"])
    servo = [([], []) for _ in range(n_servo)]
    motor = [{"t": [], "duty": [], "high": [], "pulse_duty": []} for _ in range(n_motor)]
    tr.dir = [[] for _ in range(n_dir)]
    for e in events:
        ev = e["ev"]
        if ev == "servo":
            servo[e["ch"]][0].append(e["t"])
            servo[e["ch"]][1].append(e["width_cycles"])
        elif ev == "motor":
            m = motor[e["ch"]]
            m["t"].append(e["t"])
            m["duty"].append(e["duty"])
            m["high"].append(e["high_cycles"])
            pd = e["pulse_cycles"] / e["period_cycles"] if "period_cycles" in e else np.nan
            m["pulse_duty"].append(pd)
        elif ev == "dir":
            tr.dir[e["ch"]].append((e["t"], e["level"]))
        elif ev == "probe":
            tr.probe.append((e["t"], e["pin"], e["level"]))
        elif ev == "uart_tx":
            tr.uart_tx.append((e["t"], e["line"]))
        elif ev == "uart_rx":
            tr.uart_rx.append((e["t"], e["text"].encode("latin-1")))
        elif ev == "pwm":
            tr.pwm.append((e["t"], e["ch"], e["on"]))
        elif ev == "isr":
            tr.isr.append((e["t"], e["end"], e["v"]))
        elif ev == "adc":
            tr.adc.append((e["t"], e["ch"], e["mv"], e["code"]))
        elif ev == "reset":
            tr.resets.append((e["t"], e["cause"]))
        elif ev == "eeprom_torn":
            tr.eeprom_torn.append((e["t"], e["addr"]))
        elif ev == "end":
            tr.end = e
    tr.servo = [(np.array(t, dtype=np.int64), np.array(w, dtype=np.int64)) for t, w in servo]
    tr.motor = [{k: np.array(v) for k, v in m.items()} for m in motor]
    return tr


def _simulated_s(trace: Path, freq_hz: float) -> float:
    """The simulated time the trace has reached: its last complete line's cycle count."""
    try:
        with open(trace, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            lines = f.read().split(b"\n")[:-1]
    except OSError:
        return 0.0
    for line in reversed(lines):
        if line.startswith(b'{"t":'):
            digits = line[5:].split(b",", 1)[0]
            if digits.isdigit():
                return int(digits) / freq_hz
    return 0.0


def _run_with_bar(args: list[str], trace: Path, time_s: float, timeout_s: float) -> subprocess.CompletedProcess:
    """subprocess.run, with a bar of the simulated seconds the trace has reached (its buffer
    is written in pieces, so the bar moves in steps)."""
    import time
    with progress.bar("simavr", total=round(time_s, 1), unit="s") as b, \
            subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                out, err = proc.communicate(timeout=0.25)
                break
            except subprocess.TimeoutExpired:
                if time.monotonic() > deadline:
                    proc.kill()
                    raise
                b.set(round(min(time_s, _simulated_s(trace, F_CPU_HZ)), 1))
        b.set(round(time_s, 1))
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


def run(elf: str | Path, time_s: float, *, robot=None, uart: list[tuple[float, bytes]] = (),
        ir: list[tuple[float, int, int]] = (), eeprom: str | Path | None = None,
        reset_at: list[float] = (), probe: list[str] = (), adc: list[tuple[float, int, float]] = (),
        build_dir: str | Path = "build", timeout_s: float = 1800, isr: bool = False,
        extra: tuple[str, ...] = ()) -> Trace:
    """Run `elf` for `time_s` simulated seconds; returns the parsed trace. `adc`: the analog
    inputs as (t_s, channel 0..7, millivolts), linear between a channel's points; `isr`: trace
    every interrupt handler (Trace.isr); `extra`: more harness options (the gyro, a pin script)."""
    binary = harness_binary(build_dir)
    with tempfile.TemporaryDirectory(prefix="omnigen-sim-") as tmp:
        tmpd = Path(tmp)
        args = [str(binary), "--elf", str(elf), *part_args(elf), "--time-s", repr(float(time_s)),
                "--trace", str(tmpd / "trace.jsonl")]
        if robot is not None:
            args += pin_args(robot)
        if uart:
            (tmpd / "uart.txt").write_text("".join(f"{float(t)!r}\t{_escape(b)}\n" for t, b in uart), encoding="ascii")
            args += ["--uart-script", str(tmpd / "uart.txt")]
        if ir:
            (tmpd / "ir.txt").write_text("".join(f"{t!r} {ch} {lv}\n" for t, ch, lv in ir))
            args += ["--ir-scenario", str(tmpd / "ir.txt")]
        if adc:
            (tmpd / "adc.txt").write_text(adc_script(adc))
            args += ["--adc-script", str(tmpd / "adc.txt")]
        if eeprom is not None:
            args += ["--eeprom", str(eeprom)]
        for t in reset_at:
            args += ["--reset-at", repr(float(t))]
        if probe:
            args += ["--probe", ",".join(probe)]
        if isr:
            args += ["--isr-trace"]
        args += list(extra)
        if progress.shown():
            proc = _run_with_bar(args, tmpd / "trace.jsonl", time_s, timeout_s)
        else:
            proc = subprocess.run(args, capture_output=True, text=True, timeout=timeout_s)
        if proc.returncode != 0:
            raise UserError(f"simulator harness failed on {elf} (got: {proc.stderr.strip()}; "
                            "expected an ELF omnigen built for one of its MCU parts)")
        return parse_trace((tmpd / "trace.jsonl").read_text(encoding="utf-8"))


# ---- the control channel ------------------------------------------------------------------------
class ControlError(UserError):
    """The harness refused a control command, or went away."""


class Control:
    """A harness run driven through its control channel (`omnigen-sim --control`,
    docs/harness.md#control-channel): one command line out, one JSON reply line back.

    Without `pty` the run is driven: simulated time moves only inside `run_to`, so every input
    lands at an exact cycle (run to it, then act). With `pty=True` the run is paced to real time
    behind a pseudo-terminal (`self.pty`) and commands act at the cycle they arrive."""

    def __init__(self, elf: str | Path, *, robot=None, eeprom: str | Path | None = None,
                 pty: bool = False, trace: str | Path | None = None, build_dir: str | Path = "build",
                 args: list[str] = ()):
        binary = harness_binary(build_dir)
        cmd = [str(binary), "--elf", str(elf), *part_args(elf), "--control"]
        if robot is not None:
            cmd += pin_args(robot)
        if eeprom is not None:
            cmd += ["--eeprom", str(eeprom)]
        if pty:
            cmd += ["--pty"]
        if trace is not None:
            cmd += ["--trace", str(trace)]
        cmd += list(args)
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True, bufsize=1)
        self.pty = self._proc.stdout.readline().strip() if pty else None
        hello = self._read()
        self.hello: dict = hello
        self.freq_hz: int = hello["freq_hz"]
        self.cycle: int = hello["cycle"]
        self._log: list[dict] = []       # every trace event drained so far, for trace()
        self._unread = 0                 # where events() goes on in _log
        self._tx_seen = 0
        self._tx_partial = b""
        self._tx_lines: list[str] = []

    # -- plumbing
    def _read(self) -> dict:
        line = self._proc.stdout.readline()
        if not line:
            err = self._proc.stderr.read().strip() if self._proc.poll() is not None else ""
            raise ControlError(f"the simulator harness ended (got: {err or 'no reply'}; "
                               "expected a reply on its control channel)")
        reply = json.loads(line)
        if not reply.get("ok"):
            raise ControlError(f"harness control: {reply.get('error')}")
        return reply

    def raw(self, line: str) -> str:
        """Send one command line; its reply line as the harness wrote it (refusals too)."""
        try:
            self._proc.stdin.write(line + "\n")
            self._proc.stdin.flush()
        except (BrokenPipeError, OSError) as e:
            raise ControlError(f"the simulator harness went away ({e})") from None
        reply = self._proc.stdout.readline()
        if not reply:
            raise ControlError("the simulator harness ended (expected a reply on its control channel)")
        return reply.rstrip("\n")

    def command(self, line: str) -> dict:
        """Send one command line; its reply (an `ok: false` reply raises ControlError)."""
        try:
            self._proc.stdin.write(line + "\n")
            self._proc.stdin.flush()
        except (BrokenPipeError, OSError) as e:
            raise ControlError(f"the simulator harness went away ({e})") from None
        reply = self._read()
        if "cycle" in reply and "stop" in reply:
            self.cycle = reply["cycle"]
        return reply

    def batch(self, lines: list[str]) -> list[dict]:
        """Send several command lines at once, then read their replies (one each, in order): no
        round trip per command. A refused one raises ControlError once all replies are read. An
        `events` line's events count as returned by events() (and stay in trace())."""
        try:
            self._proc.stdin.write("".join(line + "\n" for line in lines))
            self._proc.stdin.flush()
        except (BrokenPipeError, OSError) as e:
            raise ControlError(f"the simulator harness went away ({e})") from None
        replies, refused = [], None
        for _ in lines:
            line = self._proc.stdout.readline()
            if not line:
                raise ControlError("the simulator harness ended (expected a reply on its control channel)")
            reply = json.loads(line)
            if not reply.get("ok"):
                refused = refused or ControlError(f"harness control: {reply.get('error')}")
            if "cycle" in reply and "stop" in reply:
                self.cycle = reply["cycle"]
            if "events" in reply:
                self._log += reply["events"]
                self._unread = len(self._log)
            replies.append(reply)
        if refused is not None:
            raise refused
        return replies

    def close(self) -> None:
        if self._proc.poll() is None:
            try:
                self.command("quit")
            except ControlError:
                pass
            try:
                self._proc.stdin.close()
            except OSError:
                pass
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        for f in (self._proc.stdout, self._proc.stderr):
            f.close()

    @property
    def exit_status(self) -> int | None:
        """The harness's exit status once it ended (None while it runs)."""
        return self._proc.poll()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- time
    def cycles(self, seconds: float) -> int:
        return round(seconds * self.freq_hz)

    def run_to(self, cycle: int, until: tuple[str, ...] = ()) -> dict:
        """Run to `cycle`, or until one of `until` ("tx" a line sent, "pwm" a motor output switched,
        "reset") happens first; the reply says which (`stop`)."""
        line = f"run {int(cycle)}" + (f" until {','.join(until)}" if until else "")
        return self.command(line)

    def run_for(self, seconds: float, until: tuple[str, ...] = ()) -> dict:
        return self.run_to(self.cycle + self.cycles(seconds), until)

    # -- inputs
    def uart(self, data: bytes) -> None:
        """Queue bytes into USART0 now; they reach the firmware at the line rate."""
        if data:
            self.command(f"uart {data.hex()}")

    def reset(self) -> None:
        """The reset pin (MCUCSR EXTRF); EEPROM and outputs as a scripted reset leaves them. A line
        the firmware was sending ends there (`lines()` drops it, as the trace marks it partial)."""
        self._take_tx()
        self.command("reset")
        self._tx_partial = b""

    def power(self) -> None:
        """A power cut and its return: SRAM cleared, MCUCSR PORF, EEPROM kept (a line being sent
        ends, as with `reset`)."""
        self._take_tx()
        self.command("power")
        self._tx_partial = b""

    def ir(self, sensor: int | str, level: int) -> None:
        self.command(f"ir {sensor} {int(level)}")

    def pin(self, name: str, level: int) -> None:
        self.command(f"pin {name} {int(level)}")

    def eeprom_write(self, addr: int, data: bytes) -> None:
        self.command(f"ee_write {addr} {data.hex()}")

    # -- state
    def state(self) -> dict:
        st = self.command("state")
        self.cycle = st["cycle"]
        return st

    def motors_on(self) -> bool:
        """Some motor output has its PWM connected."""
        return any(m["pwm"] for m in self.state()["motor"])

    def events(self) -> list[dict]:
        """The trace events since the last call (docs/harness.md#trace-format)."""
        self._drain()
        out, self._unread = self._log[self._unread:], len(self._log)
        return out

    def _drain(self) -> None:
        self._log += self.command("events")["events"]

    def events_from(self, index: int) -> list[dict]:
        """The run's trace events from the index-th on (the `start` event is the 0th), new ones
        fetched first; events() still returns each once."""
        self._drain()
        return self._log[index:]

    def trace(self) -> Trace:
        """The whole run's trace so far, from its `start` event (events() still returns what it
        has not returned yet)."""
        self._drain()
        return trace_of_events(self._log)

    def tx(self, start: int = 0) -> bytes:
        """The firmware's UART output from byte `start` on."""
        return bytes.fromhex(self.command(f"tx {int(start)}")["hex"])

    def _take_tx(self) -> None:
        data = self.tx(self._tx_seen)
        self._tx_seen += len(data)
        data = self._tx_partial + data
        *done, self._tx_partial = data.split(b"\n")
        self._tx_lines += [d.rstrip(b"\r").decode("latin-1") for d in done]

    def lines(self) -> list[str]:
        """Whole output lines (CR LF stripped) sent since the last call."""
        self._take_tx()
        out, self._tx_lines = self._tx_lines, []
        return out

    def seconds(self) -> float:
        """The simulated time now (a `state` round trip)."""
        return self.state()["cycle"] / self.freq_hz

    def clock(self) -> "SimClock":
        """This run's simulated time as a host clock (omnigen.link.session.robot_clock): a client that
        times the robot by it can pace the run faster than real time (`args=["--pace", "4"]`)."""
        return SimClock(self)

    def eeprom(self, addr: int = 0, length: int | None = None) -> bytes:
        line = f"ee {addr}" + (f" {length}" if length is not None else "")
        return bytes.fromhex(self.command(line)["hex"])


class SimClock:
    """A host clock (monotonic(), sleep(seconds)) that reads the simulated time of a run behind a
    pty (Control(pty=True)): waits last simulated seconds however fast the run is paced, and
    however slowly a loaded machine runs it."""

    POLL_S = 0.002

    def __init__(self, control: Control):
        self.control = control

    def monotonic(self) -> float:
        return self.control.seconds()

    def sleep(self, seconds: float) -> None:
        end = self.monotonic() + seconds
        while self.monotonic() < end:
            time.sleep(self.POLL_S)
