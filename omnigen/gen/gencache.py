"""The cache of `omnigen generate`: what one run produced (files, warnings, summary), stored
under the key of everything it came from, so the next run with the same inputs only copies.

The key is the generated directory's own record (omnigen.gen.generate.inputs_record: the robot
file as named and its sha256, the path options, the omnigen version and the sha256 of the
generator's own sources and templates -- an editable install never bumps the version, its
sources' hash changes), plus the content of any file a path option names (--csv, --room),
the Python and the numerical libraries' versions (their float results may move). A changed
input is a new key; nothing is ever looked up by a partial match.

Where: $OMNIGEN_CACHE_DIR, else $XDG_CACHE_HOME/omnigen/generate, else
~/.cache/omnigen/generate. Clear it by removing that directory. An unreadable or unwritable
cache is no cache: a run then computes, as without one.
"""
from __future__ import annotations

import base64
import hashlib
import json
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .. import inputs

CACHE_ENV = "OMNIGEN_CACHE_DIR"
FORMAT = 1
KEEP_ENTRIES = 32           # the newest entries kept; older ones are removed when one is stored
# their float results are part of what a schedule is: a new version is a new key
_LIBRARIES = ("numpy", "scipy", "sympy", "jinja2")


@dataclass(frozen=True)
class Entry:
    files: dict[str, str | bytes]
    stderr: list[str]           # the warning lines the run printed, in order
    summary: list[str]          # the report lines after `generated N files in DIR`


def cache_dir() -> Path:
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "omnigen" / "generate"


def _library_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version
    out = {}
    for name in _LIBRARIES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = ""
    return out


def key_for(record: dict, files_named: dict[str, str | None]) -> str:
    """The key of one run: `record` (its inputs_record) and the files its options name
    ({option dest: path or None}), by content."""
    contents = {}
    for dest, path in sorted(files_named.items()):
        if path is None:
            continue
        try:
            contents[dest] = hashlib.sha256(inputs.read_bytes(path)).hexdigest()
        except OSError:         # unreadable, or a device that never ends: the run names it
            contents[dest] = None
    blob = json.dumps({"format": FORMAT, "inputs": record, "files": contents, "python": sys.version,
                       "libraries": _library_versions()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def load(key: str) -> Entry | None:
    """The entry stored under key, or None (none, or unreadable: compute)."""
    path = cache_dir() / f"{key}.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if data.get("format") != FORMAT:
            return None
        files: dict[str, str | bytes] = dict(data["text"])
        files.update({name: base64.b64decode(b) for name, b in data["bytes"].items()})
        entry = Entry(files, list(data["stderr"]), list(data["summary"]))
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    try:
        os.utime(path)          # recently used: kept by _prune
    except OSError:
        pass
    return entry


def store(key: str, entry: Entry) -> None:
    """Store entry under key (atomically: a reader sees all of it or none); errors ignored."""
    data = {"format": FORMAT,
            "text": {n: c for n, c in entry.files.items() if isinstance(c, str)},
            "bytes": {n: base64.b64encode(c).decode() for n, c in entry.files.items() if isinstance(c, bytes)},
            "stderr": entry.stderr, "summary": entry.summary}
    directory = cache_dir()
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=".json")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(data, f)
            os.replace(tmp, directory / f"{key}.json")
        except BaseException:
            os.unlink(tmp)
            raise
        _prune(directory)
    except OSError:
        pass


def _prune(directory: Path) -> None:
    entries = []
    for p in directory.glob("*.json"):
        try:
            entries.append((p.stat().st_mtime, p))
        except OSError:
            pass
    for _, p in sorted(entries, reverse=True)[KEEP_ENTRIES:]:
        try:
            p.unlink()
        except OSError:
            pass


class Tee:
    """A text stream that writes through to `stream` and keeps the lines it saw."""

    def __init__(self, stream):
        self._stream = stream
        self._text: list[str] = []

    def write(self, s: str) -> int:
        self._text.append(s)
        return self._stream.write(s)

    def flush(self) -> None:
        self._stream.flush()

    def lines(self) -> list[str]:
        return "".join(self._text).splitlines()

    def __getattr__(self, name):
        return getattr(self._stream, name)
