"""Flashing through a board's bootloader (the Arduino Mega 2560's, avrdude -c wiring) and by ISP,
with a stand-in avrdude on PATH that records its arguments or answers as a real one does when
no board is there: the part and programmer are named, fuses are never written through a
bootloader, and a board that does not answer is one error line saying what to check."""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
from conftest import run_omnigen, run_omnigen_process
from hypothesis import HealthCheck, example, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
MEGA = "robots/mega2560.toml"
PAPER = "robots/zheng2013.toml"
pytestmark = pytest.mark.avr

# What avrdude 7.1 prints with -c wiring on a port where nothing answers (recorded on a pty), with
# -c arduino, and for a port that is not there.
WIRING_SILENT = ("avrdude error: timeout\n" * 6 + "avrdude error: timeout communicating with programmer\n"
                 "avrdude error: unable to open programmer wiring on port /dev/ttyACM7\n\navrdude done.  Thank you.\n")
ARDUINO_SILENT = "".join(f"avrdude: stk500_getsync() attempt {i} of 10: not in sync: resp=0x00\n" for i in range(1, 11))
NO_DEVICE = ('avrdude OS error: cannot open port /dev/ttyACM7: No such file or directory\n'
             'avrdude: ser_open(): can\'t open device "/dev/ttyACM7": No such file or directory\n')


@pytest.fixture(autouse=True)
def _path(tmp_path, monkeypatch):
    """The stand-in avrdude first on PATH; no port or robot from the environment."""
    monkeypatch.setenv("PATH", f"{tmp_path}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.delenv("OMNIGEN_PORT", raising=False)
    monkeypatch.delenv("OMNIGEN_ROBOT", raising=False)


def _omnigen(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return run_omnigen(*args, cwd=ROOT)


def _avrdude(tmp_path: Path, stderr: str = "", rc: int = 0) -> Path:
    """An avrdude first on PATH: records its arguments, prints `stderr`, exits `rc`."""
    log = tmp_path / "avrdude.log"
    (tmp_path / "said.txt").write_text(stderr)
    exe = tmp_path / "avrdude"
    exe.write_text(f"#!/bin/sh\nprintf '%s\\n' \"$@\" > {log}\ncat {tmp_path / 'said.txt'} >&2\nexit {rc}\n")
    exe.chmod(0o755)
    return log


def _hex(tmp_path: Path, robot: str, name: str = "b") -> list[str]:
    """--robot, --hex and --out of a build directory `name` generated for `robot` (avrdude is a
    stand-in: the HEX's content does not matter)."""
    out = tmp_path / name
    out.mkdir()
    proc = run_omnigen("generate", "--robot", robot, "--out", str(out / "gen"), cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    (out / "omnigen.hex").write_text(":00000001FF\n")
    return ["--robot", robot, "--hex", str(out / "omnigen.hex"), "--out", str(out)]


def _one_error(proc) -> str:
    """Exit 2 and one `error:` line, the last (avrdude's own lines above it), no traceback."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and proc.stderr.rstrip().endswith(errors[0]), proc.stderr
    assert "Traceback" not in proc.stderr
    return errors[0]


def test_the_mega_is_flashed_through_its_bootloader_and_says_so(tmp_path):
    log = _avrdude(tmp_path)
    proc = _omnigen(tmp_path, "flash", *_hex(tmp_path, MEGA), "--port", "/dev/ttyACM7")
    assert proc.returncode == 0, proc.stderr
    argv = log.read_text().split()
    assert argv[:9] == ["-p", "m2560", "-c", "wiring", "-P", "/dev/ttyACM7", "-b", "115200", "-D"], argv
    assert argv[9] == "-U" and argv[10].startswith("flash:w:") and "-F" not in argv
    assert "robot mega2560 from robots/mega2560.toml" in proc.stdout
    assert ("with part ATmega2560 (avrdude -p m2560) through the bootloader (avrdude -c wiring) on /dev/ttyACM7"
            in proc.stdout)
    # the port from the environment, as the link commands take it
    os.environ["OMNIGEN_PORT"] = "/dev/ttyACM3"          # undone by the fixture's monkeypatch
    dry = _omnigen(tmp_path, "flash", *_hex(tmp_path, MEGA, "x"), "--dry-run")
    del os.environ["OMNIGEN_PORT"]
    assert dry.returncode == 0 and "avrdude -p m2560 -c wiring -P /dev/ttyACM3 -b 115200 -D -U flash:w:" in dry.stdout
    # ISP stays an option for the Mega (a board without its bootloader), with its own -b if given
    isp = _omnigen(tmp_path, "flash", *_hex(tmp_path, MEGA, "y"),
                   "--programmer", "usbasp", "--dry-run")
    assert isp.returncode == 0 and "avrdude -p m2560 -c usbasp -P usb -U flash:w:" in isp.stdout, isp.stdout
    assert "through ISP (avrdude -c usbasp -P usb)" in isp.stdout
    own = _omnigen(tmp_path, "flash", *_hex(tmp_path, MEGA, "z"),
                   "--port", "/dev/ttyACM7", "--avrdude-options=-b 57600", "--dry-run")
    assert own.returncode == 0 and "-c wiring -P /dev/ttyACM7 -D -b 57600 -U" in own.stdout, own.stdout


def test_the_atmega128_is_flashed_by_isp_as_before_and_says_so(tmp_path):
    log = _avrdude(tmp_path)
    proc = _omnigen(tmp_path, "flash", *_hex(tmp_path, PAPER))
    assert proc.returncode == 0, proc.stderr
    assert log.read_text().split()[:6] == ["-p", "m128", "-c", "usbasp", "-P", "usb"]
    assert "with part ATmega128 (avrdude -p m128) through ISP (avrdude -c usbasp -P usb)" in proc.stdout


def test_the_bootloader_needs_a_port_and_writes_no_fuses(tmp_path):
    log = _avrdude(tmp_path)
    no_port = _omnigen(tmp_path, "flash", "--robot", MEGA, "--out", str(tmp_path / "b"))
    assert "--port: needed to flash through the bootloader" in _one_error(no_port)
    assert "Arduino Mega 2560" in no_port.stderr and not (tmp_path / "b").exists()     # refused before a build
    fuses = _omnigen(tmp_path, "flash", "--robot", MEGA, "--fuses", "--port", "/dev/ttyACM7")
    line = _one_error(fuses)
    assert "--fuses: not through a bootloader (got --programmer wiring" in line and "cannot write its fuses" in line
    assert "--programmer usbasp" in line and not log.exists()
    reset = _omnigen(tmp_path, "flash", "--robot", MEGA, "--reset-settings", "--port", "/dev/ttyACM7")
    assert "--reset-settings: not through a bootloader" in _one_error(reset) and "omnigen config --reset" in reset.stderr
    # by ISP: the part's own fuses, written then verified
    isp = _omnigen(tmp_path, "flash", "--robot", MEGA, "--fuses", "--programmer", "usbasp", "--dry-run")
    assert isp.returncode == 0, isp.stderr
    assert "-p m2560 -c usbasp -P usb -U lfuse:w:0xFF:m -U hfuse:w:0xD0:m -U efuse:w:0xFC:m" in isp.stdout
    assert "-U efuse:v:0xFC:m" in isp.stdout
    # other values are judged by the ATmega2560's own fuse bits: the Mega's shipped hfuse (EESAVE
    # off) suits the clock, CKDIV8 does not and needs --force-fuses
    shipped = _omnigen(tmp_path, "flash", "--robot", MEGA, "--fuses", "--programmer", "usbasp", "--hfuse", "0xD8",
                       "--dry-run")
    assert shipped.returncode == 0 and "hfuse:w:0xD8:m" in shipped.stdout, shipped.stderr
    other = _omnigen(tmp_path, "flash", "--robot", MEGA, "--fuses", "--programmer", "usbasp", "--lfuse", "0x7F",
                     "--dry-run")
    line = _one_error(other)
    assert "lfuse 0x7F programs CKDIV8: the chip would run at 2 MHz" in line and "--force-fuses" in line
    forced = _omnigen(tmp_path, "flash", "--robot", MEGA, "--fuses", "--programmer", "usbasp", "--lfuse", "0x7F",
                      "--force-fuses", "--dry-run")
    assert forced.returncode == 0 and "lfuse:w:0x7F:m" in forced.stdout


@pytest.mark.parametrize("said,programmer,fragments", [
    (WIRING_SILENT, None, ["no board answered on --port /dev/ttyACM7 through its bootloader (-c wiring at 115200",
                           "Arduino Mega 2560", "press its reset button", "--programmer usbasp"]),
    (ARDUINO_SILENT, "arduino", ["no board answered on --port /dev/ttyACM7 through its bootloader (-c arduino"]),
    (NO_DEVICE, None, ["could not open --port /dev/ttyACM7 for -c wiring", "ls /dev/ttyACM*"]),
    ("avrdude error: something else went wrong\n", None, ["failed with the ATmega2560 through --programmer wiring"]),
])
def test_a_board_that_does_not_answer_is_one_line_saying_what_to_check(tmp_path, said, programmer, fragments):
    _avrdude(tmp_path, said, rc=1)
    extra = ["--programmer", programmer] if programmer else []
    proc = _omnigen(tmp_path, "flash", *_hex(tmp_path, MEGA), "--port", "/dev/ttyACM7", *extra)
    line = _one_error(proc)
    for f in fragments:
        assert f in line, (f, line)
    assert proc.stderr.startswith(said)                  # avrdude's own lines, passed through first


def test_the_real_avrdude_on_a_port_that_is_not_there_ends_in_one_line(tmp_path):
    """avrdude 7.1 itself (no stand-in): after `cannot open port` it goes on with -c wiring (the
    Mega's default) and never ends (-c arduino and stk500v2 end at once); flash stops it a few
    seconds after it said so."""
    proc = run_omnigen_process("flash", *_hex(tmp_path, MEGA), "--port", "/dev/omnigen-no-such-port",
                               cwd=ROOT, timeout=60)
    line = _one_error(proc)
    assert "could not open --port /dev/omnigen-no-such-port for -c wiring" in line, line


def test_an_isp_programmer_that_finds_no_chip_is_one_line(tmp_path):
    _avrdude(tmp_path, "avrdude: error: programm enable: target doesn't answer. 1\n"
                       "avrdude: initialization failed, rc=-1\n", rc=1)
    line = _one_error(_omnigen(tmp_path, "flash", *_hex(tmp_path, PAPER)))
    assert "no chip answered --programmer usbasp --port usb" in line and "ISP cable" in line


def test_make_flash_builds_the_mega_and_names_its_part_and_programmer(tmp_path):
    log = _avrdude(tmp_path)
    build = tmp_path / "build"
    proc = subprocess.run(["make", "--no-print-directory", "-s", "flash", f"BUILD={build}", f"ROBOT={MEGA}",
                           "PORT=/dev/ttyACM7", f"AVRDUDE={tmp_path / 'avrdude'}"],
                          cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "through the bootloader (avrdude -c wiring) on /dev/ttyACM7" in proc.stdout
    assert "part ATmega2560 (avrdude -p m2560)" in proc.stdout
    argv = log.read_text().split()
    assert argv[:4] == ["-p", "m2560", "-c", "wiring"] and f"flash:w:{build}/omnigen.hex:i" in argv
    elf = subprocess.run(["avr-objdump", "-f", str(build / "omnigen.elf")], capture_output=True, text=True)
    assert "architecture: avr:6" in elf.stdout                      # built for the ATmega2560


# ---- whatever avrdude says when it fails: passed through, then one error line --------------------------
@pytest.fixture(scope="module")
def mega_hex(tmp_path_factory):
    return _hex(tmp_path_factory.mktemp("mega"), MEGA)


@hsettings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(said=st.lists(st.one_of(st.sampled_from([line + "\n" for line in (WIRING_SILENT + ARDUINO_SILENT + NO_DEVICE)
                                                                             .splitlines()]),
                               st.text(st.characters(blacklist_categories=("Cs",)), max_size=40)), max_size=6),
       rc=st.integers(1, 255), programmer=st.sampled_from([None, "arduino", "usbasp", "stk500v2"]))
@example(said=["avrdude: ser_open(): can't open device \"/dev/ttyACM7\": Device or resource busy\n"], rc=1,
         programmer=None)
def test_any_avrdude_failure_is_its_own_output_then_one_error_line(tmp_path, mega_hex, said, rc, programmer):
    text = "".join(said)
    _avrdude(tmp_path, text, rc=rc)
    extra = ["--programmer", programmer] if programmer else []
    proc = _omnigen(tmp_path, "flash", *mega_hex, "--port", "/dev/ttyACM7", *extra)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith(text.encode("utf-8", "replace").decode("utf-8"))
    last = proc.stderr[len(text):].strip()
    assert last.startswith("error: avrdude: ") and "\n" not in last, last
    assert f"-c {programmer or 'wiring'}" in last or f"--programmer {programmer or 'wiring'}" in last, last
