"""Host commands over the robot's serial link (docs/link.md), all with `--port` and `--baud`:

    omnigen status  --port P                       one status query, decoded into named fields
    omnigen drive   --port P --radius R --speed V [--duration S]
    omnigen stop    --port P
    omnigen run     --port P                       the stored schedule if valid, else the built-in one
    omnigen monitor --port P [--log FILE.csv] [--no-stop] [--period-ms N] [--duration S]
    omnigen upload  --port P SCHEDULE.bin          into the EEPROM, with a progress bar

Everything the robot refuses is one `error:` line with the code's meaning from
omnigen/protocol.py, exit status 2.
"""
from __future__ import annotations

import csv
import math
import sys
import time
from pathlib import Path

from ..errors import UserError

DRIVE_REFRESH_S = 0.25       # well inside the firmware's deadman (drive.drive_timeout_ms, >= 100 ms)


def _port_args(p) -> None:
    from ..protocol import DEFAULT_BAUD
    p.add_argument("--port", required=True, metavar="PORT",
                   help="serial port of the robot (/dev/ttyUSB0; the path `omnigen sim --pty` prints)")
    p.add_argument("--baud", type=int, default=DEFAULT_BAUD, metavar="BAUD",
                   help=f"line rate (default {DEFAULT_BAUD}, the firmware's; the robot file's mcu.baud)")
    p.add_argument("--timeout-s", type=float, default=1.0, metavar="S",
                   help="how long to wait for each reply (default 1 s)")


def register(sub) -> None:
    from ..cli import finite_float, radius_arg
    p = sub.add_parser("status", help="query the robot's status over the serial link")
    _port_args(p)
    p.add_argument("--json", action="store_true", help="print the decoded fields as JSON")
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("drive", help="drive on an arc over the serial link")
    _port_args(p)
    p.add_argument("--radius", type=radius_arg, required=True, metavar="R",
                   help="signed radius in mm (> 0 turns left; inf = straight)")
    p.add_argument("--speed", type=finite_float, required=True, metavar="V",
                   help="speed at the chassis centre, mm/s (< 0 reverses)")
    p.add_argument("--duration", type=finite_float, metavar="S",
                   help="keep driving for S seconds, then stop (default: one command, which the "
                        "robot's deadman ends after drive.drive_timeout_ms)")
    p.set_defaults(func=cmd_drive)

    p = sub.add_parser("stop", help="stop the robot (motors off at once)")
    _port_args(p)
    p.set_defaults(func=cmd_stop)

    p = sub.add_parser("run", help="run the stored schedule (else the built-in one) from its start")
    _port_args(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("monitor", help="live telemetry; Ctrl-C stops the robot, then quits")
    _port_args(p)
    p.add_argument("--log", metavar="FILE.csv", help="also write every telemetry line to a CSV file")
    p.add_argument("--no-stop", action="store_true", help="Ctrl-C leaves the robot as it is")
    p.add_argument("--period-ms", type=int, default=100, metavar="N",
                   help="telemetry period (default 100 ms; whole 20 ms ticks)")
    p.add_argument("--duration", type=finite_float, metavar="S", help="quit after S seconds")
    p.set_defaults(func=cmd_monitor)

    p = sub.add_parser("upload", help="store a schedule (omnigen schedule --out) in the robot's EEPROM")
    _port_args(p)
    p.add_argument("schedule", metavar="SCHEDULE.bin", help="the image `omnigen schedule --out DIR` wrote")
    p.set_defaults(func=cmd_upload)


def _open(args):
    from ..link import Link
    if args.baud <= 0:
        raise UserError(f"--baud: not positive (got {args.baud}; expected the robot file's mcu.baud, e.g. 38400)")
    if not (math.isfinite(args.timeout_s) and args.timeout_s > 0):
        raise UserError(f"--timeout-s: not positive (got {args.timeout_s:g}; expected e.g. 1)")
    return Link(args.port, args.baud, args.timeout_s)


# ---- status ----------------------------------------------------------------------------------------
def format_status(st: dict, version: dict | None = None) -> list[str]:
    """Named fields, one per line, for people."""
    k = st["k"]
    radius = "straight" if k == 0 else f"R = {2**32 / k:.0f} mm"
    ir = " ".join(f"{m}{'*' if b == '1' else '-'}" for m, b in zip(("FL", "FR", "RL", "RR"), st["ir"]))
    out = []
    if version:
        out.append(f"robot       {version['robot']} (firmware {version['fw']}, schedule format "
                   f"{version['sched']}, robot file {version['sha']})")
    out += [f"mode        {st['mode']}",
            f"position    {st['s']:.1f} mm along the schedule",
            f"curvature   {k} (κ·2³², {radius})",
            f"speed       {st['v']} mm/s",
            f"ir          {ir}" + ("  (obstacle: motors held off)" if st["obst"] else ""),
            f"schedule    {st['src']} (image CRC {st['scrc']:04X}); upload {st['up']}"
            + (f", {st['upn']} bytes" if st["up"] != "idle" else ""),
            f"errors      bad lines {st['bad']}, refused {st['ref']}, bytes lost {st['ovr']}, "
            f"late frames {st['late']}",
            f"since reset {st['t']} ticks ({st['t'] / 50:.1f} s), reset cause {st['rst']}"]
    return out


def cmd_status(args) -> int:
    from ..cli import print_json
    with _open(args) as link:
        st = link.status()
        if args.json:
            print_json({"status": st, "version": link.version})
        else:
            print("\n".join(format_status(st, link.version)))
    return 0


# ---- drive / stop / run ------------------------------------------------------------------------------
def cmd_drive(args) -> int:
    r = args.radius
    radius = "inf" if math.isinf(r) else str(int(round(r)))
    if math.isinf(r) and r < 0:
        radius = "-inf"
    speed = int(round(args.speed))
    if args.duration is not None and not (0 < args.duration <= 3600):
        raise UserError(f"--duration: out of range (got {args.duration:g}; expected 0 < S <= 3600 s)")
    line = f"drive {radius} {speed}"
    with _open(args) as link:
        link.command(line)
        if args.duration is None:
            print(f"driving R={radius} mm at {speed} mm/s (the robot's deadman stops it unless refreshed)")
            return 0
        end = time.monotonic() + args.duration
        try:
            while time.monotonic() < end:
                time.sleep(min(DRIVE_REFRESH_S, max(0.0, end - time.monotonic())))
                if time.monotonic() < end:
                    link.command(line)
        finally:
            link.command("stop")
        print(f"drove R={radius} mm at {speed} mm/s for {args.duration:g} s, then stopped")
    return 0


def cmd_stop(args) -> int:
    with _open(args) as link:
        link.command("stop")
        print("stopped")
    return 0


def cmd_run(args) -> int:
    with _open(args) as link:
        link.command("run")
        st = link.status()
        print(f"running the {st['src']} schedule (image CRC {st['scrc']:04X})")
    return 0


# ---- monitor -----------------------------------------------------------------------------------------
def monitor_line(st: dict) -> str:
    return (f"t {st['t'] / 50:8.2f} s  {st['mode']:<5}  s {st['s']:8.1f} mm  k {st['k']:>9}  "
            f"v {st['v']:>4} mm/s  ir {st['ir']}{' OBST' if st['obst'] else '     '}  "
            f"bad {st['bad']} ref {st['ref']} ovr {st['ovr']} late {st['late']}  {st['src']}")


def cmd_monitor(args) -> int:
    from .. import protocol
    if not 20 <= args.period_ms <= 60000:
        raise UserError(f"--period-ms: out of range (got {args.period_ms}; expected 20..60000)")
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration: not positive (got {args.duration:g}; expected seconds > 0)")
    log_path = Path(args.log) if args.log else None
    if log_path is not None and not log_path.parent.is_dir():
        raise UserError(f"--log: directory {str(log_path.parent)!r} does not exist (got {args.log!r}; "
                        "expected a path in an existing directory)")
    fields = [name for name, _, _ in protocol.STATUS_FIELDS]
    hex_fields = {name for name, kind, _ in protocol.STATUS_FIELDS if kind == "hex"}
    tty = sys.stdout.isatty()
    rows = 0
    with _open(args) as link:
        log_file = open(log_path, "w", newline="", encoding="utf-8") if log_path else None
        writer = csv.writer(log_file) if log_file else None
        if writer:
            writer.writerow(["host_s", *fields])
        t0 = time.monotonic()
        end = t0 + args.duration if args.duration is not None else math.inf
        interrupted = False
        try:
            link.command(f"telemetry {args.period_ms}")
            while time.monotonic() < end:
                got = link.read_telemetry(min(0.5, max(0.01, end - time.monotonic())))
                if got is None:
                    continue
                host_t, line = got
                try:
                    st = protocol.parse_status(line)
                except ValueError:
                    continue            # a line garbled on the wire: skip it
                if writer:
                    writer.writerow([f"{host_t - t0:.3f}",
                                     *(f"{st[f]:04X}" if f in hex_fields else st[f] for f in fields)])
                    rows += 1
                text = monitor_line(st)
                if tty:
                    sys.stdout.write("\r\x1b[2K" + text)
                else:
                    sys.stdout.write(text + "\n")
                sys.stdout.flush()
        except KeyboardInterrupt:
            interrupted = True
        finally:
            if log_file:
                log_file.close()
            if tty:
                sys.stdout.write("\n")
            if interrupted and not args.no_stop:
                link.command("stop")
            link.command("telemetry 0")
        if interrupted and not args.no_stop:
            print("stopped the robot (Ctrl-C)")
        if log_path:
            print(f"{rows} telemetry rows in {log_path}")
    return 0


# ---- upload ------------------------------------------------------------------------------------------
class _Bar:
    """A one-line progress bar on stderr when it is a terminal (else the summary only)."""

    def __init__(self, name: str):
        self.name, self.t0, self.tty = name, time.monotonic(), sys.stderr.isatty()

    def __call__(self, done: int, total: int) -> None:
        if not self.tty:
            return
        width = 30
        fill = int(width * done / total)
        sys.stderr.write(f"\rupload {self.name} [{'#' * fill}{'.' * (width - fill)}] {done}/{total} B "
                         f"{time.monotonic() - self.t0:5.1f} s")
        sys.stderr.flush()

    def close(self) -> None:
        if self.tty:
            sys.stderr.write("\n")


def cmd_upload(args) -> int:
    from ..link import check_upload_image, crc16
    path = Path(args.schedule)
    try:
        image = path.read_bytes()
    except OSError as e:
        raise UserError(f"{args.schedule}: cannot read (got {e.strerror}; expected the schedule.bin that "
                        "`omnigen schedule --out DIR` wrote)") from None
    check_upload_image(image, args.schedule)            # before the port: a bad file sends nothing
    with _open(args) as link:
        bar = _Bar(path.name)
        t0 = time.monotonic()
        try:
            st = link.upload(image, progress=bar, name=args.schedule)
        finally:
            bar.close()
        print(f"stored {path.name}: {len(image)} bytes (CRC {crc16(image):04X}) in "
              f"{time.monotonic() - t0:.1f} s; in force: src={st['src']} scrc={st['scrc']:04X}")
    return 0
