"""Building and running the tests' C programs (tests/c/): host drivers of the firmware core,
compiled with omnigen.toolchain's host flags, fed commands on stdin."""
from __future__ import annotations

import subprocess
from pathlib import Path

from omnigen import toolchain

REPO = Path(__file__).resolve().parent.parent
CORE = REPO / "firmware" / "core"
PROGRAMS = Path(__file__).resolve().parent / "c"


def build_host(name: str, out_dir: Path, core: tuple[str, ...] = (), gen: Path | None = None,
               gen_sources: tuple[str, ...] = (), defines=()) -> Path:
    """tests/c/NAME.c with the core's units `core` (e.g. "sched.c") and generated sources
    from `gen`, into out_dir/NAME."""
    sources = [PROGRAMS / f"{name}.c", *(CORE / c for c in core), *((gen / g) for g in gen_sources)]
    includes = [PROGRAMS, CORE, *([gen] if gen else [])]
    return toolchain.compile_host(Path(out_dir) / name, sources, includes, defines)


def run(exe: Path, args=(), commands=(), timeout: float = 120) -> list[str]:
    proc = subprocess.run([str(exe), *map(str, args)], input="\n".join(commands) + "\n",
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise AssertionError(f"{exe.name} exited {proc.returncode}: {proc.stderr}")
    return proc.stdout.splitlines()
