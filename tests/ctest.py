"""The tests' C programs (tests/c/): the one place that compiles and runs them.

- On the host: gcc with omnigen.run.toolchain's HOST_CFLAGS (plus HOST_SANITIZE_CFLAGS for the
  drivers that feed the core garbage), run with arguments and stdin, stdout back.
- On the AVR: avr-gcc with the firmware's FW_CFLAGS (toolchain.compile_avr), run in simavr under
  the harness (build/harness/omnigen-sim, docs/harness.md) until the program ends
  (tests/c/io.h's io_end), its UART lines back.
- A single source to an object, for generated C that must compile (or must not): compile_object.

The flags are never stated here: they are toolchain's.
"""
from __future__ import annotations

import subprocess
from pathlib import Path

from omnigen.run import harness, toolchain

REPO = Path(__file__).resolve().parent.parent
CORE = REPO / "firmware" / "core"
PROGRAMS = Path(__file__).resolve().parent / "c"
# The host set's warnings, for an AVR object that must be as clean as the host build.
STRICT_WARNINGS = tuple(f for f in toolchain.HOST_CFLAGS if f.startswith("-W") and f != "-Werror")
# A test program drives no robot pins: the harness watches none.
_NO_PINS = ("--servo", "none", "--motor", "none", "--dir", "none", "--ir", "none")


def _sources(name: str, core, gen, gen_sources) -> list[Path]:
    return [PROGRAMS / f"{name}.c", *(CORE / c for c in core), *((Path(gen) / g) for g in gen_sources)]


def _includes(gen, includes) -> list[Path]:
    return [PROGRAMS, CORE, *([Path(gen)] if gen else []), *map(Path, includes)]


# ---- the host -------------------------------------------------------------------------------------
def build_host(name: str, out_dir: Path, core: tuple[str, ...] = (), gen: Path | None = None,
               gen_sources: tuple[str, ...] = (), includes=(), defines=(), sanitize: bool = False,
               libs=()) -> Path:
    """tests/c/NAME.c with the core's units `core` (e.g. "sched.c") and the sources
    `gen_sources` of the generated directory `gen`, into out_dir/NAME. `includes`: more header
    directories; `sanitize`: AddressSanitizer and UBSan, aborting on the first report."""
    extra = toolchain.HOST_SANITIZE_CFLAGS if sanitize else ()
    return toolchain.compile_host(Path(out_dir) / name, _sources(name, core, gen, gen_sources),
                                  _includes(gen, includes), defines, extra, libs)


def execute(exe: Path, args=(), stdin: bytes = b"", timeout: float = 120) -> subprocess.CompletedProcess:
    """Run a host program; its CompletedProcess (bytes). A non-zero exit fails with its stderr."""
    proc = subprocess.run([str(exe), *map(str, args)], input=stdin, capture_output=True, timeout=timeout)
    if proc.returncode != 0:
        raise AssertionError(f"{Path(exe).name} exited {proc.returncode}: "
                             f"{proc.stderr.decode(errors='replace')[-2000:]}")
    return proc


def run(exe: Path, args=(), commands=(), timeout: float = 120) -> list[str]:
    """Run a host program with `commands` as lines on stdin; its output lines."""
    stdin = ("\n".join(commands) + "\n").encode()
    return execute(exe, args, stdin, timeout).stdout.decode().splitlines()


# ---- the AVR in simavr ---------------------------------------------------------------------------
def build_avr(name: str, out_dir: Path, core: tuple[str, ...] = (), gen: Path | None = None,
              gen_sources: tuple[str, ...] = (), includes=(), defines=()) -> Path:
    """tests/c/NAME.c (and core units, generated sources, as build_host) into the ATmega128 ELF
    out_dir/NAME.elf, with the firmware's flags."""
    return toolchain.compile_avr(Path(out_dir) / f"{name}.elf", _sources(name, core, gen, gen_sources),
                                 _includes(gen, includes), defines)


def run_avr(elf: Path, time_s: float = 30.0, timeout: float = 600, harness_args=()) -> list[str]:
    """Run a test program's ELF in simavr until it ends (io_end: sleep with interrupts off),
    at most `time_s` simulated seconds; the lines it sent on USART0. `harness_args`: more
    options of the harness (an input script)."""
    proc = subprocess.run([str(harness.harness_binary(REPO / "build")), "--elf", str(elf),
                           "--time-s", repr(float(time_s)), *_NO_PINS, *map(str, harness_args)],
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise AssertionError(f"the harness failed on {Path(elf).name}: {proc.stderr[-2000:]}")
    trace = harness.parse_trace(proc.stdout)
    if trace.end.get("state") != "done":
        raise AssertionError(f"{Path(elf).name} did not reach io_end() in {time_s} s simulated "
                             f"(end: {trace.end}); last lines: {trace.lines()[-3:]}")
    return trace.lines()


# ---- objects ---------------------------------------------------------------------------------------
def compile_object(source: Path, out: Path, *, avr: bool = False, includes=(), extra=(),
                   check: bool = True) -> subprocess.CompletedProcess:
    """One C source to an object with the firmware's flags (`avr`) or the host's, the core's
    headers on the path. `check`: fail on an error or any output; otherwise the caller looks."""
    cc, flags = (toolchain.FW_CC, toolchain.FW_CFLAGS) if avr else (toolchain.HOST_CC, toolchain.HOST_CFLAGS)
    cmd = [cc, *flags, *extra, f"-I{CORE}", *(f"-I{i}" for i in includes), "-c", str(source), "-o", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if check and (proc.returncode != 0 or proc.stderr.strip()):
        raise AssertionError(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    return proc
