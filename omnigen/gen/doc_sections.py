"""Generated sections of hand-written pages: a body between a BEGIN and an END marker line,
everything else on the page left as it is. Each page's generator owns its markers and its body;
this module owns finding them and rewriting the file (only when it changes)."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

from ..errors import UserError


def replace_section(text: str, begin: str, end: str, body: str, where: str) -> str:
    """`text` with what stands between its one `begin` and its one `end` marker replaced by
    `body` (the markers kept, `body` on the lines after `begin`). UserError naming `where` when
    the markers are missing, doubled or out of order."""
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise UserError(f"{where}: no single pair of markers for the generated section (got {text.count(begin)} "
                        f"BEGIN and {text.count(end)} END; expected one line {begin!r} and after it one {end!r})")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{begin}\n{body}{end}{tail}"


def rewrite(path: str | Path, render: Callable[[str], str]) -> bool:
    """Regenerate the page at `path` in place (`render`: its text -> the new text); True if it
    changed, and then only is the file written."""
    p = Path(path)
    text = p.read_text(encoding="utf-8")
    new = render(text)
    if new == text:
        return False
    p.write_text(new, encoding="utf-8")
    return True
