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
    from omnigen.robot import load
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
