"""The one error type the CLI turns into a single `error:` line and exit status 2."""
from __future__ import annotations


class UserError(Exception):
    """Bad input of any kind. The message is the whole line after `error: `."""
