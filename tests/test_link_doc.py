"""docs/link.md's upload and EEPROM tables are generated (omnigen.dev.link_doc, `make docs-link`)
from the modules that own them: a stale page fails here, and the tables say what the owners say."""
from __future__ import annotations

from conftest import REPO, run_omnigen

from omnigen.dev import link_doc
from omnigen.link import protocol
from omnigen.twin import settings, store


def test_the_page_is_current(tmp_path):
    copy = tmp_path / "link.md"
    copy.write_text((REPO / "docs" / "link.md").read_text(encoding="utf-8"), encoding="utf-8")
    assert link_doc.write_docs(copy) is False, "docs/link.md is stale: run make docs-link"


def test_the_tables_are_the_owners_facts():
    ee = link_doc.eeprom_tables()
    for address, n, _ in store.REGIONS:
        assert f"| 0x{address:03X} | {n} |" in ee
    # the field rows add up to the records' sizes
    rows = [line for line in ee.splitlines() if line.startswith("| ") and line[2].isdigit() and "`" in line]
    pointer = rows[:len(store.POINTER_FIELDS)]
    assert sum(int(r.split("|")[2]) for r in pointer) == store.POINTER.size
    copy_rows = rows[len(store.POINTER_FIELDS):]
    # the record of a robot without the optional tables (theirs hold one value more each)
    base = sum(s.section is None for s in settings.SCHEMA)
    assert int(copy_rows[-1].split("|")[1]) == settings.RECORD_HEADER + 2 * base
    up = link_doc.upload_tables()
    for word in protocol.UPLOAD_STATES + protocol.CHECK_STATES:
        assert f"| `{word}` |" in up


def test_missing_markers_are_one_error_line(tmp_path):
    page = tmp_path / "link.md"
    page.write_text("# The host link\n", encoding="utf-8")
    r = run_omnigen("regen", "link-docs", "--path", str(page))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and r.stderr.startswith("error:")
    assert "upload" in r.stderr and "BEGIN" in r.stderr
    assert page.read_text(encoding="utf-8") == "# The host link\n"
