"""`omnigen build`: generate the robot's headers and compile the firmware ELF, from an installed
package (no clone, no make), with exactly the flags of firmware/firmware.mk.

    omnigen build [--robot FILE] [--out DIR]

writes DIR/gen/ (tables, schedule, board, config), DIR/fw/ (objects, stack-usage files) and
DIR/omnigen.elf, .hex, .map, then prints the size summary (flash, RAM, worst stack) that
`make size` prints too (`python -m omnigen.commands.build --summary ELF OBJDIR`).
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from ..errors import UserError

# The one definition of the flags: firmware/firmware.mk spells the same (tests compare).
FW_CC = "avr-gcc"
FW_CFLAGS = ("-mmcu=atmega128", "-DF_CPU=16000000UL", "-Os", "-std=c11", "-Wall", "-Wextra",
             "-Werror", "-ffunction-sections", "-fdata-sections", "-fstack-usage")
FW_LDFLAGS = ("-mmcu=atmega128", "-Wl,--gc-sections")
FLASH_BUDGET = 16 * 1024
RAM_BUDGET = 1024
FLASH_CHIP = 128 * 1024
RAM_CHIP = 4096
# avr-libc / libgcc soft-float entry points: none may be linked (no floating point anywhere).
FLOAT_SYMBOLS = ("__addsf3", "__subsf3", "__mulsf3", "__divsf3", "__fixsfsi", "__fixunssfsi",
                 "__floatsisf", "__floatunsisf", "__cmpsf2", "__gesf2", "__ltsf2", "__fp_split3",
                 "sqrt", "sin", "cos", "atan2", "asin")


def register(sub) -> None:
    from ..cli import add_robot_arg
    p = sub.add_parser("build", help="generate and compile the firmware ELF (avr-gcc)")
    add_robot_arg(p)
    p.add_argument("--out", default="build", metavar="DIR",
                   help="output directory, created if its parent exists: DIR/gen, DIR/fw, DIR/omnigen.elf "
                        "(default: build)")
    p.set_defaults(func=run)


# ---- generation -----------------------------------------------------------------------------
def generate(robot, source_name: str, gen_dir: Path, sched=None) -> list[Path]:
    from ..generate import generated_files, write_generated
    return write_generated(generated_files(robot, source_name, sched), gen_dir)


# ---- compiling --------------------------------------------------------------------------------
def _need_tool(name: str) -> str:
    path = shutil.which(name)
    if not path:
        raise UserError(f"{name}: not found (got no {name} on PATH; expected the AVR toolchain: "
                        "sudo apt-get install gcc-avr avr-libc binutils-avr)")
    return path


def _run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0 or proc.stderr.strip():
        detail = (proc.stderr or proc.stdout).strip().splitlines()
        first = next((l for l in detail if "error" in l or "warning" in l), detail[0] if detail else "")
        raise UserError(f"{cmd[0]}: compiling failed (got `{first}`; expected a warning-free "
                        f"build: run `{' '.join(cmd)}` to see everything)")


def compile_firmware(gen_dir: Path, out_dir: Path, firmware_dir: Path | None = None,
                     extra_cflags: tuple[str, ...] = ()) -> Path:
    """Objects into out_dir/fw, then out_dir/omnigen.elf/.hex/.map. Returns the ELF path.
    `extra_cflags` is for the tests' builds (e.g. -DFW_TEST_HOOKS), never for a release."""
    from ..resources import firmware_dir as default_firmware_dir
    fw = Path(firmware_dir or default_firmware_dir())
    cc = _need_tool(FW_CC)
    objcopy = _need_tool("avr-objcopy")
    obj_dir = out_dir / "fw"
    includes = [f"-I{gen_dir}", f"-I{fw}", f"-I{fw / 'core'}"]
    sources = [(s, obj_dir / s.relative_to(fw).with_suffix(".o"))
               for s in sorted(fw.glob("*.c")) + sorted((fw / "core").glob("*.c"))]
    sources += [(s, obj_dir / "gen" / s.with_suffix(".o").name) for s in sorted(gen_dir.glob("*.c"))]
    objects = []
    for src, obj in sources:
        obj.parent.mkdir(parents=True, exist_ok=True)
        _run([cc, *FW_CFLAGS, *extra_cflags, *includes, "-c", str(src), "-o", str(obj)])
        objects.append(str(obj))
    elf = out_dir / "omnigen.elf"
    _run([cc, *FW_LDFLAGS, f"-Wl,-Map={elf.with_suffix('.map')}", "-o", str(elf), *objects])
    _run([objcopy, "-O", "ihex", "-R", ".eeprom", "-R", ".fuse", "-R", ".lock", str(elf),
          str(elf.with_suffix(".hex"))])
    return elf


# ---- size and stack ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Sizes:
    text: int
    data: int
    bss: int
    noinit: int

    @property
    def flash(self) -> int:
        return self.text + self.data

    @property
    def ram(self) -> int:
        return self.data + self.bss + self.noinit


def sizes(elf: Path) -> Sizes:
    out = subprocess.run(["avr-size", "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    sec = {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\.\S+)\s+(\d+)\s+\d+", out, re.M)}
    return Sizes(sec.get(".text", 0), sec.get(".data", 0), sec.get(".bss", 0), sec.get(".noinit", 0))


def linked_symbols(elf: Path) -> set[str]:
    out = subprocess.run(["avr-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.split()}


_FUNC_RE = re.compile(r"^[0-9a-f]+ <([^>]+)>:$")
_CALL_RE = re.compile(r"\t(r?call|r?jmp)\t[^<]*<([^>+]+)(\+0x[0-9a-f]+)?>")


def _call_graph(elf: Path):
    """{function: (set of callees, has indirect call, pushes)} from the disassembly.

    Calls and jumps to the start of another function count as calls (tail calls too)."""
    out = subprocess.run(["avr-objdump", "-d", str(elf)], capture_output=True, text=True, check=True).stdout
    graph: dict[str, list] = {}
    current = None
    for line in out.splitlines():
        m = _FUNC_RE.match(line)
        if m:
            current = m.group(1)
            graph[current] = [set(), False, 0]
            continue
        if current is None:
            continue
        c = _CALL_RE.search(line)
        if c and c.group(2) != current and c.group(3) is None:
            graph[current][0].add(c.group(2))
        elif "\ticall" in line or "\teicall" in line or "\tijmp" in line:
            graph[current][1] = True
        elif "\tpush\t" in line:
            graph[current][2] += 1
    return graph


def _stack_usage(obj_dir: Path) -> dict[str, int]:
    """Per-function frame bytes from gcc's -fstack-usage files (the largest if names repeat)."""
    usage: dict[str, int] = {}
    for su in obj_dir.rglob("*.su"):
        for line in su.read_text().splitlines():
            parts = line.split("\t")
            if len(parts) >= 2:
                name = parts[0].rsplit(":", 1)[-1]
                usage[name] = max(usage.get(name, 0), int(parts[1]))
    return usage


def worst_stack(elf: Path, obj_dir: Path) -> tuple[int, list[str], int, str]:
    """(bytes for main's deepest chain, that chain, bytes of the deepest ISR, its name).

    Depth = frame (-fstack-usage; for library code without .su, its pushes) + 2 bytes of
    return address per call. An indirect call may reach any function that is never called
    directly (the schedule's byte reader is one). ISRs do not nest (none re-enables
    interrupts), so the worst case is main's chain plus the deepest ISR."""
    graph = _call_graph(elf)
    su = _stack_usage(obj_dir)
    called = {c for callees, _, _ in graph.values() for c in callees}
    vectors = {f for f in graph if f.startswith("__vector_")}
    indirect_targets = {f for f in su if f in graph and f not in called and f != "main"
                        and f not in vectors and not f.startswith("__")}
    memo: dict[str, tuple[int, list[str]]] = {}

    def depth(f: str, stack: tuple = ()) -> tuple[int, list[str]]:
        if f in memo:
            return memo[f]
        if f in stack:
            raise UserError(f"{elf}: recursion through {f} (got a call cycle; expected none: the "
                            "stack depth would be unbounded)")
        callees, indirect, pushes = graph.get(f, (set(), False, 0))
        frame = su.get(f, pushes)
        targets = set(callees) | (indirect_targets if indirect else set())
        best = (0, [])
        for c in targets:
            d, chain = depth(c, stack + (f,))
            if d + 2 > best[0]:
                best = (d + 2, chain)
        memo[f] = (frame + best[0], [f] + best[1])
        return memo[f]

    main_bytes, chain = depth("main")
    isr_bytes, isr_name = 0, "-"
    for v in sorted(vectors):
        d, _ = depth(v)
        if d + 2 > isr_bytes:             # + the interrupt's return address
            isr_bytes, isr_name = d + 2, v
    return main_bytes, chain, isr_bytes, isr_name


def summary(elf: Path, obj_dir: Path) -> str:
    s = sizes(elf)
    main_bytes, chain, isr_bytes, isr_name = worst_stack(elf, obj_dir)
    floats = sorted(linked_symbols(elf) & set(FLOAT_SYMBOLS))
    ok = lambda used, budget: "ok" if used <= budget else "OVER BUDGET"  # noqa: E731
    lines = [
        f"firmware {elf}",
        f"  flash  {s.flash:6d} B  (text {s.text} + data {s.data})  budget {FLASH_BUDGET} B: "
        f"{100 * s.flash / FLASH_BUDGET:.1f} % {ok(s.flash, FLASH_BUDGET)}  (chip {FLASH_CHIP} B)",
        f"  RAM    {s.ram:6d} B  (data {s.data} + bss {s.bss} + noinit {s.noinit})  budget {RAM_BUDGET} B: "
        f"{100 * s.ram / RAM_BUDGET:.1f} % {ok(s.ram, RAM_BUDGET)}  (chip {RAM_CHIP} B)",
        f"  stack  {main_bytes + isr_bytes:6d} B  worst: main chain {main_bytes} B "
        f"({' > '.join(chain)}) + ISR {isr_bytes} B ({isr_name})",
        f"  free   {RAM_CHIP - s.ram - main_bytes - isr_bytes:6d} B of SRAM left at the worst stack depth",
        f"  float  {'none linked' if not floats else 'LINKED: ' + ', '.join(floats)}",
    ]
    return "\n".join(lines)


# ---- the command --------------------------------------------------------------------------------
def run(args) -> int:
    from ..cli import check_out_dir, load_robot, options_for
    from ..generate import source_name_for
    out = check_out_dir(args, "out")
    robot = load_robot(args)
    source = source_name_for(args.robot)
    _need_tool(FW_CC)                  # fail before writing anything
    gen = out / "gen"
    with options_for(args, out_dir="out"):
        generate(robot, source, gen)
    elf = compile_firmware(gen, out)
    print(summary(elf, out / "fw"))
    return 0


def _main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m omnigen.commands.build")
    p.add_argument("--summary", nargs=2, metavar=("ELF", "OBJDIR"), required=True)
    a = p.parse_args(argv)
    try:
        print(summary(Path(a.summary[0]), Path(a.summary[1])))
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
