"""omnigen's command line: argparse subcommands, one small function each.

Every UserError becomes one `error: ...` line on stderr and exit status 2; `--debug` shows the
traceback instead. Commands compute first and write last, so a failure leaves nothing
half-written.
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import sys

from . import __version__
from .errors import UserError
from .resources import default_robot

# Subcommand modules: each has `register(subparsers)` adding its parser with `func=`.
COMMAND_MODULES = (
    "omnigen.commands.angles",
    "omnigen.commands.tables",
    "omnigen.commands.schedule",
    "omnigen.commands.generate",
    "omnigen.commands.build",
    "omnigen.commands.sim",
    "omnigen.commands.link",
)


def radius_arg(text: str) -> float:
    """A signed radius in mm, or inf/-inf for straight ahead."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a radius in mm (got {text!r}; expected a number or inf)")
    if math.isnan(value):
        raise argparse.ArgumentTypeError(f"not a radius in mm (got {text!r}; expected a number or inf)")
    return value


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number (got {text!r}; expected a finite number)")
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not finite (got {text!r}; expected a finite number)")
    return value


def add_robot_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default=None, metavar="FILE",
                   help="robot description TOML (default: the paper robot, robots/zheng2013.toml)")


def load_robot(args):
    from .robot import load
    return load(args.robot or default_robot())


def print_json(obj) -> None:
    """Plain JSON: never Infinity/NaN (allow_nan=False raises if one slips through)."""
    print(json.dumps(obj, allow_nan=False))


class _Parser(argparse.ArgumentParser):
    """argparse, but usage errors are one `error:` line and exit status 2."""

    def error(self, message):
        raise UserError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="omnigen", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"omnigen {__version__}")
    parser.add_argument("--debug", action="store_true", help="show a traceback on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    debug = "--debug" in argv
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        return args.func(args) or 0
    except UserError as e:
        if debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
