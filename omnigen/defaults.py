"""The default robot file and serial port, so they need not be typed on every call.

Precedence: the option (`--robot`, `--port`) > the environment (`OMNIGEN_ROBOT`,
`OMNIGEN_PORT`) > `omnigen.toml` in the working directory or the nearest of its parents >
built in (the paper robot; no port). The file holds

    robot = "robots/mine.toml"     # relative to the file's own directory
    port = "/dev/ttyUSB0"

and nothing else. `apply(args)` fills the parsed options in (the one place this is decided)
and, with `--verbose`, says on stderr which it used and where from. Kept light: the CLI calls
it on every start.
"""
from __future__ import annotations

import os
import sys
import tomllib
from pathlib import Path

from .errors import UserError, toml_error

FILE_NAME = "omnigen.toml"
ENV = {"robot": "OMNIGEN_ROBOT", "port": "OMNIGEN_PORT"}
KEYS = ("robot", "port")


def find_file(start: Path | None = None) -> Path | None:
    """omnigen.toml in `start` (default: the working directory) or the nearest parent."""
    here = (start or Path.cwd()).resolve()
    for d in (here, *here.parents):
        candidate = d / FILE_NAME
        if candidate.is_file():
            return candidate
    return None


def read_file(path: Path) -> dict[str, str]:
    """The file's keys, a robot path made relative to the working directory where it can be
    (else absolute): one `error:` line for a bad file, naming it and the key."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{path}: (file): cannot be read ({e}; expected a readable UTF-8 TOML file)") from None
    except ValueError as e:             # TOMLDecodeError, or an integer of too many digits
        raise UserError(f"{path}: (file): not valid TOML (got {toml_error(e)}; expected e.g. "
                        "robot = \"robots/mine.toml\", "
                        "port = \"/dev/ttyUSB0\")") from None
    out = {}
    for key, value in data.items():
        if key not in KEYS:
            raise UserError(f"{path}: {key}: unknown key (got {key!r}; expected one of {', '.join(KEYS)})")
        if not isinstance(value, str) or not value.strip():
            example = 'robot = "robots/mine.toml"' if key == "robot" else 'port = "/dev/ttyUSB0"'
            raise UserError(f"{path}: {key}: not a non-empty string (got {value!r}; expected e.g. {example})")
        out[key] = value
    if "robot" in out:
        robot = path.parent / out["robot"]
        try:
            out["robot"] = os.path.relpath(robot) if Path.cwd() in robot.resolve().parents else str(robot)
        except ValueError:
            out["robot"] = str(robot)
    return out


def resolve(key: str, typed: str | None) -> tuple[str | None, str]:
    """(value, where from) for `robot` or `port`: the option typed, else the environment, else
    the defaults file, else (None, "built in")."""
    if typed is not None:
        return typed, f"--{key}"
    env = os.environ.get(ENV[key], "").strip()
    if env:
        return env, ENV[key]
    path = find_file()
    if path is not None:
        data = read_file(path)
        if key in data:
            return data[key], str(path)
    return None, "built in"


def add_options(parser, default=False) -> None:
    """--verbose on `parser` and on the subcommands below it (calibrate servos, …)."""
    import argparse
    parser.add_argument("--verbose", action="store_true", default=default,
                        help="say which robot file and port were used, and where from (default: off)")
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                add_options(child, default=argparse.SUPPRESS)


def apply(args) -> None:
    """Fill in --robot (commands that take one) and --port (link commands) from the defaults;
    a link command with no port anywhere is one error. --verbose says what was used."""
    typed = getattr(args, "_typed", ())
    said = []
    if hasattr(args, "robot"):
        value, source = resolve("robot", args.robot if "robot" in typed else None)
        if value is not None:
            args.robot = value
            said.append(f"robot: {value} (from {source})")
        else:
            from .resources import default_robot
            what = "the paper robot, " + str(default_robot()) if not getattr(args, "needs_port", False) \
                else "none: the firmware's identity is not checked"
            said.append(f"robot: {what} (built in; set --robot, {ENV['robot']} or robot in {FILE_NAME})")
    if getattr(args, "needs_port", False):
        value, source = resolve("port", args.port if "port" in typed else None)
        if value is None:
            raise UserError(f"--port: missing (got no --port, no {ENV['port']} and no port in an {FILE_NAME} here or "
                            f"above; expected the robot's serial port, e.g. --port /dev/ttyUSB0, or the path "
                            "`omnigen sim --pty` prints)")
        args.port = value
        said.append(f"port: {value} (from {source})")
    if getattr(args, "verbose", False):
        for line in said:
            print(f"omnigen: {line}", file=sys.stderr)
