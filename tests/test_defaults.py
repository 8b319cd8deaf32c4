"""The default robot and port (omnigen/defaults.py): --robot/--port > OMNIGEN_ROBOT/OMNIGEN_PORT
> omnigen.toml in the working directory or a parent > built in; `--verbose` says which was used.
In-process (omnigen.cli.main) but for one real process."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from conftest import DEFAULT_ROBOT, REPO

from omnigen import cli


@pytest.fixture
def project(tmp_path, monkeypatch):
    """A project directory with its own robot (named `mine`) and an omnigen.toml naming it
    relative to itself; the test works two directories below it."""
    for var in ("OMNIGEN_ROBOT", "OMNIGEN_PORT"):
        monkeypatch.delenv(var, raising=False)
    root = tmp_path / "proj"
    (root / "robots").mkdir(parents=True)
    (root / "robots" / "mine.toml").write_text(DEFAULT_ROBOT.read_text().replace('name = "zheng2013"', 'name = "mine"'))
    (root / "omnigen.toml").write_text('robot = "robots/mine.toml"\nport = "/dev/omnigen-test-none"\n')
    work = root / "a" / "b"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    return root


def _run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_the_defaults_file_is_picked_up_from_a_parent_directory(project, capsys):
    code, out, err = _run(capsys, "angles", "--radius-mm", "inf", "--json", "--verbose")
    assert code == 0, err
    assert json.loads(out)["robot"] == "mine"
    assert f"omnigen: robot: {project / 'robots' / 'mine.toml'} (from {project / 'omnigen.toml'})" in err
    # a link command takes the port from it: the link opens that port (and says it cannot)
    code, out, err = _run(capsys, "status", "--verbose", "--timeout-s", "0.2")
    assert code == 2
    assert f"omnigen: port: /dev/omnigen-test-none (from {project / 'omnigen.toml'})" in err
    assert err.strip().splitlines()[-1].startswith("error: --port /dev/omnigen-test-none")


def test_precedence_option_then_environment_then_file(project, capsys, monkeypatch, tmp_path):
    other = tmp_path / "env.toml"
    other.write_text(DEFAULT_ROBOT.read_text().replace('name = "zheng2013"', 'name = "fromenv"'))
    monkeypatch.setenv("OMNIGEN_ROBOT", str(other))
    monkeypatch.setenv("OMNIGEN_PORT", "/dev/omnigen-test-env")
    code, out, err = _run(capsys, "--verbose", "angles", "--radius-mm", "inf", "--json")
    assert code == 0 and json.loads(out)["robot"] == "fromenv"
    assert f"robot: {other} (from OMNIGEN_ROBOT)" in err
    code, out, err = _run(capsys, "angles", "--radius-mm", "inf", "--json", "--robot", DEFAULT_ROBOT, "--verbose")
    assert code == 0 and json.loads(out)["robot"] == "zheng2013" and "(from --robot)" in err
    code, _, err = _run(capsys, "stop", "--verbose", "--timeout-s", "0.2")
    assert "port: /dev/omnigen-test-env (from OMNIGEN_PORT)" in err
    code, _, err = _run(capsys, "calibrate", "servos", "--verbose", "--timeout-s", "0.2")     # a nested command
    assert "port: /dev/omnigen-test-env (from OMNIGEN_PORT)" in err and f"robot: {other} (from OMNIGEN_ROBOT)" in err
    code, _, err = _run(capsys, "stop", "--verbose", "--port", "/dev/omnigen-test-opt", "--timeout-s", "0.2")
    assert "port: /dev/omnigen-test-opt (from --port)" in err and "error: --port /dev/omnigen-test-opt" in err


def test_without_any_default(tmp_path, capsys, monkeypatch):
    for var in ("OMNIGEN_ROBOT", "OMNIGEN_PORT"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.chdir(tmp_path)
    code, out, err = _run(capsys, "angles", "--radius-mm", "inf", "--json", "--verbose")
    assert code == 0 and json.loads(out)["robot"] == "zheng2013"
    assert "omnigen: robot: the paper robot" in err and "(built in;" in err
    code, out, err = _run(capsys, "status")
    assert code == 2 and err.startswith("error: --port: missing (got no --port, no OMNIGEN_PORT")
    code, out, err = _run(capsys, "angles", "--radius-mm", "inf")
    assert code == 0 and err == ""                                     # quiet without --verbose


@pytest.mark.parametrize("text, fragments", [
    ('robot = "x.toml"\nbaud = 9600\n', ["baud: unknown key", "robot, port"]),
    ("port = 3\n", ["port: not a non-empty string", 'port = "/dev/ttyUSB0"']),
    ("robot = [\n", ["not valid TOML"]),
])
def test_a_bad_defaults_file_is_one_error_line(tmp_path, capsys, monkeypatch, text, fragments):
    for var in ("OMNIGEN_ROBOT", "OMNIGEN_PORT"):
        monkeypatch.delenv(var, raising=False)
    (tmp_path / "omnigen.toml").write_text(text)
    monkeypatch.chdir(tmp_path)
    code, out, err = _run(capsys, "angles", "--radius-mm", "inf")
    assert code == 2 and out == "" and err.count("\n") == 1 and err.startswith(f"error: {tmp_path / 'omnigen.toml'}: ")
    for f in fragments:
        assert f in err, (f, err)


def test_a_real_process_reads_the_environment(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMNIGEN_ROBOT": str(REPO / "tests/robots/other.toml")}
    proc = subprocess.run([sys.executable, "-m", "omnigen.cli", "angles", "--radius-mm", "inf", "--json"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["robot"] == "other-test"
