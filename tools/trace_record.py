"""Record every simavr trace the suite's tests parse, and compare two recordings.

Behaviour-preserving changes (a restructuring, a generated header) must leave the firmware's
pins and UART exactly as they were. Record before and after, then compare:

    PYTHONPATH=tools TRACE_DIR=build/traces-before .venv/bin/python -m pytest -p no:xdist \\
        -p trace_record tests/test_sim.py tests/test_protocol.py ...
    (change, then the same into build/traces-after)
    .venv/bin/python tools/trace_record.py build/traces-before build/traces-after

Each trace (the harness's JSON-lines: every pin edge, PWM and UART byte with its cycle) is saved
as TESTID.N.jsonl, N counting the runs within the test. Compared: every event but where the
ELF was built and how fast the host ran it. The comparison fails on any trace that
differs, or that only one side has.
"""
from __future__ import annotations

import collections
import json
import os
import re
import sys
from pathlib import Path

_count: collections.Counter = collections.Counter()


def pytest_configure(config):
    out = Path(os.environ["TRACE_DIR"])
    out.mkdir(parents=True, exist_ok=True)
    from omnigen.run import harness

    parse = harness.parse_trace

    def recording(text):
        test = os.environ.get("PYTEST_CURRENT_TEST", "none").rsplit(" (", 1)[0]
        key = re.sub(r"[^A-Za-z0-9_.-]+", "_", test)
        _count[key] += 1
        (out / f"{key}.{_count[key]:03d}.jsonl").write_text(text, encoding="utf-8")
        return parse(text)

    harness.parse_trace = recording


# What a trace says about the host rather than the firmware: where the ELF was built (a path
# keyed by the generator's hash) and the wall-clock speed of the run.
HOST_KEYS = ("elf", "wall_s", "speed")


def _events(path: Path) -> list[str]:
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            ev = json.loads(line)
        except ValueError:
            out.append(line)                     # a partial last line stays as it is
            continue
        for key in HOST_KEYS:
            ev.pop(key, None)
        out.append(json.dumps(ev, sort_keys=True))
    return out


def compare(before: Path, after: Path) -> list[str]:
    a = {p.name: p for p in before.glob("*.jsonl")}
    b = {p.name: p for p in after.glob("*.jsonl")}
    problems = [f"only in {before}: {n}" for n in sorted(a.keys() - b.keys())]
    problems += [f"only in {after}: {n}" for n in sorted(b.keys() - a.keys())]
    for name in sorted(a.keys() & b.keys()):
        la, lb = _events(a[name]), _events(b[name])
        if la != lb:
            i = next((i for i, (x, y) in enumerate(zip(la, lb)) if x != y), min(len(la), len(lb)))
            problems.append(f"{name}: differs from line {i + 1} ({len(la)} vs {len(lb)} lines)")
    return problems


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: trace_record.py BEFORE_DIR AFTER_DIR", file=sys.stderr)
        return 2
    before, after = map(Path, argv)
    for d in (before, after):
        if not d.is_dir():
            print(f"error: {d}: not a directory (expected a recording made with TRACE_DIR={d})", file=sys.stderr)
            return 2
    problems = compare(before, after)
    for p in problems:
        print(p)
    common = {p.name for p in before.glob("*.jsonl")} & {p.name for p in after.glob("*.jsonl")}
    differ = sum(1 for p in problems if not p.startswith("only in "))
    print(f"{len(common)} traces in both: {differ} differ; {len(problems) - differ} in one only")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
