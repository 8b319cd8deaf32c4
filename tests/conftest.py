"""Shared test helpers: run the CLI as a user would (a subprocess of the venv's omnigen); the
markers' one rule (a simavr test needs avr-gcc too). The tests' C programs: tests/ctest.py."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DEFAULT_ROBOT = REPO / "robots" / "zheng2013.toml"


def pytest_collection_modifyitems(items):
    """A test that runs the simulator runs an AVR build: `simavr` implies `avr`."""
    for item in items:
        if item.get_closest_marker("simavr") and not item.get_closest_marker("avr"):
            item.add_marker(pytest.mark.avr)


def run_omnigen(*args, cwd=None, timeout=300, check=False):
    """Run `omnigen ARGS...` in a subprocess; returns CompletedProcess with text output."""
    proc = subprocess.run([sys.executable, "-m", "omnigen.cli", *map(str, args)], cwd=cwd or REPO,
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    if check and proc.returncode != 0:
        raise AssertionError(f"omnigen {' '.join(map(str, args))} failed:\n{proc.stderr}")
    return proc


def assert_one_error_line(proc, *fragments):
    """Exit status 2, exactly one `error:` line on stderr, no traceback, fragments present."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: "), lines[0]
    assert "Traceback" not in proc.stderr
    for f in fragments:
        assert f in lines[0], (f, lines[0])


@pytest.fixture
def paper_robot_text():
    return DEFAULT_ROBOT.read_text()
