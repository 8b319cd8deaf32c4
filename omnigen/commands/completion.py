"""`omnigen completion bash|zsh|fish`: a shell completion script, generated from the parser
itself (shtab), so it never drifts from the options: every command and option, the choices
of an option, robot files (*.toml) for --robot, serial ports for --port, files and
directories where an option takes one.

    source <(omnigen completion bash)                # or into ~/.bash_completion
    omnigen completion zsh > ~/.zfunc/_omnigen       # a directory on $fpath
    omnigen completion fish > ~/.config/fish/completions/omnigen.fish
"""
from __future__ import annotations

SHELLS = ("bash", "zsh", "fish")

# Completers shtab does not have: robot files and serial ports (bash needs a function each).
_TOML = {"bash": "_omnigen_compgen_toml", "zsh": "_files -g '*.toml'",
         "fish": "(__fish_complete_suffix .toml)"}
_PORT = {"bash": "_omnigen_compgen_port", "zsh": "_files -g '/dev/tty(USB|ACM)*(N)' -g '/dev/pts/*(N)'",
         "fish": "(ls /dev/ttyUSB* /dev/ttyACM* /dev/pts/* 2>/dev/null)"}
_BASH_PREAMBLE = """
# robot files (*.toml) and directories to look into
_omnigen_compgen_toml() {
  compgen -d -S / -- "$1"
  compgen -f -X '!*.toml' -- "$1"
}
# serial ports: USB adapters, and the ptys `omnigen sim --pty` prints
_omnigen_compgen_port() {
  compgen -f -- "${1:-/dev/tty}" | grep -E '^/dev/(tty(USB|ACM)|pts/)' || compgen -f -- "$1"
}
"""


def register(sub) -> None:
    p = sub.add_parser("completion", help="print a shell completion script (bash, zsh or fish)")
    p.add_argument("shell", choices=SHELLS, help="the shell to complete in")
    p.set_defaults(func=run)


def script(parser, shell: str) -> str:
    """The completion script of `parser` for `shell`."""
    import argparse
    import shtab

    def walk(p, flashing: bool = False):
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, child in action.choices.items():
                    walk(child, child.prog.endswith(" flash"))
                continue
            if action.dest == "robot":
                action.complete = _TOML
            elif action.dest == "port" and not flashing:      # flash's --port is avrdude's -P
                action.complete = _PORT
            elif action.choices is None and action.metavar and (
                    "FILE" in str(action.metavar) or str(action.metavar).endswith((".png", ".bin", ".csv", ".json",
                                                                                   ".toml", ".hex", ".md"))):
                action.complete = shtab.FILE
            elif action.choices is None and action.metavar and "DIR" in str(action.metavar):
                action.complete = shtab.DIRECTORY
    walk(parser)
    return shtab.complete(parser, shell=shell, preamble={"bash": _BASH_PREAMBLE} if shell == "bash" else "")


def run(args) -> int:
    from ..cli import build_parser
    print(script(build_parser(), args.shell))
    return 0
