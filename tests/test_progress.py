"""The progress bars (omnigen/progress.py): drawn on stderr in a real terminal (tests/tmux.py),
never in a pipe, never under --json; room planning and the simulator use them."""
from __future__ import annotations

import io
import time

from conftest import run_omnigen
from tmux import Terminal

from omnigen import progress


def test_hidden_when_stderr_is_not_a_terminal(monkeypatch):
    fake = io.StringIO()
    monkeypatch.setattr("sys.stderr", fake)
    progress.configure(json=False)
    assert not progress.shown()
    with progress.bar("work", total=3) as b:
        for _ in range(3):
            b.update()
        b.set(3)
        b.describe("more work")
    assert fake.getvalue() == ""


def test_hidden_under_json_even_in_a_terminal(monkeypatch):
    class Tty(io.StringIO):
        def isatty(self):
            return True
    tty = Tty()
    monkeypatch.setattr("sys.stderr", tty)
    try:
        progress.configure(json=True)
        assert not progress.shown()
        progress.configure(json=False)
        assert progress.shown()
        with progress.bar("work", total=4, unit="step") as b:
            b.set(2)
            progress.say("a line above the bar")
        assert "work" in tty.getvalue() and "a line above the bar" in tty.getvalue()
    finally:
        progress.configure(json=False)


def test_room_planning_in_a_pipe_writes_no_bar(tmp_path):
    proc = run_omnigen("schedule", "--room-mm", "1500x1000", "--out", tmp_path / "gen", check=True)
    assert "planning the room" not in proc.stderr and "\r" not in proc.stderr
    assert proc.stderr == ""


def _seen_while_running(term: Terminal, text: str, timeout_s: float) -> bool:
    """Whether `text` appears on the screen before the program ends (a bar leaves nothing behind)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        screen = term.screen()
        if text in screen:
            return True
        if "EXIT=" in screen:
            return False
        time.sleep(0.05)
    return False


def test_room_planning_shows_a_bar_in_a_terminal_and_none_with_json(tmp_path):
    with Terminal("schedule", "--room-mm", "1500x1000", "--out", tmp_path / "gen") as term:
        assert _seen_while_running(term, "planning the room", 60)
        assert term.exit_status(60) == 0
        assert "planning the room" not in term.screen()          # the bar clears itself when done
    with Terminal("schedule", "--room-mm", "1500x1000", "--json") as term:
        assert not _seen_while_running(term, "planning the room", 60)
        assert term.exit_status(60) == 0


def test_the_simulator_shows_its_simulated_seconds(tmp_path):
    # long enough to be on screen for seconds on a quiet machine: simavr runs this firmware's
    # idle loop at ~75x real time, so a 12 m line (100 s simulated) was over before a poll saw it
    with Terminal("sim", "--line-mm", "36000") as term:
        assert _seen_while_running(term, "simavr", 120)
        assert term.exit_status(120) == 0
