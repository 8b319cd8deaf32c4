"""The error types the CLI turns into a single `error:` line and exit status 2."""
from __future__ import annotations

from typing import Mapping

_NO_VALUE = object()


class UserError(Exception):
    """Bad input of any kind. The message is the whole line after `error: `."""


class ParamError(UserError):
    """A bad value of a library function's parameter, named as the library names it
    (`radius_mm`, `length_mm`, `x_range`, ...): library code never knows the command-line
    option or the robot key a value came from. The CLI renames it (`renamed`) to what the
    user typed. `param` may be a tuple when a combination is at fault (`x_expr/y_expr`)."""

    def __init__(self, param: str | tuple[str, ...], message: str, value=_NO_VALUE):
        self.params = (param,) if isinstance(param, str) else tuple(param)
        self.message = message
        self.value = None if value is _NO_VALUE else value
        super().__init__(f"{'/'.join(self.params)}: {message}")

    def renamed(self, names: Mapping[str, str]) -> UserError:
        """The same line, each parameter replaced by names[parameter] where it has one."""
        where = "/".join(dict.fromkeys(names.get(p, p) for p in self.params))
        return UserError(f"{where}: {self.message}")


def toml_error(e: ValueError) -> str:
    """What is wrong with TOML text tomllib refused, for an error line: its own message, or, for
    an integer of more digits than Python converts (a plain ValueError), that."""
    if type(e).__name__ == "TOMLDecodeError":
        return str(e)
    return "an integer of more than 4300 digits"
