"""What every command shares: option types, the robot option, JSON output, naming options as
the user typed them, and output paths checked before any work and written all or none."""
from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

from ..errors import ParamError, UserError
from ..options import Options, finite_float, radius_arg  # noqa: F401 - the commands' option types
from ..link.protocol import DEFAULT_BAUD
from ..resources import default_robot


def add_robot_arg(p) -> None:
    p.add_argument("--robot", default=None, metavar="FILE",
                   help="robot description TOML (default: OMNIGEN_ROBOT, else robot in omnigen.toml here or "
                        "above, else the paper robot, robots/zheng2013.toml)")


def load_robot(args):
    from ..model.robot import load       # numpy's import with it: only for the commands that read a robot
    return load(args.robot or default_robot())


def print_json(obj) -> None:
    """Plain JSON: never Infinity/NaN (allow_nan=False raises if one slips through)."""
    print(json.dumps(obj, allow_nan=False))


# ---- naming options as the user typed them (omnigen.options owns it) --------------------------------
def option_name(args, dest: str) -> str:
    """The option of `dest` as the user typed it, else its first spelling."""
    return Options(args).name(dest)


def given(args, dest: str) -> bool:
    """Whether the user typed the option of `dest` (a default is not given)."""
    return Options(args).typed(dest)


def options_for(args, **params):
    """Library ParamErrors inside become UserErrors naming the option of each parameter:
    `with options_for(args, radius_mm="radius_mm"): ...` (parameter=dest)."""
    return Options(args).renaming(**params)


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
    targets, owner, make_dirs = {}, {}, []
    for dest, directory, files, make in outputs:
        directory = Path(directory)
        if make:
            make_dirs.append(directory)
        for name, content in files.items():
            targets[directory / name] = content
            owner[directory / name] = owner[directory] = dest
    try:
        from ..gen.codegen import write_targets
        return write_targets(targets, make_dirs=tuple(make_dirs))
    except ParamError as e:
        failed = Path(e.value) if e.value is not None else None
        dest = next((owner[p] for p in (failed, *(failed.parents if failed else ())) if p in owner),
                    outputs[0][0])
        raise e.renamed({"out_dir": option_name(args, dest)}) from e


def add_port_args(p) -> None:
    """--port, --baud, --robot and --timeout-s of every command that talks to a robot."""
    p.add_argument("--port", default=None, metavar="PORT",
                   help="serial port of the robot (/dev/ttyUSB0; the path `omnigen sim --pty` prints; default: "
                        "OMNIGEN_PORT, else port in omnigen.toml here or above)")
    p.set_defaults(needs_port=True)
    p.add_argument("--baud", type=int, default=None, metavar="BAUD",
                   help=f"line rate (default: the --robot file's mcu.baud, else {DEFAULT_BAUD})")
    p.add_argument("--robot", metavar="FILE", default=None,
                   help="the robot file: its mcu.baud, and a check that the firmware was built for it "
                        "(default: OMNIGEN_ROBOT, else robot in omnigen.toml here or above, else none)")
    p.add_argument("--timeout-s", type=float, default=1.0, metavar="S",
                   help="how long to wait for each reply (default 1 s)")


# ---- the path options of schedule, generate, sim and flash (omnigen.plan.path_kinds declares them) ---
def add_path_args(parser) -> None:
    """The path and planning options, as one argument group. Lengths carry their unit in the
    name; the old spellings (--circle, --line, --figure8, --lane-change, --length) still work."""
    from ..plan.path_kinds import add_arguments
    parser.set_defaults(path_dests=add_arguments(parser))


def warn(line: str) -> None:
    print(line, file=sys.stderr)


def path_options(args) -> dict:
    """The path and planning options given, by dest (what a generated directory records)."""
    from ..plan.from_options import recorded
    return recorded(Options(args), getattr(args, "path_dests", ()))


def schedule_from_args(args, robot):
    """The schedule (or a room's coverage schedule) the path options describe; its warnings on
    stderr."""
    from ..plan.from_options import schedule_from
    return schedule_from(Options(args), robot, warn)


def check_image_size(sched) -> None:
    """The image against the EEPROM area and the flash: warning lines on stderr, or UserError."""
    from ..plan.from_options import check_image_size as check
    check(sched, warn)


def report_footprint(elf: Path, obj_dir: Path, robot=None) -> int:
    """The firmware's size summary (build, flash); a warning line per budget exceeded. `robot`:
    the one it was built for, whose features set the flash budget (None: the base budget)."""
    from ..run import toolchain
    from ..target import flash_budget_bytes
    budget = flash_budget_bytes(robot is not None and robot.has_sensors)
    print(toolchain.summary(elf, obj_dir, budget))
    for what in toolchain.footprint(elf, obj_dir, budget).over_budget():
        print(f"warning: {elf}: {what} (docs/performance.md)", file=sys.stderr)
    return 0


# ---- the bring-up commands' robot (omnigen.link.bringup) ----------------------------------------------
def needs_a_terminal(command: str, instead: str) -> None:
    """Before the port is opened: a curses screen needs a terminal on stdin and stdout (and a
    TERM it knows). `instead`: what a script uses in its place."""
    import curses
    if not (sys.stdin.isatty() and sys.stdout.isatty()):
        raise UserError(f"{command}: needs a terminal (got stdin or stdout redirected or not a tty; expected "
                        f"to run in a terminal: {instead})")
    try:
        curses.setupterm()
    except curses.error as e:
        raise UserError(f"{command}: the terminal is unusable for it (got {e}; expected TERM naming a known "
                        "terminal, e.g. TERM=xterm-256color)") from None


def robot_file(args):
    """(the robot, its path as shown) of --robot, else the paper robot's."""
    from ..link.bringup import robot_file as lookup
    return lookup(args.robot)


def connect(args, robot=None, path: str | None = None, specs=None):
    """The link to the robot of --port/--baud/--timeout-s, checked to run firmware built for
    the robot file (--robot, else the default one)."""
    from ..link.bringup import connect as open_robot
    if robot is None:
        robot, path = robot_file(args)
    return open_robot(args.port, args.baud, args.timeout_s, robot, path, bool(args.robot), specs)
