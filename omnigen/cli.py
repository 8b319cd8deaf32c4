"""omnigen's command line: argparse subcommands, one small function each.

Every UserError becomes one `error: ...` line on stderr and exit status 2; `--debug` shows the
traceback instead. Commands check their output paths and compute first, and write last, so a
failure leaves nothing half-written.
"""
from __future__ import annotations

import argparse
import ast
import difflib
import os
import re
import sys

import importlib

from . import __version__, defaults, progress
from .errors import UserError

# Subcommand modules (omnigen/commands/), in the order `omnigen --help` lists them: each has
# `register(subparsers)` adding its parsers with `func=`. Imported only when needed: a command
# named on the command line loads its own module alone (`omnigen stop` must not wait for numpy);
# --help, no command or an unknown one loads them all. tests/test_cli.py checks SUBCOMMANDS
# against what the modules register.
COMMANDS = ("angles", "tables", "schedule", "generate", "build", "flash", "wiring", "sim", "link", "config",
            "check", "calibrate", "teleop", "dev", "completion")
SUBCOMMANDS = {"angles": "angles", "tables": "tables", "schedule": "schedule", "generate": "generate",
               "build": "build", "size": "build", "firmware-flags": "build", "flash-tables": "build", "flash": "flash", "wiring": "wiring", "sim": "sim",
               "status": "link", "drive": "link", "stop": "link", "run": "link", "monitor": "link",
               "upload": "link", "config": "config", "check": "check", "calibrate": "calibrate",
               "teleop": "teleop", "bench": "dev", "results": "dev", "regen": "dev",
               "completion": "completion"}


def command_module(name: str):
    return importlib.import_module(f".commands.{name}", __package__)


def _named_command(argv) -> str | None:
    """The subcommand the arguments name (the first word that is not an option), if known."""
    for token in argv:
        if token == "--":
            return None
        if not token.startswith("-"):
            return token if token in SUBCOMMANDS else None
    return None

# ---- the parser ---------------------------------------------------------------------------------
_ARGUMENT_PREFIX = re.compile(r"^argument (\S+): ")
_UNKNOWN_COMMAND = re.compile(r"^argument COMMAND: invalid choice: (.*) \(choose from [^(]*\)$", re.S)


class _Parser(argparse.ArgumentParser):
    """argparse, but

    - usage errors are one `error:` line and exit status 2, naming the option as typed;
    - an unknown option says so and suggests the closest known one;
    - a value that starts with `-` (-500, -inf, -1e3, -100:100, -x^2) is the value of the
      option before it, never taken for an option: argparse only knows plain negative
      numbers, so `--radius -inf` failed where `--radius -500` worked;
    - no abbreviations: `--rad` is unknown, not a guess among --radius and --radius-min-mm.
    """

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)
        self._typed_now: dict[str, str] = {}

    def _option_actions(self) -> dict[str, argparse.Action]:
        return {s: a for a in self._actions for s in a.option_strings}

    def _prepare(self, args: list[str]) -> list[str]:
        """Join `--opt -value` into `--opt=-value`, refuse unknown options, note what was typed."""
        known = self._option_actions()
        has_commands = any(isinstance(a, argparse._SubParsersAction) for a in self._actions)
        out: list[str] = []
        typed: dict[str, str] = {}
        i = 0
        while i < len(args):
            token = args[i]
            if token == "--":
                out += args[i:]
                break
            if not token.startswith("-") or token == "-":
                if has_commands:            # the rest belongs to the subcommand's parser
                    out += args[i:]
                    break
                out.append(token)
                i += 1
                continue
            name, eq, value = token.partition("=")
            action = known.get(name)
            if action is None:
                raise UserError(self._unknown(name, known))
            typed[action.dest] = name
            out.append(token)
            i += 1
            given = value if eq else args[i] if i < len(args) else None
            if action.nargs in (None, "?") and given is not None and not given.strip():
                raise UserError(self._empty(name, action, given))
            if action.nargs is None and not eq and i < len(args):       # it takes one value
                nxt = args[i]
                if nxt.startswith("-") and not nxt.startswith("--") and nxt.partition("=")[0] not in known:
                    out[-1] = f"{token}={nxt}"
                    i += 1
        self._typed_now = typed
        return out

    def _empty(self, name: str, action, given: str) -> str:
        """An option given an empty (or blank) value: `--dump ""` from an unset shell variable
        would otherwise mean the option's absence (nothing dumped, no robot checked)."""
        what = action.metavar or action.dest.upper()
        return (f"{name}: empty (got {given!r}; expected {what}: see `{self.prog} --help`, or leave the option out for "
                "its default)")

    def _unknown(self, name: str, known) -> str:
        close = difflib.get_close_matches(name, [s for s in known if s.startswith("--")], n=1, cutoff=0.6)
        hint = f"did you mean {close[0]}?" if close else f"see `{self.prog} --help`"
        return f"{name}: unknown option of `{self.prog}` (got {name!r}; expected one of its options: {hint})"

    def parse_known_args(self, args=None, namespace=None):
        args = self._prepare(sys.argv[1:] if args is None else list(args))
        typed = self._typed_now
        names = {a.dest: a.option_strings[0] for a in self._actions if a.option_strings}
        ns, extra = super().parse_known_args(args, namespace)
        if not hasattr(ns, "_prog"):        # the innermost (sub)command's, for parse_args' error
            ns._prog = self.prog
        # a subcommand's parser ran inside: its names come on top of this parser's
        ns._options = {**names, **typed, **getattr(ns, "_options", {})}
        ns._typed = {*typed, *getattr(ns, "_typed", ())}
        return ns, extra

    def parse_args(self, args=None, namespace=None):
        ns, extra = self.parse_known_args(args, namespace)
        if extra:
            # argparse's "omnigen: unrecognized arguments: X" names neither the command nor the fix
            raise UserError(f"{extra[0]}: not an argument of `{ns._prog}` (got {' '.join(extra)!r}; expected only "
                            f"what `{ns._prog} --help` shows)")
        return ns

    def error(self, message):
        unknown = _UNKNOWN_COMMAND.match(message)
        if unknown:         # argparse lists every command here, the ones --help leaves out too
            listed = [a.dest for act in self._actions if isinstance(act, argparse._SubParsersAction)
                      for a in act._choices_actions]
            word = ast.literal_eval(unknown.group(1))     # argparse gives the word's repr
            close = difflib.get_close_matches(word, listed, n=1, cutoff=0.6)
            hint = ("; a crab is `omnigen drive --crab-deg PHI`" if word == "crab"      # the line protocol's word
                    else f"; did you mean {close[0]}?" if close else "")
            raise UserError(f"{word}: not a command of omnigen (got {word!r}; expected one of {', '.join(listed)}: "
                            f"`omnigen --help` says what each does{hint})")
        m = _ARGUMENT_PREFIX.match(message)
        if m:       # `argument --radius-mm/--radius: ...` -> the spelling the user typed
            spellings = m.group(1).split("/")
            shown = next((s for s in spellings if s in self._typed_now.values()), spellings[0])
            raise UserError(f"{shown}: {message[m.end():]} ({self.prog})")
        # `the following arguments are required: --radius-mm/--radius` -> the first spelling
        message = re.sub(r"(--[\w-]+)(?:/--[\w-]+)+", r"\1", message)
        raise UserError(f"{self.prog}: {message}")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser; `only`: the one subcommand to set up (its module alone is imported)."""
    parser = _Parser(prog="omnigen", description="A four-wheel-steering robot's float model -> fixed-point "
                     "tables, schedules and AVR firmware, proven against the model in simavr.")
    parser.add_argument("--version", action="version", version=f"omnigen {__version__}")
    parser.add_argument("--debug", action="store_true", help="show a traceback on errors (default: off)")
    defaults.add_options(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in ((SUBCOMMANDS[only],) if only else COMMANDS):
        command_module(name).register(sub)
    for p in sub.choices.values():      # `omnigen CMD ... --debug` works as well
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show a traceback on errors (default: off)")
        defaults.add_options(p, default=argparse.SUPPRESS)
    return parser


def one_line(text: str) -> str:
    r"""An error message as one line: a newline or control byte in what it quotes (a path typed
    as $'a\nb', a port name from the environment) escaped as Python writes it (\n, \x01)."""
    return text if text.isprintable() else "".join(c if c.isprintable() else ascii(c)[1:-1] for c in text)


def _run_command(args) -> int:
    """args.func(args); a command that talks to a robot (--port) with SIGTERM and SIGHUP raised
    where it is, as Ctrl-C is: its way out stops the robot (the link's stop byte) instead of the
    default end of the process, which left a `drive --duration-s` or `monitor` driving on until
    the deadman. Ended so, the exit status is 128 + the signal, as the shell reports it."""
    if not getattr(args, "needs_port", False):
        return args.func(args) or 0
    from .link.session import Hangup, hangup_raises
    try:
        with hangup_raises():
            return args.func(args) or 0
    except Hangup as e:
        return e.status


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    debug = "--debug" in argv
    try:
        parser = build_parser(only=_named_command(argv))
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        defaults.apply(args)        # --robot and --port from OMNIGEN_* or omnigen.toml when not typed
        progress.configure(json=getattr(args, "json", False))       # no bars under --json
        status = _run_command(args)
        sys.stdout.flush()          # a closed pipe shows here, not at the interpreter's exit
        return status
    except UserError as e:
        if debug:
            raise
        print(f"error: {one_line(str(e))}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader went away (`omnigen angles ... | head -1`): what it read was right, the
        # rest is not wanted. Python's recipe: point stdout at devnull, so the flush at exit
        # does not fail again. Exit 141 = 128 + SIGPIPE, what a shell reports for any other
        # tool stopped by the closed pipe (`set -o pipefail` scripts see the usual status).
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
