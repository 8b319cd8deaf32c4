"""omnigen's command line: argparse subcommands, one small function each.

Every UserError becomes one `error: ...` line on stderr and exit status 2; `--debug` shows the
traceback instead. Commands check their output paths and compute first, and write last, so a
failure leaves nothing half-written.
"""
from __future__ import annotations

import argparse
import contextlib
import difflib
import importlib
import json
import math
import os
import re
import sys
import tempfile
from pathlib import Path

from . import __version__
from .errors import ParamError, UserError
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

# The words that mean infinity where a radius is asked for (straight ahead); any other
# spelling that overflows to infinity (1e400) is refused, not read as straight.
INF_WORDS = frozenset({"inf", "+inf", "-inf", "infinity", "+infinity", "-infinity"})


def _float(text: str, expected: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number (got {text!r}; expected {expected})") from None
    if math.isinf(value) and text.strip().lower() not in INF_WORDS:
        raise argparse.ArgumentTypeError(f"too large (got {text!r}, beyond a double's range; expected {expected})")
    return value


def radius_arg(text: str) -> float:
    """A signed radius in mm, or inf/-inf (also +inf, infinity) for straight ahead."""
    value = _float(text, "a number of mm, or inf for straight ahead")
    if math.isnan(value):
        raise argparse.ArgumentTypeError(f"not a number (got {text!r}; expected a number of mm, or inf for "
                                         "straight ahead)")
    return value


def finite_float(text: str) -> float:
    value = _float(text, "a finite number")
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


# ---- naming options as the user typed them -------------------------------------------------------
def option_name(args, dest: str) -> str:
    """The option of `dest` as the user typed it (an old spelling stays the user's), else its
    first spelling (the one the help shows)."""
    return getattr(args, "_options", {}).get(dest, "--" + dest.replace("_", "-"))


def given(args, dest: str) -> bool:
    """Whether the user typed the option of `dest` (a default is not given)."""
    return dest in getattr(args, "_typed", ())


@contextlib.contextmanager
def options_for(args, **params):
    """Library ParamErrors inside become UserErrors naming the option of each parameter:
    `with options_for(args, radius_mm="radius_mm"): ...` (parameter=dest)."""
    try:
        yield
    except ParamError as e:
        # of several parameters at fault, name the options the user typed (when any were)
        typed = tuple(p for p in e.params if p in params and given(args, params[p]))
        blamed = ParamError(typed, e.message, e.value) if 0 < len(typed) < len(e.params) else e
        raise blamed.renamed({p: option_name(args, dest) for p, dest in params.items()}) from e


# ---- output paths: checked before any work, so a bad one costs nothing and writes nothing ---------
def _probe_writable(directory: Path, option: str, shown: str) -> None:
    """A temporary file made and removed in `directory`: the one test that also holds for root
    and for read-only or pseudo file systems."""
    try:
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=".omnigen-probe-")
    except OSError as e:
        raise UserError(f"{option}: cannot write into {str(directory)!r} (got {e.strerror}; expected a "
                        f"writable directory for {shown!r})") from None
    os.close(fd)
    os.unlink(tmp)


def check_out_dir(args, dest: str = "out") -> Path | None:
    """An output directory option: DIR itself writable, or a missing DIR whose parent exists and
    is writable (DIR is created when the files are written). A default (the user gave no
    option) may create its parents: that is the tool's own build/ tree."""
    value = getattr(args, dest)
    if value is None:
        return None
    option, out = option_name(args, dest), Path(value)
    if out.exists():
        if not out.is_dir():
            raise UserError(f"{option}: not a directory (got {value!r}; expected a directory to write into)")
        _probe_writable(out, option, value)
        return out
    parent = out.parent
    if not given(args, dest):
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
    if not parent.is_dir():
        what = "is not a directory" if parent.exists() else "does not exist"
        raise UserError(f"{option}: the parent directory {str(out.parent)!r} {what} (got {value!r}; "
                        "expected a directory in an existing one: create it first)")
    _probe_writable(parent, option, value)
    return out


def check_out_file(args, dest: str, suffix: str, created: Path | None = None) -> Path | None:
    """An output file option (e.g. --plot FILE.png): the right suffix, an existing writable
    parent directory (never created for it; `created`, the command's --out DIR about to be
    made, counts as existing), and not a directory itself."""
    value = getattr(args, dest)
    if value is None:
        return None
    option, target = option_name(args, dest), Path(value)
    if target.suffix.lower() != suffix:
        raise UserError(f"{option}: not a {suffix[1:].upper()} file name (got {value!r}; expected "
                        f"FILE{suffix}: only {suffix} is supported)")
    if target.is_dir():
        raise UserError(f"{option}: is a directory (got {value!r}; expected a file name FILE{suffix})")
    parent = target.parent
    if created is not None and parent.resolve() == created.resolve() and not parent.exists():
        return target                       # checked as --out DIR already
    if not parent.is_dir():
        what = "is not a directory" if parent.exists() else "does not exist"
        raise UserError(f"{option}: the directory {str(parent)!r} {what} (got {value!r}; expected "
                        f"FILE{suffix} in an existing directory)")
    _probe_writable(parent, option, value)
    return target


def write_outputs(args, outputs) -> list[Path]:
    """Write every output of a command as one step (codegen.write_targets: all or nothing).
    `outputs`: (dest, directory, {file name: content}, make the directory) per option; an OS
    error names the option whose path failed."""
    from .codegen import write_targets
    targets, owner, make_dirs = {}, {}, []
    for dest, directory, files, make in outputs:
        directory = Path(directory)
        if make:
            make_dirs.append(directory)
        for name, content in files.items():
            targets[directory / name] = content
            owner[directory / name] = owner[directory] = dest
    try:
        return write_targets(targets, make_dirs=tuple(make_dirs))
    except ParamError as e:
        failed = Path(e.value) if e.value is not None else None
        dest = next((owner[p] for p in (failed, *(failed.parents if failed else ())) if p in owner),
                    outputs[0][0])
        raise e.renamed({"out_dir": option_name(args, dest)}) from e


# ---- the parser ---------------------------------------------------------------------------------
_ARGUMENT_PREFIX = re.compile(r"^argument (\S+): ")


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
            name, eq, _ = token.partition("=")
            action = known.get(name)
            if action is None:
                raise UserError(self._unknown(name, known))
            typed[action.dest] = name
            out.append(token)
            i += 1
            if action.nargs is None and not eq and i < len(args):       # it takes one value
                nxt = args[i]
                if nxt.startswith("-") and not nxt.startswith("--") and nxt.partition("=")[0] not in known:
                    out[-1] = f"{token}={nxt}"
                    i += 1
        self._typed_now = typed
        return out

    def _unknown(self, name: str, known) -> str:
        close = difflib.get_close_matches(name, [s for s in known if s.startswith("--")], n=1, cutoff=0.6)
        hint = f"did you mean {close[0]}?" if close else f"see `{self.prog} --help`"
        return f"{name}: unknown option of `{self.prog}` (got {name!r}; expected one of its options: {hint})"

    def parse_known_args(self, args=None, namespace=None):
        args = self._prepare(sys.argv[1:] if args is None else list(args))
        typed = self._typed_now
        names = {a.dest: a.option_strings[0] for a in self._actions if a.option_strings}
        ns, extra = super().parse_known_args(args, namespace)
        # a subcommand's parser ran inside: its names come on top of this parser's
        ns._options = {**names, **typed, **getattr(ns, "_options", {})}
        ns._typed = {*typed, *getattr(ns, "_typed", ())}
        return ns, extra

    def error(self, message):
        m = _ARGUMENT_PREFIX.match(message)
        if m:       # `argument --radius-mm/--radius: ...` -> the spelling the user typed
            spellings = m.group(1).split("/")
            shown = next((s for s in spellings if s in self._typed_now.values()), spellings[0])
            raise UserError(f"{shown}: {message[m.end():]} ({self.prog})")
        # `the following arguments are required: --radius-mm/--radius` -> the first spelling
        message = re.sub(r"(--[\w-]+)(?:/--[\w-]+)+", r"\1", message)
        raise UserError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="omnigen", description="A four-wheel-steering robot's float model -> fixed-point "
                     "tables, schedules and AVR firmware, proven against the model in simavr.")
    parser.add_argument("--version", action="version", version=f"omnigen {__version__}")
    parser.add_argument("--debug", action="store_true", help="show a traceback on errors (default: off)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    for p in sub.choices.values():      # `omnigen CMD ... --debug` works as well
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show a traceback on errors (default: off)")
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
        status = args.func(args) or 0
        sys.stdout.flush()          # a closed pipe shows here, not at the interpreter's exit
        return status
    except UserError as e:
        if debug:
            raise
        print(f"error: {e}", file=sys.stderr)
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
