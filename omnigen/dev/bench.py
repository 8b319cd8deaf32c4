"""The benchmark behind `make bench` (docs/benchmark.md): exact simavr cycle counts of the
kinematics step, of the float baseline on the same inputs and of the real firmware's control
tick over the default spiral; flash, RAM, table and schedule bytes; the wall time of generation.

    omnigen bench [--robot FILE] [--firmware ELF] [--gen DIR] [--out FILE.json]   (hidden; make bench)

Everything is measured first, then build/bench.json (exactly BENCH_KEYS, docs/benchmark.md#files)
and build/bench-details.json (what docs/results.md shows beside it) are written and a table of
the targets printed. Cycles follow simavr's instruction timing (not silicon-checked).
"""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import jinja2
import numpy as np

from . import baseline, latency, tickcases
from ..gen import board, generate
from ..gen import sources as gen_sources
from ..run import harness, toolchain
from ..twin import kin
from ..plan import schedule, tables
from ..plan.compiled import compiled
from .. import mcu, target
from ..model import robot as robot_mod
from ..gen.codegen import banner, environment, write_files
from ..errors import UserError
from ..resources import default_robot, firmware_dir
from ..run.toolchain import FW_CC, FW_CFLAGS, FW_LDFLAGS, SCHEDULE_SYMBOL, sizes

INPUTS_FORMAT = 1
CALIBRATIONS = 16           # firmware/bench/bench_kin.c: BENCH_CALIBRATIONS
SWEEP_INPUTS = 1001         # uniform over [-kappa_max, +kappa_max]: 0 and both ends included
REDUCED_SWEEP_INPUTS = 51   # the tests' quick run
from ..generator_defaults import GENERATE_RUNS  # noqa: E402,F401 (`omnigen bench --help` states it)
# build/bench.json's contract (docs/benchmark.md#files): these keys, in this order, these types.
# The tick's figures are its own work over every case of omnigen.dev.tickcases (interrupt handlers
# inside a tick taken out), and each case's worst; the worst frame's interrupt load beside them.
TICK_CASES = ("spiral", "cusps_crab", "compact_rows", "drive_telemetry", "drive_upload", "settings_change",
              "battery")
BENCH_KEYS = (("kin_cycles_min", int), ("kin_cycles_max", int), ("tick_cycles_min", int),
              ("tick_cycles_max", int), *((f"tick_cycles_max_{c}", int) for c in TICK_CASES),
              ("isr_frame_cycles_max", int), ("float_kin_cycles_min", int), ("float_kin_cycles_max", int),
              ("speedup_worst", float), ("flash_bytes", int), ("ram_bytes", int),
              ("table_bytes", int), ("schedule_bytes", int), ("f_cpu_hz", int))
CLI_RUNS = 5
# The start-up figures (details' cli_start_s): `omnigen --help` to its exit, each link command
# to its first byte on the port (PORT: a pty nobody answers; the command is killed then).
PORT = "{port}"
CLI_COMMANDS = (("help", ["--help"]), ("status", ["status", "--port", PORT]),
                ("drive", ["drive", "--port", PORT, "--radius-mm", "inf", "--speed-mm-s", "0"]),
                ("stop", ["stop", "--port", PORT]), ("run", ["run", "--port", PORT]),
                ("monitor", ["monitor", "--port", PORT]), ("config", ["config", "--port", PORT]))
CLI_FIRST_BYTE_TIMEOUT_S = 30.0
# The suite's own record of its last whole run (tests/conftest.py writes it into build/).
SUITE_FILE = "test-suite.json"
# (bench.json key or details key -- a dotted one inside a details dict --, comparison, limit,
# unit): the targets of docs/benchmark.md#targets.
TARGETS = (("kin_cycles_max", "<=", 400, "cycles"), ("tick_cycles_max", "<=", 1000, "cycles"),
           ("speedup_worst", ">=", 30, "x"), ("flash_bytes", "<=", target.FLASH_BUDGET_BYTES, "B"),
           ("ram_bytes", "<=", target.RAM_BUDGET_BYTES, "B"), ("generate_s_median", "<=", 1.0, "s"),
           ("generate_cold_s_median", "<=", 2.0, "s"), ("cli_start_s.help", "<=", 0.25, "s"),
           *((f"cli_start_s.{c}", "<=", 0.25, "s") for c in ("status", "drive", "stop", "run", "monitor")),
           ("cli_start_s.config", "<=", 0.5, "s"), ("test_suite_s", "<=", 360.0, "s"))
# The sensors' build (docs/benchmark.md, "With the sensors"): the robot with a gyro and wheel
# encoders, the harness's MPU-6050 answering and both encoders stepping, through these cases.
SENSOR_CASES = ("spiral", "cusps_crab", "compact_rows", "drive_telemetry", "drive_upload", "settings_change")
SENSORS_REFERENCE = "zheng2013_sensors.toml"   # robots/: whose [imu] and [encoders] a robot without them gets
# A quadrature step a side every 547.3 µs (1410 counts a revolution at ~115 mm/s): no whole
# number of them a frame, so the edges sweep every phase of the tick rather than a lattice.
ENCODER_STEP_S = 547.3e-6
# avr-libc's vector numbers of the sensors' handlers: TWI, and INTn's n + 1 on both parts.
TWI_VECTOR = {"atmega128": 33, "atmega2560": 39}
TARGETS += (("sensors.tick_cycles_max", "<=", 1000, "cycles"),
            ("sensors.flash_bytes", "<=", target.flash_budget_bytes(sensors=True), "B"),
            ("sensors.ram_bytes", "<=", target.RAM_BUDGET_BYTES, "B"))
# kin_lookup is an inline dispatch (core/kin.h): the fast path, or the portable one after a run-time
# reversal; its window holds that test (a load, a test, a branch) and the two calls.
KIN_DISPATCH = ("kin_lookup_fast", "kin_lookup_portable")
WINDOWS = {"window_empty": None, "window_nop": "bench_nop", "window_kin": KIN_DISPATCH,
           "window_float": "float_kin_lookup", "window_tick": "sched_tick"}


def bench_dir() -> Path:
    return firmware_dir() / "bench"


# ---- inputs ---------------------------------------------------------------------------------------
def bench_inputs(table, sweep: int = SWEEP_INPUTS, nodes: bool = True) -> tuple[np.ndarray, list[str]]:
    """Ascending distinct kappa_q32 inputs and what they are: a uniform sweep of both signs
    through 0 to the table's ends, every node and node midpoint (nodes=True), one step beyond
    each end, far beyond (2x, the int32 extremes), and the tables' worst-accuracy curvature."""
    kmax = int(table.kappa_max_q32)
    sweep_vals = np.round(np.linspace(-kmax, kmax, sweep)).astype(np.int64)
    parts = [sweep_vals]
    lines = [f"uniform sweep: {sweep} values from -{kmax} to {kmax} (0 and both table ends included)"]
    if nodes:
        spacing = 2 ** table.layout.spacing_log2
        at = np.arange(table.nodes, dtype=np.int64) * spacing
        mids = at[:-1] + spacing // 2
        inside = np.concatenate([at, mids])
        inside = inside[inside <= kmax]
        parts += [inside, -inside]
        lines.append(f"every node and node midpoint within the table, both signs (spacing 2^{table.layout.spacing_log2})")
    beyond = np.array([kmax + 1, 2 * kmax, 2**31 - 1], dtype=np.int64)
    parts += [beyond, -beyond, np.array([-2**31, 1, -1], dtype=np.int64)]
    lines.append(f"beyond the table: +-{kmax + 1}, +-{2 * kmax}, +-(2^31 - 1), -2^31 (saturate at radius_min)")
    lines.append("nearly straight: +-1 (R = 4.3e9 mm)")
    worst = int(table.worst_kappa_q32)
    parts.append(np.array([worst, -worst], dtype=np.int64))
    lines.append(f"the tables' worst-accuracy curvature and its mirror: +-{abs(worst)}")
    values = np.unique(np.concatenate(parts))
    assert values.min() >= -2**31 and values.max() <= 2**31 - 1
    return values, lines


def render_inputs(rb, values, provenance, source_name: str) -> dict[str, str]:
    """{"bench_inputs.h": text} of the compiled robot `rb` (a Robot is compiled), from
    firmware/bench/bench_inputs.h.j2 (pure)."""
    rb = compiled(rb)
    robot, table = rb.robot, rb.table

    env = environment()
    env.loader = jinja2.FileSystemLoader(str(bench_dir()))
    text = env.get_template("bench_inputs.h.j2").render(
        banner=banner(source_name), robot=robot, count=len(values), values=[int(v) for v in values],
        kappa_max_q32=int(table.kappa_max_q32), radius_min_mm=float(table.radius_min_mm),
        nodes=int(table.nodes), provenance=provenance, format_version=INPUTS_FORMAT)
    return {"bench_inputs.h": text}


# ---- building the bench ELF ----------------------------------------------------------------------
def _run(cmd: list[str]) -> str:
    if not shutil.which(cmd[0]):
        raise UserError(f"{cmd[0]}: not found (got no {cmd[0]} on PATH; expected the AVR toolchain: "
                        "sudo apt-get install gcc-avr avr-libc binutils-avr)")
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0 or proc.stderr.strip():
        first = (proc.stderr or proc.stdout).strip().splitlines()[:1]
        raise UserError(f"{cmd[0]}: failed (got `{first[0] if first else proc.returncode}`; expected a "
                        f"warning-free run: try `{' '.join(cmd)}`)")
    return proc.stdout


@dataclass(frozen=True)
class BenchElf:
    elf: Path
    values: np.ndarray          # the inputs, in the order the ELF times them
    provenance: list


def build_bench(rb, source_name: str, out_dir: Path, sweep: int = SWEEP_INPUTS,
                nodes: bool = True) -> BenchElf:
    """Render the inputs, the tables, the default schedule, the board header and the float
    baseline into out_dir/gen, compile them with core/kin.c, core/sched.c, the firmware's schedule
    limits (run_limits.c) and firmware/bench/*.c using the firmware's flags (+ -lm for the
    baseline) and link out_dir/bench.elf. `rb`: the compiled robot (a Robot is compiled)."""
    rb = compiled(rb)
    robot, table = rb.robot, rb.table
    values, provenance = bench_inputs(table, sweep, nodes)
    files = dict(gen_sources.render_tables(robot, table, source_name))
    files.update(gen_sources.default_schedule_files(robot, source_name))
    files.update(board.render_board(robot, source_name, table))
    files.update(baseline.render_baseline(robot, source_name))
    files.update(render_inputs(rb, values, provenance, source_name))
    gen = out_dir / "gen"
    write_files(gen, files, parents=True)
    fw = firmware_dir()
    includes = [f"-I{gen}", f"-I{fw}", f"-I{fw / 'core'}", f"-I{bench_dir()}"]
    sources = [fw / "core" / "kin.c", fw / "core" / "sched.c", fw / "core" / "bytes.c", gen / "tables.c", gen / "schedule.c",
               gen / "float_kin.c", fw / "run_limits.c", *sorted(bench_dir().glob("*.c"))]
    objects = []
    for src in sources:
        obj = out_dir / "obj" / (src.stem + ".o")
        obj.parent.mkdir(parents=True, exist_ok=True)
        _run([FW_CC, *FW_CFLAGS, *includes, "-c", str(src), "-o", str(obj)])
        objects.append(str(obj))
    elf = out_dir / "bench.elf"
    _run([FW_CC, *FW_LDFLAGS, "-o", str(elf), *objects, "-lm"])
    return BenchElf(elf, values, provenance)


# ---- what is inside a window --------------------------------------------------------------------
_FUNC_RE = re.compile(r"^[0-9a-f]+ <([^>]+)>:$")
_INSN_RE = re.compile(r"^\s+[0-9a-f]+:\t(?:[0-9a-f]{2} )+\s*\t([^;]*?)\s*(?:;\s*(?:0x[0-9a-f]+ <([^>]+)>.*|.*))?$")


def disassembly(elf: Path) -> dict[str, list[str]]:
    """{function: [instruction text]} from avr-objdump -d; addresses and encodings dropped, a
    call's target by name (`call <kin_lookup>`)."""
    out = _run(["avr-objdump", "-d", str(elf)])
    funcs: dict[str, list[str]] = {}
    current = None
    for line in out.splitlines():
        m = _FUNC_RE.match(line)
        if m:
            current = funcs.setdefault(m.group(1), [])
            continue
        i = _INSN_RE.match(line)
        if i and current is not None:
            insn = re.sub(r"\s+", " ", i.group(1)).strip()
            if i.group(2) and insn.split()[0] in ("call", "rcall", "jmp", "rjmp"):
                insn = f"{insn.split()[0]} <{i.group(2)}>"
            current.append(insn)
    return funcs


def probe_instructions(bench_elf: Path) -> tuple[list[str], list[str]]:
    """(set, clear) instruction sequences of the probe, from window_empty."""
    body = disassembly(bench_elf).get("window_empty")
    if not body or body[-1] != "ret" or len(body) < 3:
        raise UserError(f"{bench_elf}: window_empty not found or not a leaf (got {body}; expected "
                        "the probe set and clear, then ret)")
    n = (len(body) - 1) // 2
    return body[:n], body[n:-1]


def check_windows(bench_elf: Path, windows: dict | None = None) -> tuple[list[str], list[str]]:
    """Every timed window is exactly: probe set, `call CALLEE`, probe clear, ret — nothing of the
    caller's own work can fall between the edges. Returns the probe's (set, clear) code."""
    funcs = disassembly(bench_elf)
    set_seq, clear_seq = probe_instructions(bench_elf)
    for name, callee in (WINDOWS if windows is None else windows).items():
        got = funcs.get(name, [])
        if isinstance(callee, tuple):       # a dispatch: only its test, its branches and the calls
            inner = got[len(set_seq):len(got) - len(clear_seq) - 1]
            calls = sorted(i for i in inner if i.startswith("call "))
            rest = [i for i in inner if not i.startswith("call ")]
            if got[:len(set_seq)] == set_seq and got[len(got) - len(clear_seq) - 1:] == clear_seq + ["ret"] \
                    and calls == sorted(f"call <{c}>" for c in callee) \
                    and all(i.split()[0] in ("lds", "and", "tst", "breq", "brne", "rjmp") for i in rest) \
                    and len(rest) <= 4:
                continue
            want = set_seq + ["lds", "and", "breq", *(f"call <{c}>" for c in callee), "rjmp"] + clear_seq + ["ret"]
            raise UserError(f"{bench_elf}: {name} is not a clean window (got {got}; expected about {want}: "
                            "the compiler moved code between the probe edges)")
        middle = [] if callee is None else [f"call <{callee}>"]
        want = set_seq + middle + clear_seq + ["ret"]
        if got != want:
            raise UserError(f"{bench_elf}: {name} is not a clean window (got {got}; expected {want}: "
                            "the compiler moved code between the probe edges)")
    return set_seq, clear_seq


def check_tick_probe(fw_elf: Path, set_seq: list[str], clear_seq: list[str]) -> None:
    """The firmware's control_tick sets and clears the probe with the very instructions the
    bench calibrated, so the same calibration applies to the tick."""
    body = disassembly(fw_elf).get("control_tick", [])
    text = "\n".join(body)
    if "\n".join(set_seq) not in text or "\n".join(clear_seq) not in text:
        raise UserError(f"{fw_elf}: control_tick does not write the probe as the bench calibrated "
                        f"(expected {set_seq} and {clear_seq} in it): rebuild both for the same robot")


# ---- probe windows --------------------------------------------------------------------------------
def probe_windows(trace, pin: str) -> tuple[np.ndarray, np.ndarray]:
    """(rise cycles, widths in cycles) of every high pulse on the probe pin, in order."""
    edges = sorted((t, lv) for t, p, lv in trace.probe if p == pin)
    levels = np.array([lv for _, lv in edges])
    t = np.array([c for c, _ in edges], dtype=np.int64)
    if len(edges) % 2 or np.any(levels[0::2] != 1) or np.any(levels[1::2] != 0):
        raise UserError(f"probe {pin}: edges do not alternate rise/fall ({len(edges)} edges; expected "
                        "pairs, starting low)")
    return t[0::2], t[1::2] - t[0::2]


def _hex_fields(line: str, n: int) -> list[int]:
    return [int(f, 16) for f in line.split()[1:1 + n]]


@dataclass
class KinRun:
    calibration_cycles: int          # the probe's own cost: an empty window
    call_cycles: int                 # an empty call and return, calibration subtracted
    values: np.ndarray               # inputs
    kin_cycles: np.ndarray           # per input, calibration subtracted
    float_cycles: np.ndarray
    kin_out: np.ndarray              # (N, 6): 4 OCRs, 2 ratios, as the AVR computed them
    float_out: np.ndarray
    sched_tick_cycles: np.ndarray    # per tick of the default schedule: sched_tick
    f_cpu_hz: int
    sim_wall_s: float


def run_bench(bench: BenchElf, robot, build_dir: Path | str = "build") -> KinRun:
    """Run the bench ELF in the harness; the counts of every window minus the calibration."""
    pin = board.probe_pin(robot)["pin"]
    n = len(bench.values)
    # Per input ~20k cycles of float and ~11k of report, per schedule tick ~1k; the ELF stops
    # itself when done.
    tr = harness.run(bench.elf, 2.0 + n * 0.004, robot=robot, probe=[pin], build_dir=build_dir)
    if tr.end.get("state") != "done":
        raise UserError(f"{bench.elf}: the benchmark did not finish (got state {tr.end.get('state')}; "
                        "expected it to sleep with interrupts off at the end)")
    lines = tr.lines()
    if len(lines) != n + 3 or lines[-1] != "end" or not lines[0].startswith("bench n="):
        raise UserError(f"{bench.elf}: unexpected report ({len(lines)} lines; expected {n + 3})")
    head = dict(f.split("=") for f in lines[0].split()[1:])
    if int(head["n"], 16) != n or int(head["cal"], 16) != CALIBRATIONS:
        raise UserError(f"{bench.elf}: built for other inputs (got {lines[0]!r}; expected n={n})")
    if not lines[-2].startswith("sched n="):
        raise UserError(f"{bench.elf}: the schedule did not open (got {lines[-2]!r})")
    steps = int(lines[-2].split()[1].split("=")[1], 16)
    rows = np.array([_hex_fields(line, 13) for line in lines[1:-2]], dtype=np.int64)
    kappa = np.where(rows[:, 0] >= 2**31, rows[:, 0] - 2**32, rows[:, 0])
    if not np.array_equal(kappa, bench.values):
        raise UserError(f"{bench.elf}: inputs reported back differ from the list it was built with")
    _, widths = probe_windows(tr, pin)
    want = 2 * CALIBRATIONS + 2 * n + steps
    if widths.size != want:
        raise UserError(f"probe {pin}: {widths.size} windows (expected {want})")
    cal = widths[:CALIBRATIONS]
    nop = widths[CALIBRATIONS:2 * CALIBRATIONS]
    if np.unique(cal).size != 1 or np.unique(nop).size != 1:
        raise UserError(f"probe {pin}: calibration windows differ ({sorted(set(cal.tolist()))}, "
                        f"{sorted(set(nop.tolist()))}; expected identical counts with interrupts off)")
    c = int(cal[0])
    kin = widths[2 * CALIBRATIONS:2 * CALIBRATIONS + 2 * n] - c
    sched = widths[2 * CALIBRATIONS + 2 * n:] - c
    return KinRun(calibration_cycles=c, call_cycles=int(nop[0]) - c, values=bench.values,
                  kin_cycles=kin[0::2], float_cycles=kin[1::2],
                  kin_out=rows[:, 1:7], float_out=rows[:, 7:13],
                  sched_tick_cycles=sched, f_cpu_hz=int(tr.freq_hz),
                  sim_wall_s=float(tr.end.get("wall_s", 0.0)))


def check_outputs(run: KinRun, rb) -> dict:
    """The AVR's kin_lookup equals the tables' bit-exact model on every input (else the bench
    timed something else); the float baseline's distance from the float64 model and from the
    tables, within the table's range. `rb`: the compiled robot (a Robot is compiled)."""
    rb = compiled(rb)
    robot, table = rb.robot, rb.table
    ocr, ratio = kin.kin_lookup(table, run.values)
    model = np.concatenate([ocr, ratio]).T
    bad = np.nonzero(np.any(run.kin_out != model, axis=1))[0]
    if bad.size:
        i = int(bad[0])
        raise UserError(f"kin_lookup on the AVR differs from omnigen.plan.tables' model at kappa_q32 "
                        f"{int(run.values[i])} (got {run.kin_out[i].tolist()}; expected {model[i].tolist()})")
    inside = np.abs(run.values) <= table.kappa_max_q32
    ideal, _ = tables.ideal_ocr(robot, run.values[inside])
    float_err = np.abs(run.float_out[inside, :4].T - ideal)
    fixed_err = np.abs(run.kin_out[inside, :4].T - ideal)
    diff = np.abs(run.float_out[inside, :4] - run.kin_out[inside, :4])
    return {"kin_equals_model": int(run.values.size),
            "float_max_error_ticks": round(float(float_err.max()), 4),
            "fixed_max_error_ticks": round(float(fixed_err.max()), 4),
            "float_vs_fixed_max_ticks": int(diff.max()),
            "float_vs_fixed_differ": int(np.count_nonzero(np.any(diff != 0, axis=1)))}


# ---- sizes ---------------------------------------------------------------------------------------
def symbol_sizes(elf: Path) -> dict[str, int]:
    out = _run(["avr-nm", "-S", "--size-sort", str(elf)])
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 4:
            sizes[parts[3]] = int(parts[1], 16)
    return sizes


def firmware_sizes(fw_elf: Path, gen_dir: Path, table, schedule_bytes: int) -> dict[str, int]:
    """Flash and RAM of the ELF (avr-size), table and schedule bytes of what the generator makes
    of the robot, checked against the sizes of those arrays in the ELF (a stale build would
    differ)."""
    s = sizes(fw_elf)
    table_bytes = table.table_bytes
    sym = symbol_sizes(fw_elf)
    for name, want in (("kin_nodes", table_bytes), ("schedule_image", schedule_bytes)):
        if sym.get(name) != want:
            raise UserError(f"{fw_elf}: {name} is {sym.get(name)} bytes but {gen_dir} says {want} "
                            "(got a firmware built from other generated data; expected make firmware)")
    # flash: the firmware's own (code, tables, data), the built-in schedule reported apart
    return {"flash_bytes": s.flash - sym.get(SCHEDULE_SYMBOL, 0), "ram_bytes": s.ram, "table_bytes": table_bytes,
            "schedule_bytes": schedule_bytes, "text_bytes": s.text, "data_bytes": s.data,
            "bss_bytes": s.bss, "noinit_bytes": s.noinit}


def check_firmware_robot(gen_dir: Path, robot) -> None:
    """The generated directory records the robot file it came from (omnigen.gen.generate)."""
    record = generate.recorded_inputs(gen_dir) or {}
    if record.get("robot_sha256") != robot.sha256 or record.get("path_options", {}).keys() - {"planner"}:
        raise UserError(f"{gen_dir}: generated for another robot file or path (got {record.get('robot', 'nothing')} "
                        f"{record.get('path_options', {})}; expected {robot.path} and the default path: make firmware "
                        "ROBOT=…)")


# ---- host-side generation time ------------------------------------------------------------------
def generate_command(robot_arg: str | None, out: Path) -> list[str]:
    """`omnigen generate` into out/gen."""
    robot = ["--robot", robot_arg] if robot_arg else []
    return [*omnigen_command(), "generate", *robot, "--out", str(out / "gen")]


def time_generate(robot_arg: str | None, runs: int = GENERATE_RUNS,
                  cold: bool = False) -> tuple[list[float], list[str]]:
    """Wall-clock seconds of each run (a fresh process and output directory each time), with
    the generation cache (omnigen.gen.gencache) of a temporary directory: warm (one untimed run
    fills it first) or `cold` (empty for every run). Other work on the machine slows it:
    details_json records the load average beside it."""
    times, cmd = [], []
    with tempfile.TemporaryDirectory(prefix="omnigen-gencache-") as cache:
        if not cold:
            with tempfile.TemporaryDirectory(prefix="omnigen-gen-") as tmp:
                _generate(generate_command(robot_arg, Path(tmp)), Path(cache) / "warm")
        for i in range(runs):
            with tempfile.TemporaryDirectory(prefix="omnigen-gen-") as tmp:
                cmd = generate_command(robot_arg, Path(tmp))
                run_cache = Path(cache) / (f"cold{i}" if cold else "warm")
                times.append(_generate(cmd, run_cache))
    return times, [Path(cmd[0]).name, *cmd[1:-2], "--out", "DIR"]


def _generate(cmd: list[str], cache: Path) -> float:
    from ..gen.gencache import CACHE_ENV
    env = {**os.environ, CACHE_ENV: str(cache)}
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    took = time.perf_counter() - t0
    if proc.returncode != 0:
        raise UserError(f"{' '.join(cmd[1:3])}: failed (got `{proc.stderr.strip()}`; expected exit 0)")
    return took


def omnigen_command() -> list[str]:
    """The venv's `omnigen` script when there is one (what a user starts), else python -m."""
    exe = Path(sys.executable).with_name("omnigen")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "omnigen.cli"]


def time_cli_start(runs: int = CLI_RUNS) -> dict[str, float]:
    """Median seconds over `runs` fresh processes of each of CLI_COMMANDS: from starting the
    process to --help's exit, or to a link command's first byte on the port (a new pty, which
    nothing answers; the command is killed once the byte came)."""
    out = {}
    for name, args in CLI_COMMANDS:
        times = [_start_time(args) for _ in range(runs)]
        out[name] = round(statistics.median(times), 3)
    return out


def _start_time(args: list[str]) -> float:
    import select
    if PORT not in args:
        t0 = time.perf_counter()
        proc = subprocess.run([*omnigen_command(), *args], capture_output=True, text=True)
        took = time.perf_counter() - t0
        if proc.returncode != 0:
            raise UserError(f"omnigen {' '.join(args)}: failed (got `{proc.stderr.strip()}`; expected exit 0)")
        return took
    master, slave = os.openpty()
    try:
        port = os.ttyname(slave)
        t0 = time.perf_counter()
        proc = subprocess.Popen([*omnigen_command(), *(port if a == PORT else a for a in args)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
        try:
            ready, _, _ = select.select([master], [], [], CLI_FIRST_BYTE_TIMEOUT_S)
            took = time.perf_counter() - t0
        finally:
            proc.kill()
            _, err = proc.communicate()
        if not ready:
            raise UserError(f"omnigen {args[0]}: wrote nothing to the port in {CLI_FIRST_BYTE_TIMEOUT_S:g} s "
                            f"(got `{err.decode(errors='replace').strip()}`; expected its first line)")
        return took
    finally:
        os.close(master)
        os.close(slave)


def suite_seconds(build_dir: Path) -> float | None:
    """The wall time of the suite's last whole run (build/test-suite.json), or None."""
    try:
        record = json.loads((Path(build_dir) / SUITE_FILE).read_text(encoding="utf-8"))
        seconds = record["seconds"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return round(float(seconds), 1) if isinstance(seconds, (int, float)) and math.isfinite(seconds) else None


# Where generation's time goes, in one fresh process: what `omnigen generate` does, phase by phase.
_PHASES = r"""
import json, sys, time
t0 = time.perf_counter()
from omnigen.gen import board, codegen, generate, sources
from omnigen.model import kinematics
from omnigen.plan import schedule, tables
from omnigen.model.robot import load
from omnigen.resources import default_robot
from omnigen.allocator import keep_freed_memory
t1 = time.perf_counter()
keep_freed_memory()         # as omnigen generate does before it computes
robot = load(sys.argv[1] if len(sys.argv) > 1 else default_robot())
table = tables.tables_for(robot)
t2 = time.perf_counter()
sched = schedule.schedule_for(robot, schedule.default_path(robot))
t3 = time.perf_counter()
files = dict(sources.render_tables(robot, table, "robot"))
files.update(sources.render_schedule(sched, "robot"))
files.update(board.render_board(robot, "robot", table))
t4 = time.perf_counter()
print(json.dumps({"imports": t1 - t0, "tables": t2 - t1, "schedule": t3 - t2, "render": t4 - t3}))
"""


def generate_phases(robot_arg: str | None) -> dict[str, float]:
    """Seconds of each phase of generation (imports, table search, schedule fit, rendering)."""
    proc = subprocess.run([sys.executable, "-c", _PHASES, *([robot_arg] if robot_arg else [])],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise UserError(f"timing the generation phases failed (got `{proc.stderr.strip().splitlines()[-1:]}`)")
    return {k: round(v, 3) for k, v in json.loads(proc.stdout).items()}


# ---- the whole benchmark --------------------------------------------------------------------------
def bench_json(kin: KinRun, ticks: dict, sizes: dict) -> dict:
    """build/bench.json's contract, exactly: BENCH_KEYS in that order and those types. `ticks`:
    {case name: tickcases.CaseResult}."""
    kin_max, float_max = int(kin.kin_cycles.max()), int(kin.float_cycles.max())
    every = np.concatenate([r.own_cycles for r in ticks.values()])
    out = {"kin_cycles_min": int(kin.kin_cycles.min()), "kin_cycles_max": kin_max,
           "tick_cycles_min": int(every.min()), "tick_cycles_max": int(every.max()),
           **{f"tick_cycles_max_{c}": int(ticks[c].own_cycles.max()) for c in TICK_CASES},
           "isr_frame_cycles_max": max(r.isr_frame_max_cycles for r in ticks.values()),
           "float_kin_cycles_min": int(kin.float_cycles.min()), "float_kin_cycles_max": float_max,
           "speedup_worst": round(float_max / kin_max, 2),
           "flash_bytes": sizes["flash_bytes"], "ram_bytes": sizes["ram_bytes"],
           "table_bytes": sizes["table_bytes"], "schedule_bytes": sizes["schedule_bytes"],
           "f_cpu_hz": kin.f_cpu_hz}
    check_bench_json(out)
    return out


def check_bench_json(data: dict) -> None:
    keys = [k for k, _ in BENCH_KEYS]
    if list(data) != keys:
        raise UserError(f"bench.json: keys {list(data)} (expected exactly {keys})")
    for k, typ in BENCH_KEYS:
        if type(data[k]) is not typ or (typ is float and not math.isfinite(data[k])):
            raise UserError(f"bench.json: {k} = {data[k]!r} (expected a finite {typ.__name__})")


def _at(values, cycles, pick) -> int:
    return int(values[int(pick(cycles))])


def details_json(kin: KinRun, ticks: dict, sizes: dict, outputs: dict, table,
                 generate_s: list[float], generate_cmd: list[str], tick_probe: list[str],
                 generate_phases_s: dict, generate_cold_s: list[float] | None = None,
                 cli_start_s: dict | None = None, test_suite_s: float | None = None) -> dict:
    inside = np.abs(kin.values) <= table.kappa_max_q32
    return {
        "inputs": int(kin.values.size), "inputs_in_table": int(np.count_nonzero(inside)),
        "calibration_cycles": kin.calibration_cycles, "call_cycles": kin.call_cycles,
        "probe_instructions": tick_probe,
        "kin_worst_kappa_q32": _at(kin.values, kin.kin_cycles, np.argmax),
        "kin_best_kappa_q32": _at(kin.values, kin.kin_cycles, np.argmin),
        "kin_cycles_mean": round(float(kin.kin_cycles.mean()), 1),
        "kin_cycles_in_table_max": int(kin.kin_cycles[inside].max()),
        "float_worst_kappa_q32": _at(kin.values, kin.float_cycles, np.argmax),
        "float_best_kappa_q32": _at(kin.values, kin.float_cycles, np.argmin),
        "float_cycles_mean": round(float(kin.float_cycles.mean()), 1),
        "float_cycles_in_table_max": int(kin.float_cycles[inside].max()),
        "float_cycles_in_table_min": int(kin.float_cycles[inside].min()),
        **outputs,
        "sched_tick_cycles_min": int(kin.sched_tick_cycles.min()),
        "sched_tick_cycles_max": int(kin.sched_tick_cycles.max()),
        "sched_tick_cycles_mean": round(float(kin.sched_tick_cycles.mean()), 1),
        "sched_steps": int(kin.sched_tick_cycles.size),
        "tick_cases": {name: r.report() for name, r in ticks.items()},
        "tick_count": sum(int(r.own_cycles.size) for r in ticks.values()),
        **{k: v for k, v in sizes.items() if k not in ("flash_bytes", "ram_bytes", "table_bytes", "schedule_bytes")},
        "generate_command": " ".join(generate_cmd),
        "generate_s": [round(t, 3) for t in generate_s],
        "generate_s_median": round(statistics.median(generate_s), 3),
        "generate_phases_s": generate_phases_s,
        "generate_load_avg": round(os.getloadavg()[0], 2), "cpu_count": os.cpu_count() or 1,
        **({"generate_cold_s": [round(t, 3) for t in generate_cold_s],
            "generate_cold_s_median": round(statistics.median(generate_cold_s), 3)} if generate_cold_s else {}),
        **({"cli_start_s": cli_start_s} if cli_start_s else {}),
        **({"test_suite_s": test_suite_s} if test_suite_s is not None else {}),
    }


def target_rows(bench: dict, details: dict | None,
                flash_budget: int = target.flash_budget_bytes()) -> list[tuple[str, str, str, str]]:
    """(quantity, measured, target, met/missed) for each of TARGETS; `flash_budget`: the benched
    robot's (target.flash_budget_bytes of its features)."""
    rows = []
    for key, op, limit, unit in TARGETS:
        limit = flash_budget if key == "flash_bytes" else limit     # the base budget in TARGETS
        value = bench.get(key, _dotted(details or {}, key))
        if value is None:
            rows.append((key, "not measured", f"{op} {limit:g} {unit}", "not measured"))
            continue
        ok = value <= limit if op == "<=" else value >= limit
        shown = f"{value:g} {unit}" if isinstance(value, float) else f"{value} {unit}"
        rows.append((key, shown, f"{op} {limit:g} {unit}", "met" if ok else "MISSED"))
    return rows


def _dotted(details: dict, key: str):
    value = details
    for part in key.split("."):
        value = value.get(part) if isinstance(value, dict) else None
    return value


def human_table(bench: dict, details: dict) -> str:
    f = bench["f_cpu_hz"]
    us = lambda c: f"{c * 1e6 / f:,.2f} µs"  # noqa: E731
    d = details
    lines = [
        f"omnigen benchmark (simavr, {mcu.part(d.get('part', mcu.DEFAULT_PART)).title} @ {f / 1e6:g} MHz; probe calibration "
        f"{d['calibration_cycles']} cycles subtracted, call + return {d['call_cycles']} cycles included)",
        f"  kin_lookup        {bench['kin_cycles_min']:6d} .. {bench['kin_cycles_max']:6d} cycles "
        f"({us(bench['kin_cycles_max'])} worst) over {d['inputs']} curvatures; "
        f"bit-exact with the tables' model on all of them",
        f"  float_kin_lookup  {bench['float_kin_cycles_min']:6d} .. {bench['float_kin_cycles_max']:6d} cycles "
        f"({us(bench['float_kin_cycles_max'])} worst), same inputs",
        f"  control tick      {bench['tick_cycles_min']:6d} .. {bench['tick_cycles_max']:6d} cycles "
        f"({us(bench['tick_cycles_max'])} worst) over {d['tick_count']} ticks of {len(d['tick_cases'])} cases, "
        f"interrupts inside a tick taken out; the worst frame's interrupt load "
        f"{bench['isr_frame_cycles_max']} cycles",
        *(f"    {name:<17} {c['min']:6d} .. {c['max']:6d} cycles (mean {c['mean']:g}, p99 {c['p99']}; "
          f"{c['max_with_isr']} with interrupts; {c['ticks']} ticks): {c['description']}"
          for name, c in d['tick_cases'].items()),
        *_sensor_lines(d.get("sensors")),
        f"  speedup (worst)   {bench['speedup_worst']:g}x",
        f"  flash {bench['flash_bytes']} B, RAM {bench['ram_bytes']} B, tables {bench['table_bytes']} B, "
        f"schedule {bench['schedule_bytes']} B",
        *(f"  on the {p['title']:<11} flash {p['flash_bytes']} B, RAM {p['ram_bytes']} B, control tick max "
          f"{p['tick_cycles_max']} cycles" for p in d.get("parts", {}).values()),
        f"  generate          median {d['generate_s_median']:.3f} s of {len(d['generate_s'])} runs "
        f"({', '.join(f'{t:.2f}' for t in d['generate_s'])}) `{d['generate_command']}`; one run's "
        f"phases: {', '.join(f'{k} {v:.2f} s' for k, v in d['generate_phases_s'].items())}; "
        f"load average {d['generate_load_avg']:g} on {d['cpu_count']} CPUs",
        *([f"  generate (cold)   median {d['generate_cold_s_median']:.3f} s of {len(d['generate_cold_s'])} runs, "
           "an empty cache each"] if "generate_cold_s" in d else []),
        *([f"  start-up          {', '.join(f'{k} {v:.3f} s' for k, v in d['cli_start_s'].items())} (median of "
           f"{CLI_RUNS} processes: --help to its exit, a link command to its first byte on the port)"]
          if "cli_start_s" in d else []),
        f"  test suite        " + (f"{d['test_suite_s']:g} s (build/{SUITE_FILE}: its last whole run)"
                                   if "test_suite_s" in d else f"not measured (no build/{SUITE_FILE}: run make test)"),
        "",
        f"  {'target':<24} {'measured':>14}  {'target':>12}  result",
    ]
    for name, shown, want, verdict in target_rows(bench, details):
        lines.append(f"  {name:<24} {shown:>14}  {want:>12}  {verdict}")
    return "\n".join(lines)


def _sensor_lines(sens: dict | None) -> list[str]:
    if not sens:
        return ["  with the sensors  not measured (the robot's pins leave no room for [imu] and [encoders])"]
    twi, enc = sens["twi_isr_cycles"], sens["encoder_isr_cycles"]
    per_case = ", ".join(f"{name} {c['max']}" for name, c in sens["tick_cases"].items())
    return [f"  with the sensors  control tick max {sens['tick_cycles_max']} cycles ({per_case}; "
            f"gyro read every tick, encoders stepping every {sens['encoder_step_us']:g} µs a side); "
            f"TWI interrupt {twi['min']}..{twi['max']} cycles ({twi['count']}), encoder interrupt "
            f"{enc['min']}..{enc['max']} cycles ({enc['count']}), taken out of the tick; flash "
            f"{sens['flash_bytes']} B of {sens['flash_budget_bytes']} B, RAM {sens['ram_bytes']} B: {sens['robot']}"]


def write_bench(out: Path, data: dict, details: dict) -> list[Path]:
    """bench.json and bench-details.json beside it (the second: what docs/results.md shows)."""
    details_path = out.with_name(out.stem + "-details.json")
    write_files(out.parent, {out.name: json.dumps(data) + "\n", details_path.name: json.dumps(details, indent=1) + "\n"})
    return [out, details_path]


def battery_firmware(robot, source: str, out_dir: Path, text: str | None = None):
    """The robot with a [battery] (its divider on PF0, the default one), and its firmware: the
    battery case's. Without the harness's ADC feed (or a robot whose PF0 is taken) there is none:
    (None, None). `text`: the robot's file text when it is not robot.path's (on_part)."""
    if robot.battery is not None:
        variant = robot
    else:
        text = text if text is not None else Path(robot.path).read_text(encoding="utf-8")
        if "PF0" in text:
            return None, None
        variant = robot_mod.parse(text + "\n[battery]\npin = \"PF0\"\n", f"{robot.path} (with [battery])")
    generate.write_generated(generate.generated_files(variant, source), out_dir / "gen",
                             generate.inputs_record(variant, source))
    return variant, toolchain.compile_firmware(out_dir / "gen", out_dir)


def on_part(robot, part_name: str):
    """The robot file's robot with `[mcu] part` set to `part_name` (every other key as written),
    and that file's text: the same firmware built for another part, for its sizes and tick."""
    text = Path(robot.path).read_text(encoding="utf-8")
    lines = [line for line in text.splitlines() if not re.match(r"^\s*part\s*=", line)]
    at = next((i for i, line in enumerate(lines) if line.strip() == "[mcu]"), None)
    if at is None:
        lines += ["", "[mcu]"]
        at = len(lines) - 1
    lines.insert(at + 1, f'part = "{part_name}"')
    text = "\n".join(lines) + "\n"
    return robot_mod.parse(text, f"{robot.path} (part {part_name})"), text


def measure_part(robot, source: str, part_name: str, calibration_cycles: int, build_dir: Path) -> dict:
    """Flash, RAM and the control tick (every tick case, as the robot's own part is measured) of
    the robot's firmware built for `part_name`."""
    variant, text = on_part(robot, part_name)
    out = build_dir / f"bench-{part_name}"
    generate.write_generated(generate.generated_files(variant, source), out / "gen",
                             generate.inputs_record(variant, source))
    elf = toolchain.compile_firmware(out / "gen", out)
    table = compiled(variant).table
    sizes_ = firmware_sizes(elf, out / "gen", table, len(schedule.default_schedule(variant).image))
    battery_robot, battery_elf = battery_firmware(variant, source, build_dir / f"bench-{part_name}-battery", text)
    ticks = {}
    for case in tickcases.cases(variant, battery_robot):
        e, rob = (battery_elf, battery_robot) if case.name == "battery" else (elf, variant)
        ticks[case.name] = int(tickcases.measure(case, e, rob, calibration_cycles, build_dir).own_cycles.max())
    return {"title": mcu.part(part_name).title, "flash_bytes": sizes_["flash_bytes"], "ram_bytes": sizes_["ram_bytes"],
            "tick_cycles_max": max(ticks.values()), "tick_cycles_max_cases": ticks}


def sensors_variant(robot):
    """The robot with [imu] and [encoders]: itself when it has both, else its file with the
    reference robot's missing tables appended; None when its pins leave no room for them."""
    if robot.imu is not None and robot.encoders is not None:
        return robot
    text = Path(robot.path).read_text(encoding="utf-8")
    ref = (Path(default_robot()).parent / SENSORS_REFERENCE).read_text(encoding="utf-8")
    for name, present in (("imu", robot.imu), ("encoders", robot.encoders)):
        if present is None:
            block = re.search(rf"^\[{name}\]\n.*?(?=^\[|\Z)", ref, re.M | re.S).group(0)
            text += "\n" + block
    try:
        return robot_mod.parse(text, f"{robot.path} (with [imu] and [encoders])")
    except UserError:
        return None


def encoder_script(robot, time_s: float, step_s: float = ENCODER_STEP_S) -> str:
    """A pin script (docs/harness.md) stepping both encoders forward every step_s from 0.05 s on,
    the right side 0.37 of a step behind the left."""
    gray = ((0, 0), (1, 0), (1, 1), (0, 1))
    out = []
    for side, offset in (("left", 0.0), ("right", 0.37 * step_s)):
        enc = getattr(robot.encoders, side)
        t, pos = 0.05 + offset, 0
        while t < time_s:
            old, new = gray[pos % 4], gray[(pos + 1) % 4]
            pin, level = (enc.a.name, new[0]) if new[0] != old[0] else (enc.b.name, new[1])
            out.append((t, f"{t!r} {pin} {level}\n"))
            pos, t = pos + 1, t + step_s
    return "".join(line for _, line in sorted(out))


def measure_sensors(robot, source: str, calibration_cycles: int, build_dir: Path,
                    case_names: tuple[str, ...] = SENSOR_CASES) -> dict | None:
    """The sensors' build of the robot (sensors_variant): flash, RAM, the control tick over
    case_names with the gyro read every tick and the encoders stepping, and the TWI and encoder
    interrupts' own cycles (apart from the tick: those inside its window are taken out of it, as
    every interrupt is). None when the robot cannot have the sensors."""
    variant = sensors_variant(robot)
    if variant is None:
        return None
    out = build_dir / "bench-sensors"
    generate.write_generated(generate.generated_files(variant, source), out / "gen",
                             generate.inputs_record(variant, source))
    elf = toolchain.compile_firmware(out / "gen", out)
    sizes_ = firmware_sizes(elf, out / "gen", compiled(variant).table, len(schedule.default_schedule(variant).image))
    part = mcu.part_of(variant)
    enc_vectors = {variant.encoders.left.int_n + 1, variant.encoders.right.int_n + 1}
    twi = TWI_VECTOR[part.name]
    cases = {}
    twi_cycles, enc_cycles = [], []
    for case in tickcases.cases(variant):
        if case.name not in case_names:
            continue
        pins = out / f"pins-{case.name}.txt"
        pins.write_text(encoder_script(variant, case.time_s), encoding="ascii")
        extra = ("--imu", f"0x{variant.imu.address:02x}", "--gyro-dps", "0", "--pin-script", str(pins))
        r = tickcases.measure(case, elf, variant, calibration_cycles, build_dir, extra=extra)
        cases[case.name] = r.report()
        twi_cycles += r.isr_cycles_by_vector.get(twi, [])
        for v in enc_vectors:
            enc_cycles += r.isr_cycles_by_vector.get(v, [])
    if not twi_cycles or not enc_cycles:
        raise UserError(f"{elf}: the sensors' cases ran no {'TWI' if not twi_cycles else 'encoder'} interrupt "
                        "(expected the gyro read every tick and the encoders stepping)")

    def spread(c):
        return {"count": len(c), "min": int(min(c)), "median": int(statistics.median(c)), "max": int(max(c))}
    return {"robot": variant.path if variant is robot else f"{source} with the reference [imu] and [encoders]",
            "flash_bytes": sizes_["flash_bytes"], "ram_bytes": sizes_["ram_bytes"],
            "flash_budget_bytes": target.flash_budget_bytes(sensors=True),
            "tick_cycles_max": max(c["max"] for c in cases.values()), "tick_cases": cases,
            "encoder_step_us": round(ENCODER_STEP_S * 1e6, 1),
            "twi_isr_cycles": spread(twi_cycles), "encoder_isr_cycles": spread(enc_cycles)}


def run_all(robot_arg: str | None, fw_elf: Path, gen_dir: Path, build_dir: Path,
            generate_runs: int = GENERATE_RUNS) -> tuple[dict, dict]:
    robot = robot_mod.load(robot_arg or default_robot())
    source = robot_arg or f"robots/{Path(default_robot()).name}"
    if not fw_elf.is_file():
        raise UserError(f"--firmware: {fw_elf} not found (got no firmware ELF; expected one built "
                        "by `make firmware` or `omnigen build`)")
    for name in ("tables.h", "schedule.h", "config.h"):
        if not (gen_dir / name).is_file():
            raise UserError(f"--gen: {gen_dir / name} not found (got no generated headers; expected the "
                            "directory the firmware was built from, e.g. build/gen)")
    check_firmware_robot(gen_dir, robot)
    rb = compiled(robot)
    table = rb.table
    bench = build_bench(rb, source, build_dir / "bench")
    set_seq, clear_seq = check_windows(bench.elf)
    check_tick_probe(fw_elf, set_seq, clear_seq)
    kin = run_bench(bench, robot, build_dir)
    outputs = check_outputs(kin, rb)
    battery_robot, battery_elf = battery_firmware(robot, source, build_dir / "bench-battery")
    ticks = {}
    for case in tickcases.cases(robot, battery_robot):
        elf, rob = (battery_elf, battery_robot) if case.name == "battery" else (fw_elf, robot)
        ticks[case.name] = tickcases.measure(case, elf, rob, kin.calibration_cycles, build_dir)
    sizes = firmware_sizes(fw_elf, gen_dir, table, len(schedule.default_schedule(robot).image))
    stops = latency.report(latency.measure(rb, fw_elf))
    gen_s, gen_cmd = time_generate(robot_arg, generate_runs)
    gen_cold_s, _ = time_generate(robot_arg, generate_runs, cold=True)
    phases = generate_phases(robot_arg)
    cli_s = time_cli_start()
    data = bench_json(kin, ticks, sizes)
    details = details_json(kin, ticks, sizes, outputs, table, gen_s, gen_cmd, set_seq + clear_seq, phases,
                           gen_cold_s, cli_s, suite_seconds(build_dir))
    details["stop_latency"] = stops
    # every part: the robot's own as measured above, the others built from the same file
    own = mcu.part_of(robot)
    details["part"] = own.name
    details["parts"] = {own.name: {"title": own.title, "flash_bytes": data["flash_bytes"], "ram_bytes": data["ram_bytes"],
                                   "tick_cycles_max": data["tick_cycles_max"],
                                   "tick_cycles_max_cases": {c: data[f"tick_cycles_max_{c}"] for c in TICK_CASES}}}
    for name in mcu.names():
        if name != own.name:
            details["parts"][name] = measure_part(robot, source, name, kin.calibration_cycles, build_dir)
    sensors = measure_sensors(robot, source, kin.calibration_cycles, build_dir)
    if sensors is not None:
        details["sensors"] = sensors
    return data, details
