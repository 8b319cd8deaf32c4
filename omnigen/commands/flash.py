"""`omnigen flash`: program the robot's firmware into its MCU with avrdude, from an installed
package as from a clone (what `make flash` calls), naming the robot, the part and the programmer.

    omnigen flash [--robot FILE] [path options] [--out DIR] [--hex FILE.hex]
                  [--programmer P] [--port PORT] [--avrdude-options "..."] [--avrdude PATH]
                  [--fuses [--lfuse X --hfuse X --efuse X] [--force-fuses]] [--read-fuses] [--dry-run]

Without --hex it builds first, as `omnigen build` does (DIR, default build), regenerating only
when the robot file, the path options or the generator changed. With --hex (make's own build)
it checks that the generated directory beside it (DIR/gen) was generated from this robot file:
a stale build for another robot is refused. avrdude runs with the robot's part (`-p m128`,
`-p m2560`) and never `-F`, so a chip whose signature is not that part's stops it.

The programmer: an ISP programmer (`--programmer usbasp --port usb`, the ATmega128's default),
or a board's bootloader over its USB serial port (`-c wiring -b 115200 -D`, the Arduino Mega
2560's default: --port is its serial port, default OMNIGEN_PORT or port in omnigen.toml). A
bootloader cannot write fuses: --fuses through one is refused. When no board or chip answers,
avrdude's own lines are recognised and the error line says what to check.

--fuses writes the fuses instead, once they are checked against the robot's mcu.f_cpu_hz
(omnigen.run.fuses: the part's fuse bits; --force-fuses writes fuses that do not suit it), and
reads them back to verify; --read-fuses reads them and says what they set.
"""
from __future__ import annotations

import os
import re
import select
import shlex
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

from .. import mcu
from ..run import fuses as fuse_bits
from .. import target
from ..model.boards import board_for
from ..run import toolchain
from ..errors import UserError
from ..gen.generate import (
    generated_files,
    inputs_record,
    is_current,
    recorded_inputs,
    source_name_for,
    write_generated,
)
from .args import (add_path_args, add_robot_arg, check_out_dir, load_robot, options_for, path_options,
                   report_footprint, schedule_from_args)

AVRDUDE_FAILED = ("check that the programmer is plugged in and the ISP cable seated (ISP uses PE0/PE1: unplug "
                  "the serial link), that the robot is powered, the --programmer/--port values (`avrdude -c ?` "
                  "lists programmers); a chip still on its 1 MHz clock may need --avrdude-options=-B10")
# avrdude's programmers that are a bootloader on the chip itself, reached over its serial port
BOOTLOADERS = ("wiring", "arduino", "avr109", "butterfly")
BOOTLOADER_BAUD = 115200
# What avrdude prints when nothing answers on the port or the programmer's cable (7.x and older
# wordings), and when the port itself cannot be opened.
NO_ANSWER = ("not in sync", "timeout communicating with programmer", "programmer is not responding",
             "getsync", "error: timeout", "receivemessage(): timeout", "initialization failed",
             "target doesn't answer", "device signature = 0x000000", "device signature = 0xffffff")
NO_PORT = ("can't open device", "ser_open()", "cannot open port", "could not find usb device",
           "no such file or directory", "permission denied", "device or resource busy")
# How long avrdude may go on once it said it could not open the port: 7.1 with -c wiring never
# ends by itself then (it retries on the port it has not got), so it is stopped.
NO_PORT_EXIT_S = 3.0


def register(sub) -> None:
    p = sub.add_parser("flash", help="build (when stale) and program the firmware with avrdude")
    add_robot_arg(p)
    add_path_args(p)
    p.add_argument("--out", default="build", metavar="DIR",
                   help="build directory: DIR/gen, DIR/omnigen.hex (default: build)")
    p.add_argument("--hex", metavar="FILE.hex",
                   help="flash this HEX, built from DIR/gen for --robot (default: build it)")
    p.add_argument("--programmer", default=None, metavar="P",
                   help="avrdude -c: an ISP programmer, or wiring for the Arduino Mega's bootloader (default: "
                        "the robot's board's bootloader, wiring for mcu.part atmega2560; else usbasp)")
    p.add_argument("--port", default=None, metavar="PORT",
                   help="avrdude -P: the board's serial port through a bootloader (default: OMNIGEN_PORT, else "
                        "port in omnigen.toml), the ISP programmer's port else (default: usb)")
    p.add_argument("--avrdude-options", default="", metavar="'OPTS'",
                   help="more avrdude options, e.g. -B10 for a slow chip clock (default: none)")
    p.add_argument("--avrdude", default="avrdude", metavar="PATH", help="the avrdude to run (default: avrdude)")
    p.add_argument("--fuses", action="store_true",
                   help="write the fuses instead of the flash (default values: docs/firmware.md, Fuses)")
    for name, value in target.FUSES.items():
        p.add_argument(f"--{name}", type=lambda s, n=name: _fuse(n, s), default=None, metavar="0xNN",
                       help=f"with --fuses: the {name} value (default: the part's, 0x{value:02X} on the ATmega128)")
    p.add_argument("--force-fuses", action="store_true",
                   help="with --fuses: write fuses that do not suit mcu.f_cpu_hz (default: refuse them)")
    p.add_argument("--read-fuses", action="store_true",
                   help="read the fuses, say what they set and whether they suit the robot (default: no)")
    p.add_argument("--serial-port", default=None, metavar="PORT",
                   help="the robot's serial link, to read its firmware's version first and warn when the "
                        "EEPROM's settings or schedule would not suit the firmware flashed (default: OMNIGEN_PORT, "
                        "else port in omnigen.toml, else not read)")
    keep = p.add_mutually_exclusive_group()
    keep.add_argument("--keep-settings", action="store_true",
                      help="leave the settings in EEPROM as they are (the default; EESAVE keeps them)")
    keep.add_argument("--reset-settings", action="store_true",
                      help="erase the settings' EEPROM copies with the flash: the firmware starts from its "
                           "robot file's values (default: keep them)")
    p.add_argument("--dry-run", action="store_true", help="print the avrdude command, do not run it (default: run)")
    p.set_defaults(func=run)


def _fuse(name: str, text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        value = -1
    if not 0 <= value <= 0xFF:
        raise UserError(f"--{name}: not a fuse byte (got {text!r}; expected 0x00..0xFF)")
    return value


def programmer_for(args, robot) -> tuple[str, str, bool]:
    """(avrdude -c, -P, through a bootloader) for the robot's part: the options given, else the
    board's bootloader on its serial port where the part comes on a board that has one, else
    ISP through a usbasp."""
    board = board_for(mcu.part_of(robot).name)
    programmer = args.programmer or (board.bootloader if board else "usbasp")
    boot = programmer in BOOTLOADERS
    port = args.port
    if port is None and boot:
        from ..defaults import resolve
        port, _ = resolve("port", None)
        if port is None:
            what = board.title if board else "the board"
            raise UserError(f"--port: needed to flash through the bootloader (got none; expected the serial port "
                            f"of {what}, e.g. --port /dev/ttyACM0, OMNIGEN_PORT or port in omnigen.toml; or an ISP "
                            "programmer: --programmer usbasp)")
    return programmer, port or "usb", boot


def avrdude_command(args, robot, *operations: str) -> list[str]:
    extra = shlex.split(args.avrdude_options)
    part = mcu.part_of(robot)
    if any(opt == "-F" for opt in extra):
        raise UserError("--avrdude-options: -F is refused (got -F; expected options that keep avrdude's "
                        f"signature check: a chip that is not an {part.title} must stop it)")
    programmer, port, boot = programmer_for(args, robot)
    cmd = [args.avrdude, "-p", part.avrdude_part, "-c", programmer, "-P", port]
    if boot:
        # the bootloader's line rate, unless given; -D: it erases each page as it writes it
        cmd += ([] if "-b" in extra else ["-b", str(BOOTLOADER_BAUD)]) + ["-D"]
    cmd += extra
    for op in operations:
        cmd += ["-U", op]
    return cmd


def how_flashed(args, robot) -> str:
    """The part and programmer, for the line `flash` prints before avrdude runs."""
    part = mcu.part_of(robot)
    programmer, port, boot = programmer_for(args, robot)
    via = f"the bootloader (avrdude -c {programmer}) on {port}" if boot else f"ISP (avrdude -c {programmer} -P {port})"
    return f"part {part.title} (avrdude -p {part.avrdude_part}) through {via}"


def run_avrdude(args, robot, cmd: list[str], capture_stdout: bool = False) -> str:
    """avrdude, its messages passed through as they come; a failure is one error line that says
    whether nothing answered, the port did not open, or what else to check. Returns its stdout
    when captured."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE if capture_stdout else None, stderr=subprocess.PIPE)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(proc.stdout.read())) if capture_stdout else None
    if reader:
        reader.start()                      # both pipes drained: neither can fill and stall avrdude
    seen = bytearray()
    gave_up_at = None
    while True:
        if gave_up_at is not None and time.monotonic() - gave_up_at >= NO_PORT_EXIT_S:
            proc.kill()         # avrdude 7.1 -c wiring goes on after a port it could not open, for ever
            break
        ready, _, _ = select.select([proc.stderr], [], [], NO_PORT_EXIT_S / 10)
        if not ready:
            continue
        chunk = os.read(proc.stderr.fileno(), 4096)
        if not chunk:
            break
        seen += chunk
        sys.stderr.buffer.write(chunk)       # progress bars and avrdude's own lines, as they come
        sys.stderr.flush()
        if gave_up_at is None and any(s in seen.decode(errors="replace").lower() for s in NO_PORT):
            gave_up_at = time.monotonic()
    if reader:
        reader.join()
    out = b"".join(got).decode(errors="replace")
    if proc.wait() == 0:
        return out
    said = seen.decode(errors="replace").lower()
    part = mcu.part_of(robot)
    programmer, port, boot = programmer_for(args, robot)
    board = board_for(part.name)
    if any(s in said for s in NO_PORT):
        raise UserError(f"{cmd[0]}: could not open --port {port} for -c {programmer} (its own message is above): "
                        + ("check the port name (ls /dev/ttyACM* /dev/ttyUSB*), that the board is plugged in, and close "
                           "any monitor or terminal that has the port open" if boot else
                           "check that the programmer is plugged in, and --port (usb for a USB programmer)"))
    if any(s in said for s in NO_ANSWER):
        if boot:
            what = board.title if board else f"an {part.title} board"
            raise UserError(f"{cmd[0]}: no board answered on --port {port} through its bootloader (-c {programmer} at "
                            f"{BOOTLOADER_BAUD} baud; its own message is above): check that {what} is on that port "
                            "with its stock bootloader, that no other program has the port open, and the USB cable; "
                            "if its auto-reset does not work, press its reset button as avrdude starts; a board "
                            "without a bootloader needs ISP (--programmer usbasp)")
        raise UserError(f"{cmd[0]}: no chip answered --programmer {programmer} --port {port} (its own message is "
                        f"above): {AVRDUDE_FAILED}")
    raise UserError(f"{cmd[0]}: failed with the {part.title} through --programmer {programmer} --port {port} "
                    f"(its own message is above): {AVRDUDE_FAILED}")


def _hex_for(args, robot, source: str) -> Path:
    out = Path(args.out)
    if args.hex:
        hex_path = Path(args.hex)
        if not hex_path.is_file():
            raise UserError(f"--hex: not found (got {args.hex!r}; expected a HEX built by `make` or `omnigen build`)")
        record = recorded_inputs(out / "gen") or {}
        if record.get("robot_sha256") != robot.sha256:
            built = record.get("robot", "nothing recorded")
            raise UserError(f"--hex: {hex_path} was built for {built}, not {source} (got {out / 'gen'} "
                            f"generated from another robot file; expected `make ROBOT={source}` first)")
        return hex_path
    check_out_dir(args, "out")
    inputs = inputs_record(robot, source, path_options(args))
    if not is_current(out / "gen", inputs):
        sched = schedule_from_args(args, robot)
        with options_for(args, out_dir="out"):
            write_generated(generated_files(robot, source, sched), out / "gen", inputs)
    elf = toolchain.compile_firmware(out / "gen", out)
    report_footprint(elf, out / "fw", robot)
    return elf.with_suffix(".hex")


def _fuse_problems(robot, fuses: dict) -> list[str]:
    """Why the fuses do not suit the robot: its part's fuse bits, checked against its clock, and
    against the pins it uses (JTAG on PF4..PF7, the clock out on PE7: omnigen.run.fuses)."""
    from ..gen.wiring import rows
    used = {r["pin"]: r["signal"] for r in rows(robot)}
    part = mcu.part_of(robot)
    return fuse_bits.problems(robot.mcu.f_cpu_hz, fuses, part) + fuse_bits.pin_problems(fuses, part, used)


def _fuse_cmd(args, robot) -> tuple[list[str], str]:
    """Write the fuses, checked against the robot's clock, then verify them."""
    part = mcu.part_of(robot)
    programmer, _, boot = programmer_for(args, robot)
    if boot:
        raise UserError(f"--fuses: not through a bootloader (got --programmer {programmer}; expected an ISP "
                        "programmer, e.g. --programmer usbasp --port usb: a bootloader runs on the chip and cannot "
                        "write its fuses)")
    fuses = {name: getattr(args, name) if getattr(args, name) is not None else part.fuses[name]
             for name in target.FUSES}
    probs = _fuse_problems(robot, fuses)
    given = ", ".join(f"{n} 0x{v:02X}" for n, v in fuses.items())
    if probs and not args.force_fuses:
        raise UserError(f"--fuses: {'; '.join(probs)} (got {given} for {robot.path}, mcu.f_cpu_hz "
                        f"{robot.mcu.f_cpu_hz}; expected fuses for that clock and those pins, or --force-fuses to write "
                        "them anyway)")
    for p in probs:
        print(f"warning: --force-fuses: {p}", file=sys.stderr)
    ops = [f"{n}:w:0x{v:02X}:m" for n, v in fuses.items()] + [f"{n}:v:0x{v:02X}:m" for n, v in fuses.items()]
    return avrdude_command(args, robot, *ops), "fuses " + ", ".join(f"{n}=0x{v:02X}" for n, v in fuses.items()) + \
        " (then read back to verify)"


def _read_fuses(args, robot, cmd: list[str]) -> int:
    stdout = run_avrdude(args, robot, cmd, capture_stdout=True)
    values = [int(v, 16) for v in re.findall(r"0x([0-9a-fA-F]{1,2})\b", stdout)]
    if len(values) != len(target.FUSES):
        raise UserError(f"{cmd[0]}: no fuse values in its answer (got {stdout.strip()!r}; expected "
                        f"{len(target.FUSES)} values like 0x3F)")
    fuses = dict(zip(target.FUSES, values))
    print("\n".join(fuse_bits.describe(fuses, mcu.part_of(robot))))
    probs = _fuse_problems(robot, fuses)
    for p in probs:
        print(f"warning: {p} (mcu.f_cpu_hz {robot.mcu.f_cpu_hz} in {robot.path}; `make fuses` writes the "
              "right ones)", file=sys.stderr)
    if not probs:
        print(f"they suit mcu.f_cpu_hz {robot.mcu.f_cpu_hz} from a crystal")
    return 0


SETTINGS_HEX = "erase_settings.hex"


def _erase_settings_hex(path: Path) -> Path:
    """An Intel HEX of 0xFF over both settings copies (EEPROM 0x000..0x07F, omnigen.twin.store), and
    nothing else: the stored schedule and its pointers stay."""
    from ..twin import store
    end = max(store.SETTINGS_COPIES) + store.SETTINGS_BYTES
    if min(store.SETTINGS_COPIES) != 0:
        raise AssertionError("the settings copies are expected at the EEPROM's start")
    lines = []
    for addr in range(0, end, 16):
        data = [0xFF] * min(16, end - addr)
        rec = [len(data), addr >> 8, addr & 0xFF, 0, *data]
        lines.append(":" + "".join(f"{b:02X}" for b in rec) + f"{(-sum(rec)) & 0xFF:02X}")
    lines.append(":00000001FF")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def eeprom_notes(args, robot) -> list[str]:
    """Warnings when what the robot's EEPROM holds (read over its serial link, when a port is
    known) will not be taken by the firmware about to be flashed: the settings (their format,
    the EEPROM layout, the plan id their record carries) and the stored schedule."""
    from ..model import identity
    from ..twin import sched, settings, store
    from ..defaults import resolve
    from ..link.session import LinkError, open_link
    port, source = resolve("port", args.serial_port)
    if port is None:
        return []
    try:
        with open_link(port, robot.mcu.baud, 1.0, robot) as link:
            v, st = link.version, link.status()
    except (LinkError, UserError, OSError) as e:
        return [f"--serial-port {port} ({source}): the robot's version not read ({e}): the EEPROM's settings "
                "and schedule are not checked against the firmware flashed"]
    new_id = identity.plan_id(robot)
    old = (int(v.get("set", -1)), int(v.get("ee", -1)), str(v.get("id", "")).upper())
    new = (settings.SETTINGS_FORMAT, store.LAYOUT_VERSION, new_id)
    notes = []
    if st.get("stg") == "ee" and old != new:
        what = ("--reset-settings erases them with the flash" if args.reset_settings else
                "kept in EEPROM (--keep-settings), ignored by it; --reset-settings erases them"
                if args.keep_settings else
                "they stay in EEPROM, ignored by it (--keep-settings says so, --reset-settings erases them)")
        notes.append(f"the robot's EEPROM holds settings of format {old[0]}, layout {old[1]}, plan id {old[2]}; the "
                     f"firmware flashed reads format {new[0]}, layout {new[1]}, plan id {new[2]}: it will start from "
                     f"its built-in defaults, {what} (back them up first: omnigen config --dump FILE.toml)")
    if st.get("src") == "stored" and (not sched.FORMAT_PLAIN <= int(v.get("sched", -1)) <= sched.FORMAT_VERSION
                                      or (old[1], old[2]) != (new[1], new[2])):
        notes.append(f"the robot's stored schedule is format {v.get('sched')} for plan id {old[2]}; the firmware "
                     f"flashed takes format {sched.FORMAT_VERSION} for plan id {new[2]}: it will run its built-in "
                     "schedule until one is uploaded again (omnigen upload)")
    return notes


def run(args) -> int:
    robot = load_robot(args)
    source = source_name_for(args.robot)
    programmer, _, boot = programmer_for(args, robot)   # a bootloader without a port: refused before any build
    if boot and args.reset_settings:
        # the stock bootloaders' EEPROM writing is not to be relied on (some never wrote it)
        raise UserError(f"--reset-settings: not through a bootloader (got --programmer {programmer}; expected ISP, "
                        "e.g. --programmer usbasp, or flash without it and then `omnigen config --reset`, which "
                        "puts the robot file's values back over the serial link)")
    if (args.keep_settings or args.reset_settings) and (args.fuses or args.read_fuses):
        raise UserError(f"--{'keep' if args.keep_settings else 'reset'}-settings: only when flashing the firmware "
                        "(got it with --fuses or --read-fuses)")
    if args.fuses and args.read_fuses:
        raise UserError("--read-fuses: not with --fuses (got both; expected --fuses to write, --read-fuses to read; "
                        "--fuses verifies what it wrote)")
    if args.read_fuses:
        cmd = avrdude_command(args, robot, *(f"{n}:r:-:h" for n in target.FUSES))
        what = None
    elif args.fuses:
        cmd, what = _fuse_cmd(args, robot)
    else:
        hex_path = _hex_for(args, robot, source)
        ops = [f"flash:w:{hex_path}:i"]
        if args.reset_settings:
            ops.append(f"eeprom:w:{_erase_settings_hex(Path(args.out) / SETTINGS_HEX)}:i")
        cmd = avrdude_command(args, robot, *ops)
        what = f"{hex_path}: robot {robot.name} from {source} (sha256 {robot.sha256[:16]}…)" + \
            (", the settings in EEPROM erased" if args.reset_settings else "")
        for note in eeprom_notes(args, robot):
            print(f"warning: {note}", file=sys.stderr)
    if what:
        print(f"flashing {what}")
    print(f"with {how_flashed(args, robot)}")
    if args.dry_run:
        print(shlex.join(cmd))
        return 0
    if not shutil.which(cmd[0]):
        raise UserError(f"--avrdude: {cmd[0]} not found (got no {cmd[0]} on PATH; expected avrdude: sudo "
                        "apt-get install avrdude, or make setup)")
    if args.read_fuses:
        return _read_fuses(args, robot, cmd)
    run_avrdude(args, robot, cmd)
    return 0
