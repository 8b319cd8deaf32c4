"""A program in a real terminal for the tests, as a person runs it: tmux starts it in a window of
a fixed size on a server of the tests' own (`-L`), keys go in with send-keys, the screen comes
back with capture-pane. The program's exit status is printed after it as `EXIT=N`."""
from __future__ import annotations

import os
import shlex
import subprocess
import sys
import time
import uuid

from conftest import REPO

# A server per test process: pytest-xdist workers must not share one, or one worker's
# leftover-process check sees (and kills) the windows of the other's tests.
SOCKET = f"omnigen-tests-{os.getpid()}"


def tmux(*args, check=True) -> subprocess.CompletedProcess:
    return subprocess.run(["tmux", "-L", SOCKET, "-f", "/dev/null", *args], capture_output=True, text=True,
                          check=check)


class Terminal:
    def __init__(self, *omnigen_args, width: int = 120, height: int = 40):
        self.name = f"t{uuid.uuid4().hex[:8]}"
        cmd = shlex.join(["env", f"PYTHONPATH={REPO}", "TERM=xterm-256color", sys.executable, "-m", "omnigen.cli",
                          *map(str, omnigen_args)])
        tmux("new-session", "-d", "-s", self.name, "-x", str(width), "-y", str(height), "-c", str(REPO),
             f"{cmd}; echo EXIT=$?; sleep 600")
        tmux("set-option", "-t", self.name, "history-limit", "5000")

    def screen(self, history: bool = False) -> str:
        args = ["capture-pane", "-p", "-J", "-t", self.name] + (["-S", "-5000"] if history else [])
        return tmux(*args).stdout

    def wait_for(self, text: str, timeout_s: float = 15.0, history: bool = True) -> str:
        """The screen once `text` is on it (AssertionError with the screen after timeout_s)."""
        end = time.monotonic() + timeout_s
        while True:
            got = self.screen(history)
            if text in got:
                return got
            if time.monotonic() > end:
                raise AssertionError(f"{text!r} not on the screen within {timeout_s} s:\n{got}")
            time.sleep(0.1)

    def count(self, text: str) -> int:
        return self.screen(history=True).count(text)

    def wait_count(self, text: str, n: int, timeout_s: float = 15.0) -> str:
        """The screen once `text` is on it at least n times."""
        end = time.monotonic() + timeout_s
        while self.count(text) < n:
            if time.monotonic() > end:
                raise AssertionError(f"{text!r} not {n} times on the screen within {timeout_s} s:\n"
                                     f"{self.screen(True)}")
            time.sleep(0.1)
        return self.screen(True)

    def keys(self, *keys: str) -> None:
        """tmux key names: Up, Left, Space, Enter, C-c, or literal text."""
        tmux("send-keys", "-t", self.name, *keys)

    def line(self, text: str) -> None:
        """Text typed, then Enter."""
        tmux("send-keys", "-t", self.name, "-l", text)
        tmux("send-keys", "-t", self.name, "Enter")

    def exit_status(self, timeout_s: float = 15.0) -> int:
        got = self.wait_for("EXIT=", timeout_s)
        return int(got.rsplit("EXIT=", 1)[1].split()[0])

    def close(self) -> None:
        """The window closed, as a person closes the terminal: the program gets SIGHUP."""
        tmux("kill-session", "-t", self.name, check=False)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
