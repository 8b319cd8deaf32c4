"""The settings' generated firmware facts (omnigen.twin.settings -> settings_table.h/.c): the
EEPROM record's header and the apply table come from the one Python owner. Each setting's change
is pushed by calls that take its value, every setting a call takes makes that call, and the
table names settings by id name, so the order of SCHEMA decides the ids and nothing else."""
from __future__ import annotations

import dataclasses
import re

from hypothesis import given, settings as hsettings, strategies as st

from omnigen.gen.codegen import render
from omnigen.model import robot as robot_mod
from omnigen.twin import settings, store
from conftest import DEFAULT_ROBOT


def _keys(call: settings.Call) -> set[str]:
    out = set()
    for a in call.args:
        if isinstance(a, tuple):
            out |= set(a)
        elif isinstance(a, str) and "." in a:
            out.add(a)
    return out


def test_every_change_is_pushed_by_a_call_that_takes_it():
    for s in settings.SCHEMA:
        assert s.apply, s.key
        assert any(s.key in _keys(c) for c in s.apply), f"{s.key}: no call of its apply takes its value"
        for c in s.apply:
            for key in _keys(c):
                assert key in settings.BY_KEY, f"{s.key}: {c.func} takes {key}, not a setting"
                # the setter takes the other value too: a change of that one must call it as well
                assert c in settings.BY_KEY[key].apply, f"{key} changes without calling {c.func}"


def test_the_record_header_is_the_one_the_python_writes():
    rob = robot_mod.load(DEFAULT_ROBOT)
    values = [sp.default for sp in settings.specs(rob)]
    rec = settings.record(rob, values, seq=9)
    at = settings.RECORD_AT
    assert len(rec) == settings.RECORD_BYTES == store.SETTINGS_BYTES
    assert rec[at["magic"]] == settings.RECORD_MAGIC and rec[at["seq"]] == 9
    assert rec[at["count"]] == len(values) and rec[at["format"]] == settings.SETTINGS_FORMAT
    assert settings.read_record(rob, rec) == (9, values)
    header = render("settings_table.h.j2", **settings.settings_context(rob, "robot.toml"))
    assert f"SETTINGS_RECORD_HEADER = {settings.RECORD_HEADER}," in header
    for name, offset in at.items():
        assert f"SETTINGS_RECORD_AT_{name.upper()} = {offset}," in header


def _cases(schema) -> dict[str, tuple[str, ...]]:
    """{setting name: its case's C calls} of the table rendered for this SCHEMA order."""
    names = {s.key: s.name for s in schema}
    out = {}
    for s in schema:
        out[s.name] = tuple(c.c(names) for c in s.apply)
    return out


@hsettings(max_examples=30, deadline=None)
@given(st.permutations(settings.SCHEMA))
def test_the_order_of_the_list_changes_only_the_ids(order):
    rob = robot_mod.load(DEFAULT_ROBOT)
    original = settings.SCHEMA
    try:
        settings.SCHEMA = tuple(order)
        source = render("settings_table.c.j2", **settings.settings_context(rob, "robot.toml"))
        cases = settings.apply_cases()
    finally:
        settings.SCHEMA = original
    # every setting has its own case with the same calls, whatever its id
    by_name = {s.name: tuple(calls) for group, calls in cases for s in group}
    assert by_name == _cases(original)
    # the calls read values by the id's name, never by a number
    body = source[source.index("void settings_apply"):]
    assert not re.search(r"v\[\d", body)
    # one case each of the robot's settings (a setting of a table it lacks has none)
    assert body.count("case SETTING_") == len(settings.schema(rob)) == sum(s.section is None for s in original)



def test_a_setter_without_a_header_is_declared_by_the_table(monkeypatch):
    """A new setter needs no header of its own: settings_table.h declares it (one int16_t per
    argument) and the .c defining it includes settings_table.h."""
    rob = robot_mod.load(DEFAULT_ROBOT)
    mine = settings.Call("ir_set_polarity", ("ir.active_low",), None)
    schema = tuple(dataclasses.replace(s, apply=(mine,)) if s.key == "ir.active_low" else s
                   for s in settings.SCHEMA)
    monkeypatch.setattr(settings, "SCHEMA", schema)
    ctx = settings.settings_context(rob, "robot.toml")
    header, source = render("settings_table.h.j2", **ctx), render("settings_table.c.j2", **ctx)
    assert header.count("void ir_set_polarity(int16_t a0);") == 1
    assert "ir_set_polarity(v[SETTING_IR_ACTIVE_LOW]);" in source
    assert '#include "ir.h"' not in source          # nothing else of ir.h is called
    monkeypatch.undo()                # the real table declares exactly its headerless setters
    header = render("settings_table.h.j2", **settings.settings_context(rob, "robot.toml"))
    declared = re.findall(r"^void (\w+)\(int16_t", header, re.M)
    assert declared == [c.func for c in dict.fromkeys(c for s in settings.SCHEMA for c in s.apply if c.header is None)]
