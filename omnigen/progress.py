"""The one progress bar of every command that can take more than a couple of seconds (room
planning, simulation, upload, a calibration run, the figure tools): tqdm's, on stderr, and
only when stderr is a terminal; never with --json (cli.main calls `configure`), in a pipe or a
log file, where the output is the result alone.

    with progress.bar("upload schedule.bin", total=len(image), unit="B") as b:
        b.set(done)             # absolute progress (or b.update(n), relative)

Imports nothing of omnigen's and tqdm only when a bar is shown, so any layer may use it.
"""
from __future__ import annotations

import contextlib
import sys

_hidden = False
_live = 0                   # bars drawn now: a line said meanwhile goes above them


def configure(json: bool = False) -> None:
    """Hide every bar of this run (--json: the output is a document)."""
    global _hidden
    _hidden = bool(json)


def shown() -> bool:
    """Whether bars are drawn: stderr a terminal, and not hidden."""
    if _hidden:
        return False
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


class _Bar:
    """Drawn from its first step on, not before: a prompt printed between opening the bar and
    the work it measures is not interleaved with an empty bar."""

    def __init__(self, kwargs: dict | None):
        self._kwargs, self._bar = kwargs, None

    def _tqdm(self):
        global _live
        if self._bar is None and self._kwargs is not None:
            from tqdm import tqdm
            self._bar = tqdm(**self._kwargs)
            _live += 1
        return self._bar

    def set(self, done: float) -> None:
        b = self._tqdm()
        if b is not None:
            b.update(max(0.0, done - b.n))

    def update(self, n: float = 1) -> None:
        b = self._tqdm()
        if b is not None:
            b.update(n)

    def describe(self, text: str) -> None:
        if self._kwargs is not None:
            self._kwargs["desc"] = text
        if self._bar is not None:
            self._bar.set_description_str(text, refresh=False)

    def close(self) -> None:
        global _live
        if self._bar is not None:
            self._bar.close()
            self._bar = None
            _live -= 1


def say(text: str) -> None:
    """A line on stderr that does not tear a bar drawn meanwhile."""
    if _live:
        from tqdm import tqdm
        tqdm.write(text, file=sys.stderr)
    else:
        print(text, file=sys.stderr)


@contextlib.contextmanager
def bar(desc: str, total: float | None = None, unit: str = "it", unit_scale: bool = False):
    """A bar for `total` units (None: a count and a rate only); a no-op object when not shown."""
    if not shown():
        yield _Bar(None)
        return
    b = _Bar(dict(total=total, desc=desc, unit=unit, unit_scale=unit_scale, file=sys.stderr, leave=False,
                  dynamic_ncols=True, mininterval=0.2,
                  bar_format=None if total else "{desc}: {n_fmt} {unit} {elapsed}"))
    try:
        yield b
    finally:
        b.close()
