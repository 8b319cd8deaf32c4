"""Shared test helpers: run the CLI as a user would (`run_omnigen`: in this process, its
output, exit status and error lines as a subprocess would give them; `run_omnigen_process`: a
real subprocess of the venv's python, for what only a process shows); the markers' one rule (a
simavr test needs avr-gcc too); no test leaves a process behind (tests/procs.py). The tests'
C programs: tests/ctest.py."""
from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
import tempfile
import time
import traceback
from datetime import datetime, timezone
from pathlib import Path

import procs
import pytest

REPO = Path(__file__).resolve().parent.parent
DEFAULT_ROBOT = REPO / "robots" / "zheng2013.toml"


def part_robots() -> dict:
    """{part name: a robot file for it} for every MCU part of omnigen.mcu: the default robot for
    its part, else the first robots/*.toml whose `[mcu] part` it is (a new part brings one)."""
    import tomllib
    from omnigen import mcu
    out = {mcu.DEFAULT_PART: DEFAULT_ROBOT}
    for path in sorted((REPO / "robots").glob("*.toml")):
        part = tomllib.loads(path.read_text(encoding="utf-8")).get("mcu", {}).get("part", mcu.DEFAULT_PART)
        out.setdefault(part, path)
    missing = [n for n in mcu.names() if n not in out]
    assert not missing, f"no robots/*.toml for the MCU part(s) {missing}: add an example robot"
    return {n: out[n] for n in mcu.names()}
# `omnigen generate`'s cache: the suite's own (shared by its workers; writes are atomic), never
# the user's
os.environ.setdefault("OMNIGEN_CACHE_DIR", str(REPO / "build" / "test-cache" / "generate"))


_CONFIG: list = [None]          # this process's pytest config, for the report hooks


def pytest_configure(config):
    _CONFIG[0] = config
    procs.adopt_orphans()
    config.stash[_SUITE_T0] = time.monotonic()


# ---- the suite's wall time, for `make bench` (omnigen.dev.bench.suite_seconds) ---------------------------
_SUITE_T0 = pytest.StashKey[float]()
SUITE_RECORD = REPO / "build" / "test-suite.json"


def _whole_suite(config) -> bool:
    """Run as `make test` runs it: every test of the testpaths, none left out."""
    o = config.option
    return (config.args_source == pytest.Config.ArgsSource.TESTPATHS and not o.keyword and not o.markexpr
            and not getattr(o, "lf", False) and not getattr(o, "deselect", None) and not o.maxfail
            and not o.collectonly)


_DURATIONS = pytest.StashKey[dict]()


def pytest_runtest_logreport(report):
    """Each test's setup, call and teardown time, by file and by xdist worker: where a whole run's
    wall time went (recorded beside it)."""
    config = _CONFIG[0]
    if config is None or hasattr(config, "workerinput"):
        return
    d = config.stash.setdefault(_DURATIONS, {"files": {}, "workers": {}})
    file = report.nodeid.split("::", 1)[0]
    worker = getattr(report, "worker_id", None) or "main"
    key = (file, worker)
    d["files"][key] = d["files"].get(key, 0.0) + report.duration
    d["workers"][worker] = d["workers"].get(worker, 0.0) + report.duration


def pytest_sessionfinish(session, exitstatus):
    """The controller (not an xdist worker) of a whole run records its wall time in build/."""
    config = session.config
    if hasattr(config, "workerinput") or not _whole_suite(config) or _SUITE_T0 not in config.stash:
        return
    record = {"seconds": round(time.monotonic() - config.stash[_SUITE_T0], 1), "tests": session.testscollected,
              "failed": session.testsfailed, "exit_status": int(exitstatus),
              "workers": getattr(config.option, "numprocesses", None) or 0, "cpu_count": os.cpu_count() or 1,
              "finished": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")}
    d = config.stash.get(_DURATIONS, {"files": {}, "workers": {}})
    # the test time each worker ran, and the slowest files (a file runs on one worker: --dist loadfile)
    record["worker_s"] = {w: round(t, 1) for w, t in sorted(d["workers"].items())}
    record["slowest_files"] = [[f, w, round(t, 1)] for (f, w), t in
                               sorted(d["files"].items(), key=lambda kv: -kv[1])[:20]]
    file_s: dict = {}
    for (f, _), t in d["files"].items():
        file_s[f] = file_s.get(f, 0.0) + t
    record["file_s"] = {f: round(t, 1) for f, t in sorted(file_s.items())}
    SUITE_RECORD.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=SUITE_RECORD.parent, prefix=".test-suite-", suffix=".json")
    with os.fdopen(fd, "w") as f:
        json.dump(record, f)
        f.write("\n")
    os.replace(tmp, SUITE_RECORD)


def pytest_collection_modifyitems(items):
    """A test that runs the simulator runs an AVR build: `simavr` implies `avr`. The files are
    taken longest first by the last whole run's times (build/test-suite.json, when there is one):
    `--dist loadfile` hands files to the workers in this order, and longest-first lets the two
    workers end together (the last run: 367 s on one, 312 s on the other, in collection order).
    A stable sort: each file's tests stay together and in their order; every worker reads the
    same record, so all collect the same order."""
    for item in items:
        if item.get_closest_marker("simavr") and not item.get_closest_marker("avr"):
            item.add_marker(pytest.mark.avr)
    try:
        file_s = json.loads(SUITE_RECORD.read_text()).get("file_s", {})
    except (OSError, ValueError):
        file_s = {}
    if file_s:
        items.sort(key=lambda item: -file_s.get(item.nodeid.split("::", 1)[0], 0.0))


def run_omnigen_process(*args, cwd=None, timeout=300, check=False):
    """Run `omnigen ARGS...` in a subprocess; returns CompletedProcess with text output."""
    proc = subprocess.run([sys.executable, "-m", "omnigen.cli", *map(str, args)], cwd=cwd or REPO,
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    if check and proc.returncode != 0:
        raise AssertionError(f"omnigen {' '.join(map(str, args))} failed:\n{proc.stderr}")
    return proc


def _capture() -> io.TextIOWrapper:
    # a text stream over bytes, as a pipe's: a command may write to .buffer
    return io.TextIOWrapper(io.BytesIO(), encoding="utf-8", errors="strict", newline="\n", write_through=True)


def run_omnigen(*args, cwd=None, timeout=300, check=False):
    """`omnigen ARGS...` run in this process (omnigen.cli.main, with cwd, stdout and stderr its
    own), returned as run_omnigen_process would: a CompletedProcess with the text output, the
    exit status (SystemExit's too) and, for an exception nothing caught, its traceback on stderr
    and status 1, as the interpreter gives them. `timeout` is the subprocess variant's only."""
    from omnigen import cli
    argv = [*map(str, args)]
    out, err = _capture(), _capture()
    old_cwd = os.getcwd()
    os.chdir(cwd or REPO)
    # a subprocess's output is a pipe: argparse wraps its help at COLUMNS, else at 80
    set_width = "COLUMNS" not in os.environ
    if set_width:
        os.environ["COLUMNS"] = "80"
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                status = cli.main(argv)
            except SystemExit as e:
                code = e.code
                if code is None or isinstance(code, int):
                    status = code or 0
                else:                   # sys.exit("message"): the message on stderr, status 1
                    print(code, file=sys.stderr)
                    status = 1
            except Exception:           # noqa: BLE001 - what the interpreter would print
                traceback.print_exc()
                status = 1
            sys.stdout.flush()
            sys.stderr.flush()
    finally:
        os.chdir(old_cwd)
        if set_width:
            del os.environ["COLUMNS"]
    text = lambda s: s.buffer.getvalue().decode("utf-8")   # noqa: E731
    proc = subprocess.CompletedProcess([sys.executable, "-m", "omnigen.cli", *argv], status, text(out), text(err))
    if check and proc.returncode != 0:
        raise AssertionError(f"omnigen {' '.join(argv)} failed:\n{proc.stderr}")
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


def robot_file_error(text: str, path: str = "r.toml") -> str:
    """The one-line UserError a robot file's text gets from omnigen.model.robot.parse: it names
    the file and says what it got and what it expected."""
    from omnigen.errors import UserError
    from omnigen.model.robot import parse
    with pytest.raises(UserError) as e:
        parse(text, path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg and "(got " in msg and "expected " in msg, msg
    return msg


def write_input(tmp_path, name: str, data) -> Path:
    """An input file under tmp_path: bytes as they are, a str as UTF-8 text, anything else as JSON."""
    p = tmp_path / name
    if isinstance(data, bytes):
        p.write_bytes(data)
    else:
        p.write_text(data if isinstance(data, str) else json.dumps(data), encoding="utf-8")
    return p


def geojson_polygon(*rings) -> dict:
    """A GeoJSON Polygon of the rings (the first the outline, the rest holes), in mm."""
    return {"type": "Polygon", "coordinates": [list(map(list, r)) for r in rings]}


def room_file_error(tmp_path, content) -> str:
    """The one-line UserError a room file of `content` gets from omnigen.plan.room.load_room: it
    names the file and says what it expected."""
    from omnigen.errors import UserError
    from omnigen.plan.room import load_room
    path = write_input(tmp_path, "bad.geojson", content)
    with pytest.raises(UserError) as e:
        load_room(path)
    msg = str(e.value)
    assert msg.startswith(str(path)) and "\n" not in msg and "expected" in msg, msg
    return msg


@pytest.fixture
def paper_robot_text():
    return DEFAULT_ROBOT.read_text()


# ---- no test leaves a process behind (tests/procs.py) ----------------------------------------------
@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    item._procs_before = procs.descendants()


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_call(item):
    item._procs_setup = procs.descendants()


@pytest.hookimpl(tryfirst=True, specname="pytest_runtest_teardown")
def pytest_runtest_teardown_first(item, nextitem):
    item._procs_called = procs.descendants()


@pytest.hookimpl(trylast=True, specname="pytest_runtest_teardown")
def pytest_runtest_teardown_last(item, nextitem):
    procs.check_item(item, nextitem)


def load_tool(name: str):
    """A tools/ script as a module (the tools are scripts, not a package), registered under its
    name as an import would (a dataclass in it looks its module up)."""
    import importlib.util
    import sys
    spec = importlib.util.spec_from_file_location(name, REPO / "tools" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def plans_once(monkeypatch, made=()):
    """omnigen.plan.coverage.plan memoised for one test: the planner is deterministic, so a plan
    asked for again (by `best`'s candidates, by cover_schedule_for's second try) is the one
    already made, not made anew. `made`: (room, robot, strategy, plan) the test already has,
    planned with the default order_start and cell_directions."""
    from omnigen.plan import coverage
    plan, memo = coverage.plan, {}

    def key(room, robot, strategy, order_start, cell_directions):
        return id(room), id(robot), strategy, order_start, cell_directions

    for room, robot, strategy, p in made:
        memo[key(room, robot, strategy, True, "auto")] = (room, robot, p)   # the objects kept: ids stay theirs

    def once(room, robot, strategy="best", order_start=True, cell_directions="auto"):
        k = key(room, robot, strategy, order_start, cell_directions)
        if k not in memo:
            memo[k] = (room, robot, plan(room, robot, strategy, order_start, cell_directions))
        return memo[k][2]
    monkeypatch.setattr(coverage, "plan", once)
