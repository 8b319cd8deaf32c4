"""Builds keyed on their inputs, and flashing (`make flash`, `omnigen flash`) with a stand-in
avrdude that records its arguments: the right robot is built and flashed, named, and avrdude
always gets -p m128 and never -F."""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
from conftest import run_omnigen

ROOT = Path(__file__).resolve().parents[1]
OTHER = "tests/robots/other.toml"
DEFAULT = "robots/zheng2013.toml"
pytestmark = pytest.mark.avr


def _make(build: Path, *targets: str, **var: str) -> subprocess.CompletedProcess:
    args = ["make", "--no-print-directory", "-s", *targets, f"BUILD={build}", *(f"{k}={v}" for k, v in var.items())]
    return subprocess.run(args, cwd=ROOT, capture_output=True, text=True)


def _omnigen(*args: str) -> subprocess.CompletedProcess:
    return run_omnigen(*args, cwd=ROOT)


@pytest.fixture
def fake_avrdude(tmp_path):
    log = tmp_path / "avrdude.log"
    exe = tmp_path / "avrdude"
    exe.write_text(f"#!/bin/sh\nprintf '%s\\n' \"$@\" > {log}\n")
    exe.chmod(0o755)
    return exe, log


def test_make_rebuilds_for_the_robot_asked_for_and_flashes_it(tmp_path, fake_avrdude):
    build = tmp_path / "build"
    exe, log = fake_avrdude
    first = _make(build, "firmware", ROBOT=OTHER)
    assert first.returncode == 0, first.stderr
    record = json.loads((build / "gen/inputs.json").read_text())
    assert record["robot"] == OTHER
    elf_time = (build / "omnigen.elf").stat().st_mtime_ns
    # the default robot now: regenerated and rebuilt, though nothing but ROBOT changed
    second = _make(build, "firmware")
    assert second.returncode == 0, second.stderr
    record = json.loads((build / "gen/inputs.json").read_text())
    assert record["robot"] == DEFAULT
    assert (build / "omnigen.elf").stat().st_mtime_ns > elf_time
    config = (build / "gen/config.h").read_text()
    from omnigen.model.robot import load
    assert load(ROOT / DEFAULT).sha256[:16] in config
    # once more: nothing to do, nothing rebuilt
    elf_time = (build / "omnigen.elf").stat().st_mtime_ns
    third = _make(build, "firmware")
    assert third.returncode == 0 and (build / "omnigen.elf").stat().st_mtime_ns == elf_time
    assert "up to date" in third.stdout
    # make flash names the robot and gives avrdude the part, the HEX and no -F
    fl = _make(build, "flash", AVRDUDE=str(exe), PROGRAMMER="avrisp2", PORT="/dev/ttyUSB9")
    assert fl.returncode == 0, fl.stderr
    assert f"robot zheng2013 from {DEFAULT}" in fl.stdout
    argv = log.read_text().split()
    assert argv[:6] == ["-p", "m128", "-c", "avrisp2", "-P", "/dev/ttyUSB9"]
    assert f"flash:w:{build}/omnigen.hex:i" in argv and "-F" not in argv


def test_flash_refuses_a_hex_built_for_another_robot(tmp_path):
    gen = tmp_path / "build/gen"
    gen.parent.mkdir()
    assert _omnigen("generate", "--robot", OTHER, "--out", str(gen)).returncode == 0
    hex_path = tmp_path / "build/omnigen.hex"
    hex_path.write_text(":00000001FF\n")
    proc = _omnigen("flash", "--hex", str(hex_path), "--out", str(tmp_path / "build"), "--dry-run")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert f"built for {OTHER}, not {DEFAULT}" in proc.stderr
    ok = _omnigen("flash", "--robot", OTHER, "--hex", str(hex_path), "--out", str(tmp_path / "build"), "--dry-run")
    assert ok.returncode == 0, ok.stderr
    assert "avrdude -p m128 -c usbasp -P usb -U flash:w:" in ok.stdout


def test_flash_options_are_checked(tmp_path):
    f = _omnigen("flash", "--avrdude-options=-F -B10", "--fuses", "--dry-run")
    assert f.returncode == 2 and "-F is refused" in f.stderr
    bad = _omnigen("flash", "--fuses", "--hfuse", "0x1C9", "--dry-run")
    assert bad.returncode == 2 and "--hfuse: not a fuse byte" in bad.stderr
    fuses = _omnigen("flash", "--fuses", "--hfuse", "0xC9", "--dry-run")
    assert fuses.returncode == 0, fuses.stderr
    assert "-U lfuse:w:0x3F:m -U hfuse:w:0xC9:m -U efuse:w:0xFF:m" in fuses.stdout
    missing = _omnigen("flash", "--fuses", "--avrdude", str(tmp_path / "none"))
    assert missing.returncode == 2 and "not found" in missing.stderr


def test_omnigen_flash_builds_from_the_package(tmp_path, fake_avrdude):
    exe, log = fake_avrdude
    proc = _omnigen("flash", "--robot", OTHER, "--circle-mm", "600", "--out", str(tmp_path / "b"),
                    "--avrdude", str(exe))
    assert proc.returncode == 0, proc.stderr
    record = json.loads((tmp_path / "b/gen/inputs.json").read_text())
    assert record["robot"] == OTHER and record["path_options"]["circle_mm"] == 600.0
    assert f"flash:w:{tmp_path}/b/omnigen.hex:i" in log.read_text().split()
    assert os.path.getsize(tmp_path / "b/omnigen.hex") > 1000


# ---- fuses: one set of names, checked against the clock, verified -----------------------------------------
def test_every_low_fuse_is_judged_against_the_crystal():
    """All 256 low fuses with the default high fuse: a 16 MHz crystal wants CKSEL 1010..1111 with
    a crystal's start-up (CKSEL0 1, SUT not 00), or an external clock (CKSEL 0000); nothing else.
    And without CKOPT no crystal passes at 16 MHz, while 8 MHz passes with CKSEL 111x."""
    from omnigen.run import fuses
    for lfuse in range(256):
        cksel, sut = lfuse & 0x0F, (lfuse >> 4) & 3
        ok = cksel == 0 or (cksel >= 0b1010 and cksel & 1 and sut != 0)
        assert (not fuses.problems(16_000_000, {"lfuse": lfuse, "hfuse": 0xC1, "efuse": 0xFF})) == ok, hex(lfuse)
        no_ckopt = {"lfuse": lfuse, "hfuse": 0xD1, "efuse": 0xFF}
        assert (not fuses.problems(16_000_000, no_ckopt)) == (cksel == 0), hex(lfuse)
        assert (not fuses.problems(8_000_000, no_ckopt)) == (cksel == 0 or (cksel >> 1 == 0b111 and ok)), hex(lfuse)
    assert fuses.problems(16_000_000, {"lfuse": 0x3F, "hfuse": 0xE1, "efuse": 0xFF})       # SPIEN off
    assert fuses.problems(16_000_000, {"lfuse": 0x3F, "hfuse": 0xC1, "efuse": 0xFD})       # M103C on


def test_a_low_fuse_for_another_clock_is_refused(tmp_path, fake_avrdude):
    exe, log = fake_avrdude
    rc = _omnigen("flash", "--fuses", "--lfuse", "0xE1", "--avrdude", str(exe))
    assert rc.returncode == 2 and rc.stderr.count("\n") == 1, rc.stderr
    assert "lfuse 0xE1 selects the internal RC oscillator at 1 MHz" in rc.stderr and "--force-fuses" in rc.stderr
    assert not log.exists()                                                   # nothing written
    ck = _omnigen("flash", "--fuses", "--hfuse", "0xD9", "--avrdude", str(exe))
    assert ck.returncode == 2 and "CKOPT unprogrammed" in ck.stderr and "hfuse 0xC9" in ck.stderr
    forced = _omnigen("flash", "--fuses", "--lfuse", "0xE1", "--force-fuses", "--avrdude", str(exe))
    assert forced.returncode == 0 and forced.stderr.startswith("warning: --force-fuses: lfuse 0xE1")
    argv = log.read_text().split()
    assert "lfuse:w:0xE1:m" in argv and "lfuse:v:0xE1:m" in argv                 # written, then verified


def test_make_fuses_takes_the_same_names_and_refuses_the_old_ones(tmp_path, fake_avrdude):
    exe, log = fake_avrdude
    ok = _make(tmp_path / "build", "fuses", AVRDUDE=str(exe), HFUSE="0xC9")
    assert ok.returncode == 0, ok.stderr
    argv = log.read_text().split()
    for op in ("lfuse:w:0x3F:m", "hfuse:w:0xC9:m", "efuse:w:0xFF:m", "hfuse:v:0xC9:m"):
        assert op in argv, (op, argv)
    log.unlink()
    old = _make(tmp_path / "build", "fuses", AVRDUDE=str(exe), FUSE_HFUSE="0xC9")
    assert old.returncode != 0 and "error: FUSE_HFUSE: not a fuse variable" in old.stderr
    assert "HFUSE=0xC9" in old.stderr and not log.exists()
    bad = _make(tmp_path / "build", "fuses", AVRDUDE=str(exe), LFUSE="0xE1")
    assert bad.returncode != 0 and "lfuse 0xE1" in bad.stderr and not log.exists()


def test_read_fuses_says_what_they_set(tmp_path):
    exe = tmp_path / "avrdude"
    exe.write_text("#!/bin/sh\nprintf '0x3f\\n0xd9\\n0xff\\n'\n")            # CKOPT unprogrammed
    exe.chmod(0o755)
    proc = _make(tmp_path / "build", "fuses-read", AVRDUDE=str(exe))
    assert proc.returncode == 0, proc.stderr
    assert "lfuse 0x3F: a crystal, low swing (CKOPT unprogrammed): 3 .. 8 MHz" in proc.stdout
    assert "EESAVE off" in proc.stdout and "M103C off" in proc.stdout
    assert "warning: hfuse 0xD9 leaves CKOPT unprogrammed" in proc.stderr
    exe.write_text("#!/bin/sh\nprintf '0x3f\\n0xc1\\n0xff\\n'\n")
    proc = _omnigen("flash", "--read-fuses", "--avrdude", str(exe))
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    assert "start-up 16K CK + 65 ms" in proc.stdout and "they suit mcu.f_cpu_hz 16000000" in proc.stdout


# ---- flashing over settings and a schedule the new firmware will not take --------------------------------
@pytest.mark.simavr
def test_flash_reads_the_robot_first_and_warns_of_settings_it_will_not_take(tmp_path, fake_avrdude):
    from test_link import harness_pty

    from omnigen.plan import paths, schedule
    from omnigen.run import sim
    from omnigen.model.robot import load
    exe, log = fake_avrdude
    paper = load(ROOT / DEFAULT)
    elf = sim.firmware_for(paper, schedule.schedule_for(paper, paths.line(150.0)), DEFAULT)
    robot = harness_pty(elf, tmp_path / "eeprom.bin")
    try:
        assert _omnigen("config", "--port", robot.port, "ir.clear_ms=300").returncode == 0       # stg=ee
        gen = tmp_path / "up"
        assert _omnigen("schedule", "--line-mm", "300", "--out", str(gen)).returncode == 0
        assert _omnigen("upload", "--port", robot.port, str(gen / "schedule.bin")).returncode == 0
        # the same robot file: the firmware flashed takes both, nothing to say
        hex_path = _generated_hex(tmp_path / "same", DEFAULT)
        same = _omnigen("flash", "--hex", str(hex_path), "--out", str(hex_path.parent), "--serial-port", robot.port,
                        "--avrdude", str(exe))
        assert same.returncode == 0 and same.stderr == "", same.stderr
        # faster drive limits: another plan id, so the stored settings and schedule are not taken
        faster = tmp_path / "faster.toml"
        faster.write_text((ROOT / DEFAULT).read_text().replace("max_speed_mm_s = 120.0", "max_speed_mm_s = 150.0"))
        hex_path = _generated_hex(tmp_path / "faster", faster)
        args = ["flash", "--robot", str(faster), "--hex", str(hex_path), "--out", str(hex_path.parent),
                "--serial-port", robot.port, "--avrdude", str(exe)]
        warned = _omnigen(*args)
        assert warned.returncode == 0, warned.stderr
        lines = warned.stderr.splitlines()
        assert len(lines) == 2 and all(line.startswith("warning: the robot's") for line in lines), lines
        assert "settings of format 1" in lines[0] and "built-in defaults" in lines[0] and "--reset-settings" in lines[0]
        assert "omnigen config --dump" in lines[0]
        assert "stored schedule" in lines[1] and "omnigen upload" in lines[1]
        assert "eeprom:" not in log.read_text()                               # kept: the EEPROM untouched
        reset = _omnigen(*args, "--reset-settings")
        assert reset.returncode == 0 and "erases them with the flash" in reset.stderr
        argv = log.read_text().split()
        op = next(a for a in argv if a.startswith("eeprom:w:"))
        assert op == f"eeprom:w:{hex_path.parent / 'erase_settings.hex'}:i"
        assert _hex_bytes(hex_path.parent / "erase_settings.hex") == {a: 0xFF for a in range(0x80)}
    finally:
        robot.close()
    both = _omnigen("flash", "--fuses", "--reset-settings", "--dry-run")
    assert both.returncode == 2 and "only when flashing the firmware" in both.stderr


def _generated_hex(out: Path, robot) -> Path:
    """A build directory whose gen/ was generated for `robot`, and a HEX beside it (avrdude is a
    stand-in: its content does not matter)."""
    out.mkdir()
    assert _omnigen("generate", "--robot", str(robot), "--out", str(out / "gen")).returncode == 0
    (out / "omnigen.hex").write_text(":00000001FF\n")
    return out / "omnigen.hex"


def _hex_bytes(path: Path) -> dict[int, int]:
    """The bytes of an Intel HEX file by address, each record's checksum checked."""
    out = {}
    for line in path.read_text().split():
        rec = bytes.fromhex(line[1:])
        assert sum(rec) & 0xFF == 0, line
        n, addr, kind = rec[0], rec[1] << 8 | rec[2], rec[3]
        if kind == 0:
            out.update({addr + i: b for i, b in enumerate(rec[4:4 + n])})
    return out
