"""No test leaves a process behind: what tests/conftest.py's hooks check around every test.

The pytest process (each xdist worker) makes itself its descendants' subreaper (Linux's
PR_SET_CHILD_SUBREAPER), so a grandchild whose parent died -- the harness of an `omnigen sim
--pty` killed before it could pass the signal on -- becomes its child instead of init's, and
is seen. Descendants are read from /proc (zombies, which hold nothing but a table entry, are
not counted). A process the test itself started that is still there after its teardown fails
that test; one a fixture started must be gone once the file's fixtures are torn down (the
suite runs a file on one worker). Leftovers are killed, so one failure does not spread.
"""
from __future__ import annotations

import ctypes
import os
import signal
import time
from pathlib import Path

import pytest

_PR_SET_CHILD_SUBREAPER = 36
_PENDING = pytest.StashKey[dict]()      # {process: (command line, the test whose fixture started it)}
_GRACE_S = 2.0          # a process told to stop (terminate, then wait) may take this long to go


def adopt_orphans() -> None:
    """Make this process the subreaper of its descendants (Linux; elsewhere nothing)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _stat(pid: str) -> tuple[int, str, int] | None:
    """(parent pid, state, start time) of a process, or None (gone, or not readable). Read with
    os.read: every test scans /proc four times, and this is most of its cost."""
    try:
        fd = os.open(f"/proc/{pid}/stat", os.O_RDONLY)
        try:
            data = os.read(fd, 4096)
        finally:
            os.close(fd)
    except OSError:
        return None
    fields = data[data.rindex(b")") + 2:].split(None, 20)   # after the command name, which may hold anything
    return int(fields[1]), fields[0].decode(), int(fields[19])


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return "?"


def descendants(root: int | None = None) -> dict[tuple[int, int], str]:
    """{(pid, start time): command line} of every live (not zombie) descendant of root (this
    process by default)."""
    root = os.getpid() if root is None else root
    if not os.path.isdir("/proc"):
        return {}
    children: dict[int, list[tuple[int, str, int]]] = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        st = _stat(name)
        if st is not None:
            children.setdefault(st[0], []).append((int(name), st[1], st[2]))
    out, todo = {}, [root]
    while todo:
        for pid, state, start in children.get(todo.pop(), ()):
            todo.append(pid)
            if state not in ("Z", "X"):
                out[(pid, start)] = _cmdline(pid)
    return out


def _still_there(procs: dict) -> dict:
    """Of procs, those alive after a short grace (a process being stopped may be finishing)."""
    deadline = time.monotonic() + _GRACE_S
    while True:
        alive = descendants()
        left = {k: v for k, v in procs.items() if k in alive}
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.05)


def _kill(procs: dict) -> None:
    for pid, _ in procs:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    deadline = time.monotonic() + 1.0
    for pid, _ in procs:                        # ours (adopted, or our child): reap it
        while True:
            try:
                if os.waitpid(pid, os.WNOHANG)[0] or time.monotonic() > deadline:
                    break
            except OSError:                     # not our child: its own parent reaps it
                break
            time.sleep(0.01)


def reap(pid: int) -> None:
    """Collect an adopted process that ended (a zombie of this process otherwise)."""
    try:
        os.waitpid(pid, os.WNOHANG)
    except OSError:
        pass


def check_item(item, nextitem) -> None:
    """After item's teardown: the processes started by its call (or teardown) are gone, and,
    at the end of its file, those its file's fixtures started."""
    before = getattr(item, "_procs_before", None)
    setup = getattr(item, "_procs_setup", None)
    called = getattr(item, "_procs_called", None)
    if before is None:
        return
    setup = before if setup is None else setup
    called = setup if called is None else called
    now = descendants()
    suspects = {k: v for k, v in now.items() if k not in setup}       # from the call or teardown
    pending = item.session.stash.setdefault(_PENDING, {})
    pending.update({k: (v, item.nodeid) for k, v in setup.items() if k not in before})
    if nextitem is None or nextitem.path != item.path:                 # the file's fixtures are gone
        suspects.update({k: f"{v} (started by a fixture of {nodeid})" for k, (v, nodeid) in pending.items()
                         if k in now})
        pending.clear()
    left = _still_there(suspects)
    if left:
        _kill(left)
        shown = "; ".join(f"pid {pid}: {cmd}" for (pid, _), cmd in sorted(left.items()))
        raise AssertionError(f"{item.nodeid} left {len(left)} process(es) running after its teardown (killed "
                             f"now): {shown}")

