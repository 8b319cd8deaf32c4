"""`omnigen config` (omnigen/commands/config.py), the link's settings calls (omnigen/link/session.py) and
the robot-file editing under --save-robot (omnigen/model/robot_edit.py): against the compiled firmware
in simavr on a pseudo-terminal, as a person runs it; bad input is refused before anything is
sent."""
from __future__ import annotations

import difflib
import json
import shutil

import pytest
from hypothesis import example, given, settings as hsettings, strategies as st
from conftest import REPO, assert_one_error_line, run_omnigen
from test_link import harness_pty

from omnigen.dev import bringup_doc
from omnigen.link import session as link
from omnigen.plan import paths, schedule
from omnigen.model import robot_edit
from omnigen.twin import settings
from omnigen.run import sim
from omnigen.model.robot import load, parse

ROBOT_FILE = REPO / "robots" / "zheng2013.toml"
ROBOT = load(ROBOT_FILE)
SPECS = settings.specs(ROBOT)
ID = {s.setting.key: s.id for s in SPECS}


def omnigen(*args, timeout=120):
    return run_omnigen(*args, timeout=timeout)


@pytest.fixture(scope="module")
def elf():
    return sim.firmware_for(ROBOT, schedule.schedule_for(ROBOT, paths.line(150.0)), str(ROBOT_FILE))


@pytest.fixture
def robot(elf, tmp_path):
    """A fresh simulated robot (blank EEPROM) on a pty; `.restart()` resets it keeping the EEPROM."""
    class Robot:
        def __init__(self):
            self.eeprom = tmp_path / "eeprom.bin"
            self.sim = harness_pty(elf, self.eeprom)

        @property
        def port(self):
            return self.sim.port

        def restart(self):
            self.sim.close()
            self.sim = harness_pty(elf, self.eeprom)

        def values(self):
            with link.Link(self.port) as ln:
                return {s.setting.key: ln.get_setting(s) for s in SPECS if s.available}, ln.status()

    r = Robot()
    yield r
    r.sim.close()


# ---- refused before anything is sent (no robot needed: the port does not even exist) -----------------------
@pytest.mark.parametrize("assignment,fragments", [
    ("modules.FL.trim_us=99", ("modules.FL.trim_us", "'99'", "-50 .. 50 µs")),
    ("geometry.link_mm=80", ("geometry.link_mm", "fixed at build", "omnigen flash")),
    ("pins.servo_FL=PB6", ("pins.servo_FL", "fixed at build")),
    ("modules.FL.trim=1", ("modules.FL.trim", "did you mean modules.FL.trim_us?")),
    ("battery.nominal_v=12", ("battery.nominal_v", "[battery]")),
    ("ir.on_clear=later", ("ir.on_clear", "resume or abort")),
    ("motor.left_gain=2.5", ("motor.left_gain", "0.75 .. 1.25")),
    ("drive.max_speed_mm_s", ("KEY=VALUE",)),
    ("list", ("list: not KEY=VALUE", "with no KEY=VALUE lists the settings")),    # as the help's "list" reads
])
def test_bad_assignments_are_refused_before_the_port_opens(assignment, fragments):
    proc = omnigen("config", "--port", "/dev/omnigen-no-such-port", "modules.FR.trim_us=1", assignment)
    assert_one_error_line(proc, *fragments)
    assert "no such port" not in proc.stderr


@hsettings(max_examples=40, deadline=None)
@given(word=st.text(st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=30)
       .filter(lambda w: "=" not in w and not w.startswith("-")))
@example(word="list")
@example(word=" ")
def test_any_word_without_a_value_is_one_line_before_the_port_opens(word):
    proc = omnigen("config", "--port", "/dev/omnigen-no-such-port", word)
    assert_one_error_line(proc, "not KEY=VALUE", "with no KEY=VALUE lists the settings")
    assert "no such port" not in proc.stderr


def test_a_setting_given_twice_is_refused():
    proc = omnigen("config", "--port", "/dev/omnigen-no-such-port", "ir.clear_ms=100", "ir.clear_ms=200")
    assert_one_error_line(proc, "ir.clear_ms", "given twice")


# ---- --save-robot: the robot file as a person wrote it ---------------------------------------------------
def _values(**changes):
    values = {s.id: s.default for s in SPECS if s.available}
    for key, fw in changes.items():
        values[ID[key.replace("__", ".")]] = fw
    return values


def _diff(old, new):
    """(lines removed, lines added) from old to new, in order."""
    diff = list(difflib.unified_diff(old, new, lineterm="", n=0))[2:]
    return ([d[1:] for d in diff if d.startswith("-")], [d[1:] for d in diff if d.startswith("+")])


def test_save_changes_only_the_lines_of_changed_values_and_keeps_comments():
    text = ROBOT_FILE.read_text()
    values = _values(modules__FL__trim_us=1792, motor__left_gain=15401, ir__on_clear=0, drive__max_speed_mm_s=100,
                     modules__RR__motor_reversed=1)
    out, written = robot_edit.save_settings(text, "z.toml", values)
    assert written == {"modules.FL.trim_us": 3.5, "modules.RR.motor_reversed": True, "motor.left_gain": 0.940002,
                       "drive.max_speed_mm_s": 100.0, "ir.on_clear": "abort"}
    old, new = text.splitlines(), out.splitlines()
    removed, added = _diff(old, new)
    assert removed == ["trim_us = 0.0", "max_speed_mm_s = 120.0          # chassis speed at A (paper: 12 cm/s)",
                       'on_clear = "resume"             # or "abort"']
    # the comments stay in their column; keys the file lacked join their tables
    assert added == ["trim_us = 3.5", "motor_reversed = true", "left_gain = 0.940002",
                     "max_speed_mm_s = 100.0          # chassis speed at A (paper: 12 cm/s)",
                     'on_clear = "abort"              # or "abort"']
    assert new.index("motor_reversed = true") < new.index("[motor]")
    assert new[new.index("[modules.FL]") + 1] == "trim_us = 3.5"
    saved = settings.specs(parse(out, "z.toml"))
    assert {s.id: s.default for s in saved if s.available} == values
    # nothing to change: the text as it was
    assert robot_edit.save_settings(text, "z.toml", _values()) == (text, {})


def test_save_into_a_file_that_lacks_the_tables_creates_them():
    text = (REPO / "tests" / "robots" / "other.toml").read_text()
    other = parse(text, "other.toml")
    values = {s.id: s.default for s in settings.specs(other) if s.available}
    values[ID["modules.RL.trim_us"]] = -256
    values[ID["ir.clear_ms"]] = other.ir.clear_ms + 20
    out, written = robot_edit.save_settings(text, "other.toml", values)
    assert set(written) == {"modules.RL.trim_us", "ir.clear_ms"}
    assert {s.id: s.default for s in settings.specs(parse(out, "other.toml")) if s.available} == values
    minimal = 'name = "m"\n[geometry]\npivot_distance_mm = 92.0\npivot_angle_deg = 49.0\nlink_mm = 75.0\n' \
              'link_wheel_angle_deg = 53.0\n[servo]\nmax_deg = 36.0\n'
    m = parse(minimal, "m.toml")
    values = {s.id: s.default for s in settings.specs(m) if s.available}
    values[ID["modules.RR.trim_us"]] = 512
    values[ID["ir.active_low"]] = 0
    out, _ = robot_edit.save_settings(minimal, "m.toml", values)
    assert out.startswith(minimal)
    assert out[len(minimal):] == "\n[modules.RR]\ntrim_us = 1.0\n\n[ir]\nactive_low = false\n"
    assert "battery" not in out           # [battery] keys only where the file has [battery]


# ---- on the simulated robot -----------------------------------------------------------------------------
@pytest.mark.simavr
def test_set_persists_across_a_reset_and_lists_beside_the_file(robot):
    proc = omnigen("config", "--port", robot.port, "modules.FL.trim_us=+3.5", "ir.on_clear=abort",
                   "motor.right_gain=1.02", "drive.drive_timeout_ms=500")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines() == [
        "modules.FL.trim_us      0 -> 3.5 µs",
        "ir.on_clear             resume -> abort",
        "motor.right_gain        1 -> 1.02002",
        "drive.drive_timeout_ms  1000 -> 500 ms",
        "stored in the robot's EEPROM (stg=ee)"]
    values, st = robot.values()
    assert st["stg"] == "ee"
    assert values["modules.FL.trim_us"] == 1792 and values["ir.on_clear"] == 0
    assert values["motor.right_gain"] == round(1.02 * 2**14) and values["drive.drive_timeout_ms"] == 500
    robot.restart()                                   # a reset: the stored copy is in force
    values, st = robot.values()
    assert st["stg"] == "ee" and st["t"] < 200
    assert values["modules.FL.trim_us"] == 1792 and values["drive.drive_timeout_ms"] == 500
    proc = omnigen("config", "--port", robot.port)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert "stored in its EEPROM (stg=ee)" in lines[0]
    row = next(line for line in lines if "modules.FL.trim_us" in line)
    assert row.split() == ["*", "modules.FL.trim_us", "3.5", "µs", "0", "µs", "-50", "..", "50", "µs"]
    row = next(line for line in lines if "modules.FR.trim_us" in line)
    assert row.split()[0] == "modules.FR.trim_us"
    assert not any(line.split()[0].startswith("battery.") for line in lines[2:] if line.strip())
    data = json.loads(omnigen("config", "--port", robot.port, "--json").stdout)
    rows = {r["key"]: r for r in data["settings"]}
    assert data["stg"] == "ee" and len(rows) == sum(s.available for s in SPECS)
    assert rows["modules.FL.trim_us"]["robot"] == 3.5 and rows["modules.FL.trim_us"]["file"] == 0.0
    assert rows["ir.on_clear"]["robot"] == "abort" and rows["modules.FL.trim_us"]["robot_fw"] == 1792


@pytest.mark.simavr
def test_one_bad_value_changes_nothing_on_the_robot(robot):
    before, st0 = robot.values()
    proc = omnigen("config", "--port", robot.port, "modules.FR.trim_us=2", "modules.FL.trim_us=99")
    assert_one_error_line(proc, "modules.FL.trim_us", "-50 .. 50 µs")
    after, st = robot.values()
    assert after == before and st["stg"] == "def" and st["ref"] == st0["ref"]


@pytest.mark.simavr
def test_reset_and_save_robot(robot, tmp_path):
    assert omnigen("config", "--port", robot.port, "modules.RL.trim_us=-2.5", "ir.clear_ms=300").returncode == 0
    saved = tmp_path / "robot.toml"
    shutil.copy(ROBOT_FILE, saved)
    proc = omnigen("config", "--port", robot.port, "--robot", saved, "--save-robot", saved)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"saved into {saved}: modules.RL.trim_us = -2.5, ir.clear_ms = 300"
    new = load(saved)
    assert new.modules["RL"].trim_us == -2.5 and new.ir.clear_ms == 300
    removed, added = _diff(ROBOT_FILE.read_text().splitlines(), saved.read_text().splitlines())
    assert len(removed) == 2 and added == [
        "trim_us = -2.5", "clear_ms = 300                  # a sensor must read clear this long before the run goes on"]
    # the saved file describes the same firmware: listed with it, nothing differs
    listing = omnigen("config", "--port", robot.port, "--robot", saved).stdout
    assert "*" not in listing and "-2.5 µs    -2.5 µs" in listing
    # --reset: the built-in defaults again, stored
    proc = omnigen("config", "--port", robot.port, "--reset")
    assert proc.returncode == 0, proc.stderr
    values, st = robot.values()
    assert st["stg"] == "ee" and values == {s.setting.key: s.default for s in SPECS if s.available}


@pytest.mark.simavr
def test_another_robots_file_is_refused(robot, tmp_path):
    proc = omnigen("config", "--port", robot.port, "--robot", REPO / "tests" / "robots" / "other.toml",
                   "ir.clear_ms=100")
    assert_one_error_line(proc, "--robot", "other.toml", "omnigen flash")
    values, _ = robot.values()
    assert values["ir.clear_ms"] == 500
    other = tmp_path / "other.toml"
    shutil.copy(REPO / "tests" / "robots" / "other.toml", other)
    proc = omnigen("config", "--port", robot.port, "--save-robot", other)
    assert_one_error_line(proc, "--save-robot", "plan id")
    assert other.read_text() == (REPO / "tests" / "robots" / "other.toml").read_text()


@pytest.mark.simavr
def test_link_settings_calls(robot):
    with link.Link(robot.port) as ln:
        spec = SPECS[ID["modules.RR.trim_us"]]
        assert ln.get_setting(spec) == 0
        ln.set_setting(spec, -512)
        assert ln.status()["stg"] == "wr"
        assert ln.wait_settings_stored()["stg"] == "ee"
        assert ln.settings(SPECS)[spec.id] == -512
        assert ln.get_setting(SPECS[ID["battery.nominal_v"]]) is None     # error 26: not in this firmware
        with pytest.raises(link.LinkError, match="modules.RR.trim_us: the robot refuses 25601"):
            ln.set_setting(spec, 25601)
        ln.reset_settings()
        assert ln.wait_settings_stored()["stg"] == "ee" and ln.get_setting(spec) == 0


# ---- backups: --dump, --load, --diff -------------------------------------------------------------------------
@pytest.mark.simavr
def test_dump_then_load_round_trips_through_the_eeprom(robot, tmp_path):
    tuned = ["modules.FL.trim_us=+3.5", "modules.RR.reversed=true", "motor.left_gain=0.94", "ir.on_clear=abort",
             "drive.max_speed_mm_s=90", "ir.clear_ms=250"]
    assert omnigen("config", "--port", robot.port, *tuned).returncode == 0
    backup = tmp_path / "backup.toml"
    proc = omnigen("config", "--port", robot.port, "--dump", backup)
    assert proc.returncode == 0, proc.stderr
    assert f"into {backup} (settings format {settings.SETTINGS_FORMAT}" in proc.stdout
    text = backup.read_text()
    assert f"settings_format = {settings.SETTINGS_FORMAT}" in text and 'robot = "zheng2013"' in text
    assert '"modules.FL.trim_us" = 3.5' in text and '"ir.on_clear" = "abort"' in text    # by name, not id
    tuned_values, _ = robot.values()
    # the robot's EEPROM back to the defaults: the diff against the backup lists what it lost
    assert omnigen("config", "--port", robot.port, "--reset").returncode == 0
    proc = omnigen("config", "--port", robot.port, "--diff", backup)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[-1] == "6 settings differ"
    assert any(line.split()[:3] == ["modules.FL.trim_us", "0", "µs"] for line in proc.stdout.splitlines())
    # --load: stored, and in force after a reset (read from the EEPROM, not from memory)
    proc = omnigen("config", "--port", robot.port, "--load", backup)
    assert proc.returncode == 0, proc.stderr
    assert "stored in the robot's EEPROM (stg=ee)" in proc.stdout
    robot.restart()
    values, st = robot.values()
    assert st["stg"] == "ee" and values == tuned_values
    proc = omnigen("config", "--port", robot.port, "--diff", backup)
    assert proc.stdout.strip() == f"the robot's settings equal the backup {backup}'s"
    # --diff alone: against the robot file
    proc = omnigen("config", "--port", robot.port, "--diff")
    lines = proc.stdout.splitlines()
    assert lines[-1] == "6 settings differ" and lines[0].split()[-1].endswith("zheng2013.toml")
    doc = json.loads(omnigen("config", "--port", robot.port, "--diff", "--json").stdout)
    assert {r["key"] for r in doc["differences"]} == {t.split("=")[0] for t in tuned}


@pytest.mark.parametrize("text, fragments", [
    ("[omnigen_settings]\nsettings_format = 99\nrobot = \"zheng2013\"\n[settings]\n",
     ["settings format 99", "this omnigen's"]),
    ("[settings]\n\"ir.clear_ms\" = 1\n", ["not a settings backup"]),
    (f"[omnigen_settings]\nsettings_format = {settings.SETTINGS_FORMAT}\nrobot = \"zheng2013\"\n[settings]\n"
     "\"ir.clear_ms\" = 99999\n", ["ir.clear_ms", "outside what the firmware accepts"]),
    (f"[omnigen_settings]\nsettings_format = {settings.SETTINGS_FORMAT}\nrobot = \"zheng2013\"\n[settings]\n"
     "\"geometry.link_mm\" = 80\n", ["geometry.link_mm", "no such setting"]),
    (f"[omnigen_settings]\nsettings_format = {settings.SETTINGS_FORMAT}\nrobot = \"other\"\n[settings]\n",
     ["backup of robot 'other'"]),
])
def test_a_bad_backup_is_refused_before_the_port_opens(tmp_path, text, fragments):
    backup = tmp_path / "bad.toml"
    backup.write_text(text)
    proc = omnigen("config", "--port", "/dev/omnigen-no-such-port", "--load", backup)
    assert_one_error_line(proc, "--load", *fragments)
    assert "no such port" not in proc.stderr


def test_load_is_alone_and_dump_is_checked_before_the_port_opens(tmp_path):
    proc = omnigen("config", "--port", "/dev/omnigen-no-such-port", "--load", tmp_path / "x.toml", "ir.clear_ms=1")
    assert_one_error_line(proc, "--load", "not with KEY=VALUE")
    proc = omnigen("config", "--port", "/dev/omnigen-no-such-port", "--dump", tmp_path / "no" / "x.toml")
    assert_one_error_line(proc, "--dump", "does not exist")
    proc = omnigen("config", "--port", "/dev/omnigen-no-such-port", "--load", tmp_path / "missing.toml")
    assert_one_error_line(proc, "--load", "not found")


# ---- docs/bringup.md ---------------------------------------------------------------------------------------
def test_bringup_md_settings_table_is_generated(tmp_path):
    page = REPO / "docs" / "bringup.md"
    copy = tmp_path / "bringup.md"
    copy.write_text(page.read_text(encoding="utf-8"), encoding="utf-8")
    assert bringup_doc.write_docs(copy) is False, "docs/bringup.md is stale: run make docs-bringup"
    table = page.read_text(encoding="utf-8").split(bringup_doc.BEGIN)[1].split(bringup_doc.END)[0]
    assert all(f"`{s.setting.key}`" in table for s in SPECS)


def test_bringup_md_markers_missing_is_one_error_line(tmp_path):
    page = tmp_path / "bringup.md"
    page.write_text("# Bring-up\n" + bringup_doc.BEGIN + "\n", encoding="utf-8")
    proc = omnigen("regen", "bringup-docs", "--path", page)
    assert_one_error_line(proc, str(page), "markers")
    assert page.read_text(encoding="utf-8") == "# Bring-up\n" + bringup_doc.BEGIN + "\n"
