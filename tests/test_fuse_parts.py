"""Fuse bits per MCU part (omnigen.run.fuses over each part module's fuse_fields): the layout is
data, every fuse value of either part is decoded and judged against the robot's 16 MHz crystal,
and `omnigen flash --fuses`/`--read-fuses` over ISP check the ATmega2560's like the ATmega128's."""
from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import example, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st
from conftest import REPO, run_omnigen

from omnigen import mcu
from omnigen.run import fuses as F

M128, M2560 = mcu.part("atmega128"), mcu.part("atmega2560")
MEGA = "robots/mega2560.toml"
F_CPU_HZ = 16_000_000
FUSE_BYTES = st.integers(min_value=0, max_value=0xFF)


@pytest.mark.parametrize("part", mcu.parts(), ids=mcu.names())
def test_each_fuse_layout_covers_disjoint_bits_high_bit_first(part):
    assert set(part.fuse_fields) == set(part.fuses) == {"lfuse", "hfuse", "efuse"}
    names = [n for fields in part.fuse_fields.values() for n, _ in fields]
    assert len(names) == len(set(names))
    for fields in part.fuse_fields.values():
        masks = [m for _, m in fields]
        assert all(a > b and not a & b for a, b in zip(masks, masks[1:])), fields
        assert all(0 < m <= 0xFF for m in masks)


def test_the_atmega2560_layout_is_the_datasheets():
    want = {"lfuse": {"CKDIV8": 0x80, "CKOUT": 0x40, "SUT": 0x30, "CKSEL": 0x0F},
            "hfuse": {"OCDEN": 0x80, "JTAGEN": 0x40, "SPIEN": 0x20, "WDTON": 0x10, "EESAVE": 0x08,
                      "BOOTSZ": 0x06, "BOOTRST": 0x01},
            "efuse": {"BODLEVEL": 0x07}}
    assert {k: dict(v) for k, v in M2560.fuse_fields.items()} == want
    # the ATmega128's masks the checks were written with, now read from its layout
    assert (F.LFUSE_BODLEVEL, F.LFUSE_BODEN, F.HFUSE_SPIEN, F.HFUSE_CKOPT, F.HFUSE_EESAVE, F.HFUSE_JTAGEN,
            F.EFUSE_M103C) == (0x80, 0x40, 0x20, 0x10, 0x08, 0x40, 0x02)
    d = {"lfuse": 0xFF, "hfuse": 0xD0, "efuse": 0xFC}
    assert (F.value(M2560, d, "CKSEL"), F.value(M2560, d, "SUT"), F.value(M2560, d, "BODLEVEL")) == (15, 3, 4)
    assert F.boot_bytes(M2560, d) == 8192 and F.boot_bytes(M2560, {**d, "hfuse": 0xD6}) == 1024
    assert F.programmed(M2560, d, "EESAVE") and F.programmed(M2560, d, "BOOTRST")
    assert not F.programmed(M2560, d, "JTAGEN") and not F.programmed(M2560, d, "CKDIV8")


@pytest.mark.parametrize("part", mcu.parts(), ids=mcu.names())
def test_the_default_fuses_suit_the_clock_and_are_described(part):
    assert F.problems(F_CPU_HZ, part.fuses, part) == []
    lines = F.describe(part.fuses, part)
    assert [ln.split(" ")[0] for ln in lines] == ["lfuse", "hfuse", "efuse"]
    assert all("EESAVE on" in ln for ln in lines if ln.startswith("hfuse"))
    assert all("JTAG off" in ln for ln in lines if ln.startswith("hfuse"))


def _m2560_oracle(lfuse: int, hfuse: int, efuse: int) -> bool:
    """Whether the ATmega2560 runs at 16 MHz from a crystal, as the datasheet's clock tables say:
    an external clock, or a full-swing crystal (CKSEL 011x) or the low-power one for 8..16 MHz
    (111x), with a crystal's start-up (CKSEL0 1, SUT not 00); CKDIV8 off; SPIEN on; BODLEVEL
    100..111."""
    cksel, sut = lfuse & 0x0F, (lfuse >> 4) & 3
    clock = cksel == 0 or (cksel in (0b0111, 0b1111) and sut != 0)
    return clock and bool(lfuse & 0x80) and not hfuse & 0x20 and (efuse & 0x07) >= 0b100


@hsettings(max_examples=300, deadline=None)
@given(lfuse=FUSE_BYTES, hfuse=FUSE_BYTES, efuse=FUSE_BYTES)
@example(lfuse=0xFF, hfuse=0xD8, efuse=0xFD).via("the Mega as it ships: EESAVE off, 2.7 V")
@example(lfuse=0x62, hfuse=0x99, efuse=0xFF).via("a new chip: internal RC, CKDIV8, JTAG on")
@example(lfuse=0xF7, hfuse=0xD0, efuse=0xFC).via("the full-swing oscillator")
@example(lfuse=0xEF, hfuse=0xD0, efuse=0xFC).via("low power, but a resonator's start-up")
@example(lfuse=0xFD, hfuse=0xD0, efuse=0xFC).via("low power for 3..8 MHz")
@example(lfuse=0xC0, hfuse=0xD0, efuse=0xF8).via("an external clock, a reserved brown-out level")
def test_every_atmega2560_fuse_value_is_judged_as_the_datasheet_says(lfuse, hfuse, efuse):
    fuses = {"lfuse": lfuse, "hfuse": hfuse, "efuse": efuse}
    probs = F.problems(F_CPU_HZ, fuses, M2560)
    assert (probs == []) == _m2560_oracle(lfuse, hfuse, efuse), (fuses, probs)
    for p in probs:
        assert "\n" not in p and p.split(" ")[0] in fuses and "0x" in p
    lines = F.describe(fuses, M2560)
    assert len(lines) == 3 and all("\n" not in ln for ln in lines)
    assert lines[0].startswith(f"lfuse 0x{lfuse:02X}: ") and lines[2].startswith(f"efuse 0x{efuse:02X}: ")


def test_every_atmega2560_low_fuse_alone():
    """All 256 low fuses beside the default high and extended fuses, against the oracle."""
    for lfuse in range(256):
        probs = F.problems(F_CPU_HZ, {**M2560.fuses, "lfuse": lfuse}, M2560)
        assert (probs == []) == _m2560_oracle(lfuse, 0xD0, 0xFC), hex(lfuse)


@hsettings(max_examples=100, deadline=None)
@given(lfuse=FUSE_BYTES, hfuse=FUSE_BYTES, efuse=FUSE_BYTES)
def test_the_atmega128_checks_are_the_same_with_or_without_its_part(lfuse, hfuse, efuse):
    fuses = {"lfuse": lfuse, "hfuse": hfuse, "efuse": efuse}
    assert F.problems(F_CPU_HZ, fuses) == F.problems(F_CPU_HZ, fuses, M128)
    assert F.describe(fuses) == F.describe(fuses, M128)
    # the parts' layouts differ: a byte good on one need not be on the other
    assert F.problems(F_CPU_HZ, M2560.fuses, M128) != []


# ---- the command line: the Mega's fuses over ISP ----------------------------------------------------
def test_read_fuses_on_the_mega_says_what_they_set(tmp_path: Path):
    exe = tmp_path / "avrdude"
    exe.write_text("#!/bin/sh\nprintf '0x7f\\n0xd8\\n0xfd\\n'\n")          # CKDIV8 programmed
    exe.chmod(0o755)
    proc = run_omnigen("flash", "--robot", MEGA, "--read-fuses", "--programmer", "usbasp", "--avrdude", exe,
                       cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert "lfuse 0x7F: a crystal, low power: 8 .. 16 MHz" in proc.stdout and "divided by 8" in proc.stdout
    assert "EESAVE off" in proc.stdout and "brown-out detection at 2.7 V" in proc.stdout
    assert "warning: lfuse 0x7F programs CKDIV8" in proc.stderr and "they suit" not in proc.stdout
    exe.write_text("#!/bin/sh\nprintf '0xff\\n0xd0\\n0xfc\\n'\n")
    proc = run_omnigen("flash", "--robot", MEGA, "--read-fuses", "--programmer", "usbasp", "--avrdude", exe,
                       cwd=REPO)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    assert "reset into the boot section" in proc.stdout and "they suit mcu.f_cpu_hz 16000000" in proc.stdout


def test_fuses_for_another_clock_on_the_mega_are_one_error_line(tmp_path: Path):
    log = tmp_path / "avrdude.log"
    exe = tmp_path / "avrdude"
    exe.write_text(f"#!/bin/sh\nprintf '%s\\n' \"$@\" > {log}\n")
    exe.chmod(0o755)
    proc = run_omnigen("flash", "--robot", MEGA, "--fuses", "--programmer", "usbasp", "--lfuse", "0xE2",
                       "--avrdude", exe, cwd=REPO)
    assert proc.returncode == 2 and not log.exists()
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --fuses: lfuse 0xE2 selects the calibrated internal RC")
    assert "--force-fuses" in lines[0] and "Traceback" not in proc.stderr
    ok = run_omnigen("flash", "--robot", MEGA, "--fuses", "--programmer", "usbasp", "--avrdude", exe, cwd=REPO)
    assert ok.returncode == 0, ok.stderr
    assert "efuse:w:0xFC:m" in log.read_text() and "hfuse:v:0xD0:m" in log.read_text()


# ---- fuses that take pins: JTAG on PF4..PF7, the clock out on the ATmega2560's PE7 ----------------------
USED_PINS = st.dictionaries(st.sampled_from(["PF3", "PF4", "PF5", "PF6", "PF7", "PE6", "PE7", "PA0"]),
                            st.just("a signal"), max_size=4)


@hsettings(max_examples=300, deadline=None)
@given(part=st.sampled_from(["atmega128", "atmega2560"]), lfuse=st.integers(0, 255), hfuse=st.integers(0, 255),
       used=USED_PINS)
@example(part="atmega128", lfuse=0x3F, hfuse=0x99, used={"PF5": "battery divider"})   # a factory-fresh chip
@example(part="atmega2560", lfuse=0xBF, hfuse=0xD0, used={"PE7": "IR FL"})
def test_a_fuse_that_takes_a_used_pin_is_a_problem(part, lfuse, hfuse, used):
    p = mcu.part(part)
    fuses = {**p.fuses, "lfuse": lfuse, "hfuse": hfuse}
    jtag = not hfuse & 0x40 and any(pin in used for pin in ("PF4", "PF5", "PF6", "PF7"))
    ckout = part == "atmega2560" and not lfuse & 0x40 and "PE7" in used
    found = F.pin_problems(fuses, p, used)
    assert len(found) == jtag + ckout, found
    for line in found:
        assert "\n" not in line and "unprogram it, e.g." in line and "another pin" in line
    # the fix it names takes the pins back
    fixed = {**fuses, "hfuse": hfuse | 0x40, "lfuse": lfuse | (0x40 if part == "atmega2560" else 0)}
    assert F.pin_problems(fixed, p, used) == []


def test_the_shipped_fuses_leave_every_pin_to_the_firmware():
    every = {f"P{port}{bit}": "a signal" for port in "ABCDEFG" for bit in range(8)}
    for name in ["atmega128", "atmega2560"]:
        assert F.pin_problems(mcu.part(name).fuses, mcu.part(name), every) == []


def test_jtag_fuses_with_a_pin_on_pf4_to_pf7_are_refused(tmp_path: Path):
    robot = tmp_path / "r.toml"
    robot.write_text((REPO / "robots" / "zheng2013.toml").read_text() + '\n[battery]\npin = "PF5"\n')
    log = tmp_path / "avrdude.log"
    exe = tmp_path / "avrdude"
    exe.write_text(f"#!/bin/sh\nprintf '%s\\n' \"$@\" > {log}\nprintf '0x3f\\n0x81\\n0xff\\n'\n")
    exe.chmod(0o755)
    base = ("flash", "--robot", robot, "--programmer", "usbasp", "--avrdude", exe)
    proc = run_omnigen(*base, "--fuses", "--hfuse", "0x81", cwd=REPO)
    assert proc.returncode == 2 and not log.exists()
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --fuses: hfuse 0x81 programs JTAGEN"), lines
    assert "battery divider on PF5" in lines[0] and "hfuse 0xC1" in lines[0] and "--force-fuses" in lines[0]
    forced = run_omnigen(*base, "--fuses", "--hfuse", "0x81", "--force-fuses", cwd=REPO)
    assert forced.returncode == 0 and "warning: --force-fuses: hfuse 0x81 programs JTAGEN" in forced.stderr
    assert "hfuse:w:0x81:m" in log.read_text()
    read = run_omnigen(*base, "--read-fuses", cwd=REPO)
    assert read.returncode == 0 and "warning: hfuse 0x81 programs JTAGEN" in read.stderr
    assert "they suit" not in read.stdout
    # the shipped fuses, and the same JTAG fuse on a robot that leaves PF4..PF7 alone, are written
    assert run_omnigen(*base, "--fuses", cwd=REPO).returncode == 0
    paper = run_omnigen("flash", "--robot", REPO / "robots" / "zheng2013.toml", "--programmer", "usbasp",
                        "--avrdude", exe, "--fuses", "--hfuse", "0x81", cwd=REPO)
    assert paper.returncode == 0, paper.stderr
