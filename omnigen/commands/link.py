"""Host commands over the robot's serial link (docs/link.md), all with `--port`, `--baud` and
`--robot FILE` (the baud from its mcu.baud, and the firmware's identity checked against it):

    omnigen status  --port P                       one status query, decoded into named fields
    omnigen drive   --port P --radius-mm R --speed-mm-s V [--duration-s S]
    omnigen drive   --port P --crab-deg PHI --speed-mm-s V [--duration-s S]
    omnigen stop    --port P                       the realtime stop byte, then `stop`
    omnigen run     --port P                       the stored schedule if any, else the built-in one
    omnigen monitor --port P [--log FILE.csv] [--no-stop] [--period-ms N] [--duration-s S]
    omnigen upload  --port P SCHEDULE.bin [--replace]   into the EEPROM, with a progress bar

Everything the robot refuses, and every port problem, is one `error:` line with what to do,
exit status 2.
"""
from __future__ import annotations

import csv
import math
import shutil
import sys
import time
from pathlib import Path

from .. import inputs, progress
from ..link import protocol
from ..errors import UserError
from ..link.session import (Link, LinkError, check_identity, check_upload_image, open_link, safe_stop,
                            shown)
from ..link.bringup import format_status
from ..link.pose import DeadReckoning, plot_lines
from ..link.protocol import DEFAULT_BAUD
from ..twin.sched import image_crc
from .args import add_port_args, finite_float, print_json, radius_arg

DRIVE_REFRESH_S = 0.25       # well inside the firmware's deadman (drive.drive_timeout_ms, >= 100 ms)
# The monitor's CSV columns: the status fields with their units.
CSV_UNITS = {"t": "ticks", "s": "mm", "k": "kappa_q32", "phi": "cdeg", "v": "mm_s"}


def register(sub) -> None:
    p = sub.add_parser("status", help="query the robot's status over the serial link")
    add_port_args(p)
    p.add_argument("--json", action="store_true", help="print the decoded fields as JSON")
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("drive", help="drive on an arc, or crab, over the serial link")
    add_port_args(p)
    how = p.add_mutually_exclusive_group(required=True)
    how.add_argument("--radius-mm", "--radius", type=radius_arg, dest="radius", metavar="R",
                     help="signed radius in mm (> 0 turns left; inf = straight)")
    how.add_argument("--crab-deg", type=finite_float, metavar="PHI",
                     help="crab: every wheel at PHI degrees (> 0 counter-clockwise), the chassis translating that way")
    p.add_argument("--speed-mm-s", "--speed", type=finite_float, dest="speed", required=True, metavar="V",
                   help="speed at the chassis centre, mm/s (< 0 reverses)")
    p.add_argument("--duration-s", "--duration", type=finite_float, dest="duration", metavar="S",
                   help="keep driving for S seconds (at most 3600: the command's wall-clock limit), then stop "
                        "(default: one command, which the robot's deadman ends after drive.drive_timeout_ms)")
    p.set_defaults(func=cmd_drive)

    p = sub.add_parser("stop", help="stop the robot (motors off at once)")
    add_port_args(p)
    p.set_defaults(func=cmd_stop)

    p = sub.add_parser("run", help="run the stored schedule (else the built-in one) from its start")
    add_port_args(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("monitor", help="live telemetry; Ctrl-C stops the robot, then quits")
    add_port_args(p)
    p.add_argument("--log", metavar="FILE.csv", help="also write every telemetry line to a CSV file")
    p.add_argument("--no-stop", action="store_true", help="Ctrl-C or an error leaves the robot as it is (default: stopped)")
    p.add_argument("--period-ms", type=int, default=100, metavar="N",
                   help="telemetry period (default 100 ms; whole 20 ms ticks)")
    p.add_argument("--duration-s", "--duration", type=finite_float, dest="duration", metavar="S",
                   help="quit after S seconds (default: until Ctrl-C)")
    p.add_argument("--plot", action="store_true",
                   help="in a terminal: a live plot of the dead-reckoned path (x, y, heading) above the "
                        "telemetry line, redrawn 5 times a second (default: the line alone)")
    p.set_defaults(func=cmd_monitor)

    p = sub.add_parser("upload", help="store a schedule (omnigen schedule --out) in the robot's EEPROM")
    add_port_args(p)
    p.add_argument("schedule", metavar="SCHEDULE.bin", help="the image `omnigen schedule --out DIR` wrote")
    p.add_argument("--replace", action="store_true",
                   help="when it does not fit beside the schedule in force, drop that one first (a failed "
                        "upload then leaves the built-in schedule)")
    p.set_defaults(func=cmd_upload)


def _robot(args):
    if not args.robot:
        return None
    from ..model.robot import load        # here: the robot model pulls numpy in, `stop` must start fast
    return load(args.robot)


def _open(args, strict: bool = False, first: bytes = b""):
    """The link; with --robot, the baud from the file and the firmware's identity checked (a
    warning, or an error when `strict`)."""
    robot = _robot(args)
    baud = args.baud if args.baud is not None else (robot.mcu.baud if robot else DEFAULT_BAUD)
    link = open_link(args.port, baud, args.timeout_s, robot, first=first)
    if robot is not None:
        why = check_identity(link.version, robot)
        if why and strict:
            link.close()
            raise UserError(f"--robot {args.robot}: {why} (flash the firmware built for this file: "
                            f"omnigen flash --robot {args.robot})")
        if why:
            print(f"warning: --robot {args.robot}: {why}", file=sys.stderr)
    return link


# ---- status ----------------------------------------------------------------------------------------
def cmd_status(args) -> int:
    with _open(args) as link:
        st = link.status()
        if args.json:
            print_json({"status": {**st, "scrc": f"{st['scrc']:04X}"}, "version": link.version})
        else:
            print("\n".join(format_status(st, link.version)))
    return 0


# ---- drive / stop / run ------------------------------------------------------------------------------
def drive_line(radius_mm: float | None, crab_deg: float | None, speed_mm_s: float) -> str:
    speed = int(round(speed_mm_s))
    if crab_deg is not None:
        return f"crab {int(round(crab_deg * 100))} {speed}"
    if math.isinf(radius_mm):
        return f"drive {'-inf' if radius_mm < 0 else 'inf'} {speed}"
    return f"drive {int(round(radius_mm))} {speed}"


def drive_said(radius_mm: float | None, crab_deg: float | None, speed_mm_s: float, line: str) -> str:
    """The drive as the person asked for it, in the options' units, then the line sent."""
    if crab_deg is not None:
        what = f"crab {crab_deg:+g}° at {speed_mm_s:g} mm/s"
    elif math.isinf(radius_mm):
        what = f"drive straight at {speed_mm_s:g} mm/s"
    else:
        what = f"drive on radius {radius_mm:g} mm at {speed_mm_s:g} mm/s"
    return f"{what} (sent `{line}`)"


def check_line_numbers(radius_mm: float | None, crab_deg: float | None, speed_mm_s: float) -> None:
    """The drive's numbers as the line carries them fit the firmware's (|n| <= 2^31 - 1): a larger
    one would be refused as a malformed line, not as the radius, angle or speed it is."""
    top = protocol.NUMBER_MAX + 0.5      # what rounds to NUMBER_MAX at most (the float product may be inf)
    if abs(speed_mm_s) >= top:
        raise UserError(f"--speed-mm-s: beyond the firmware's numbers (got {speed_mm_s:.10g}; expected |V| < "
                        f"{top:.1f} mm/s, and the robot takes at most its drive.max_speed_mm_s)")
    if crab_deg is not None and abs(crab_deg * 100) >= top:
        raise UserError(f"--crab-deg: beyond the firmware's numbers (got {crab_deg:.10g}; expected |PHI| < "
                        f"{top / 100:.3f}°, and the robot takes at most its crab range: omnigen angles prints it)")
    if radius_mm is not None and math.isfinite(radius_mm) and abs(radius_mm) >= top:
        raise UserError(f"--radius-mm: beyond the firmware's numbers (got {radius_mm:.10g}; expected |R| < "
                        f"{top:.1f} mm, or inf for straight ahead)")


def drive_fix(code: int, args) -> str:
    """For a radius the robot refuses, with --robot: the radius it takes, from the file's table
    (worked out only on this error path: the table takes about a second)."""
    if code != protocol.BY_NAME["RADIUS"].number or not args.robot or args.radius is None:
        return ""
    from ..plan.compiled import compiled
    robot = _robot(args)
    tightest_mm = 2**32 / compiled(robot).table.kappa_max_q32
    return (f" (got |R| {abs(args.radius):g} mm; expected |R| >= {math.ceil(tightest_mm)} mm, the tightest turn "
            f"of {robot.name}'s table, or inf for straight ahead)")


def cmd_drive(args) -> int:
    check_line_numbers(args.radius, args.crab_deg, args.speed)
    line = drive_line(args.radius, args.crab_deg, args.speed)
    if args.duration is not None and not (0 < args.duration <= 3600):
        raise UserError(f"--duration-s: out of range (got {args.duration:g}; expected 0 < S <= 3600 s)")
    said = drive_said(args.radius, args.crab_deg, args.speed, line)
    with _open(args) as link:
        first = link.request(line)
        if not first.ok:
            raise LinkError(f"`{line}`: refused by the robot: {protocol.describe(first.reply)}"
                            f"{drive_fix(first.code, args)}")
        if args.duration is None:
            print(f"{said}: the robot's deadman stops it unless refreshed")
            return 0
        end = time.monotonic() + args.duration
        try:
            while time.monotonic() < end:
                time.sleep(min(DRIVE_REFRESH_S, max(0.0, end - time.monotonic())))
                if time.monotonic() < end:
                    link.command(line)
        except BaseException:
            safe_stop(link)     # stopped if the link still works; the error said is the first one
            raise
        link.stop()
        print(f"{said} for {args.duration:g} s, then stopped")
    return 0


def cmd_stop(args) -> int:
    # the stop byte first, before the sync: the motors are off before any reply is awaited
    with _open(args, first=bytes([protocol.STOP_BYTE])) as link:
        link.stop()
        print("stopped")
    return 0


def cmd_run(args) -> int:
    with _open(args) as link:
        link.command("run")
        st = link.status()
        print(f"running the {st['src']} schedule (image CRC {st['scrc']:04X})")
    return 0


# ---- monitor -----------------------------------------------------------------------------------------
def monitor_line(st: dict, pose=None) -> str:
    """One telemetry sample; with `pose` (omnigen.link.pose, dead-reckoned) where the robot is."""
    steer = f"phi {st['phi'] / 100:6.2f}°" if st["phi"] else f"k {st['k'] / 2**32 * 1000:8.4f}/m"
    where = f"  x {pose.x_mm:+8.1f} y {pose.y_mm:+8.1f} mm hdg {pose.heading_deg:+6.1f}°" if pose else ""
    return (f"t {st['t'] / 50:8.2f} s  {st['mode']:<5}  s {st['s']:8.1f} mm  {steer}  "
            f"v {st['v']:>4} mm/s{where}  ir {st['ir']}{' OBST' if st['obst'] else '     '}  "
            f"bad {st['bad']} ref {st['ref']} ovr {st['ovr']} late {st['late']}  {st['src']}")


class PosePlot:
    """monitor --plot: the dead-reckoned trail (omnigen.link.pose.plot_lines) over the telemetry line,
    the whole terminal redrawn at most every REDRAW_S (the samples come every 100 ms)."""

    REDRAW_S = 0.2
    MIN_STEP_MM = 2.0            # a trail point per this much travel: a long session stays cheap

    def __init__(self):
        self.trail: list[tuple[float, float]] = []
        self._drawn = -math.inf

    def show(self, pose, text: str) -> None:
        last = self.trail[-1] if self.trail else (0.0, 0.0)
        if math.hypot(pose.x_mm - last[0], pose.y_mm - last[1]) >= self.MIN_STEP_MM:
            self.trail.append((pose.x_mm, pose.y_mm))
        now = time.monotonic()
        if now - self._drawn < self.REDRAW_S:
            return
        self._drawn = now
        size = shutil.get_terminal_size()
        lines = plot_lines(self.trail, pose, size.columns, max(2, size.lines - 3))
        sys.stdout.write("\x1b[H\x1b[J" + "\n".join(lines) + "\n" + pose.text() + "\n" + text[:size.columns])
        sys.stdout.flush()


def _open_log(path: Path):
    try:
        f = open(path, "w", newline="", encoding="utf-8")
    except OSError as e:
        raise UserError(f"--log: cannot write {str(path)!r} (got {e.strerror}; expected a writable file path)") from None
    return f


def cmd_monitor(args) -> int:
    if not 20 <= args.period_ms <= 60000:
        raise UserError(f"--period-ms: out of range (got {args.period_ms}; expected 20..60000)")
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration-s: not positive (got {args.duration:g}; expected seconds > 0)")
    log_path = Path(args.log) if args.log else None
    if log_path is not None and not log_path.parent.is_dir():
        raise UserError(f"--log: directory {str(log_path.parent)!r} does not exist (got {args.log!r}; "
                        "expected a path in an existing directory)")
    tty = sys.stdout.isatty()
    if args.plot and not tty:
        raise UserError("--plot: needs a terminal (got standard output redirected; expected `omnigen monitor "
                        "--plot` in a terminal, or --log FILE.csv to record the telemetry)")
    fields = [name for name, _, _ in protocol.STATUS_FIELDS]
    hex_fields = {name for name, kind, _ in protocol.STATUS_FIELDS if kind == "hex"}
    rows = 0
    log_file = _open_log(log_path) if log_path else None       # before the port: nothing sent yet
    reckoning = DeadReckoning()
    plot = PosePlot() if args.plot else None
    with _open(args) as link:
        link.stop_on_error = not args.no_stop    # --no-stop: no way out touches the motors
        writer = csv.writer(log_file) if log_file else None
        t0 = time.monotonic()
        end = t0 + args.duration if args.duration is not None else math.inf
        interrupted, failure, escaping = False, None, False
        try:
            if writer:
                writer.writerow(["host_s"] + [f"{f}_{CSV_UNITS[f]}" if f in CSV_UNITS else f for f in fields])
            link.command(f"telemetry {args.period_ms}")
            # the firmware sends a line every period (nothing else is asked of it): this long with no
            # valid one is a robot that reset (telemetry off) or a device that only acknowledges
            silence_s = 5 * args.period_ms / 1000 + 2.0 + args.timeout_s
            last_valid, garbled = time.monotonic(), None
            while time.monotonic() < end:
                if time.monotonic() - last_valid > silence_s:
                    raise LinkError(f"{link.where}: no valid telemetry for {silence_s:g} s after `telemetry "
                                    f"{args.period_ms}` was answered ok (got "
                                    f"{shown(garbled) if garbled else 'no tlm line'}; expected a `tlm t=...` line "
                                    f"every {args.period_ms} ms: a robot that reset has its telemetry off, run "
                                    "monitor again; else check --baud and that the robot runs the omnigen firmware)")
                got = link.read_telemetry(min(0.5, max(0.01, end - time.monotonic())))
                if got is None:
                    continue
                host_t, line = got
                try:
                    st = protocol.parse_status(line)
                except ValueError:
                    garbled = line
                    continue            # a line garbled on the wire: skip it
                last_valid = time.monotonic()
                if writer:
                    writer.writerow([f"{host_t - t0:.3f}",
                                     *(f"{st[f]:04X}" if f in hex_fields else st[f] for f in fields)])
                    log_file.flush()
                    rows += 1
                text = monitor_line(st, reckoning.update(st))
                if plot is not None:
                    plot.show(reckoning.pose, text)
                else:
                    sys.stdout.write("\r\x1b[2K" + text if tty else text + "\n")
                    sys.stdout.flush()
        except KeyboardInterrupt:
            interrupted = True
        except OSError as e:            # the log file (a full disk)
            failure = UserError(f"--log: cannot write {str(log_path)!r} (got {e.strerror}; expected room on "
                                "its disk): telemetry switched off")
        except LinkError as e:          # the first error is the one said (`telemetry N` refused, ...)
            failure = e
        except BaseException:           # a signal's Hangup: on its way out, not masked below
            escaping = True
            raise
        finally:
            if log_file:
                try:
                    log_file.close()
                except OSError as e:
                    failure = failure or UserError(f"--log: cannot write {str(log_path)!r} (got {e.strerror}; "
                                                   "expected room on its disk): telemetry switched off")
            if tty:
                sys.stdout.write("\n")
            try:
                if interrupted and not args.no_stop:
                    link.stop()
                link.command("telemetry 0")
            except LinkError:
                if failure is None and not interrupted and not escaping:
                    raise
        if failure:
            raise failure
        if interrupted and not args.no_stop:
            print("stopped the robot (Ctrl-C)")
        if log_path:
            print(f"{rows} telemetry rows in {log_path}")
    return 0


# ---- upload ------------------------------------------------------------------------------------------
def cmd_upload(args) -> int:
    if not args.schedule.strip():       # Path("") is the working directory
        raise UserError(f"SCHEDULE.bin: empty (got {args.schedule!r}; expected the schedule.bin that `omnigen "
                        "schedule --out DIR` wrote)")
    path = Path(args.schedule)
    try:
        image = inputs.read_bytes(path)
    except OSError as e:
        raise UserError(f"{args.schedule}: cannot read (got {e.strerror}; expected the schedule.bin that "
                        "`omnigen schedule --out DIR` wrote)") from None
    check_upload_image(image, args.schedule)            # before the port: a bad file sends nothing
    with _open(args, strict=True) as link, progress.bar(f"upload {path.name}", total=len(image), unit="B") as bar:
        t0 = time.monotonic()
        st = link.upload(image, progress=lambda done, total: bar.set(done), name=args.schedule,
                         replace=args.replace)
        # the image's own CRC: what status (scrc) and run show, not the transfer's CRC of the file
        print(f"stored {path.name}: {len(image)} bytes (image CRC {image_crc(image):04X}) in "
              f"{time.monotonic() - t0:.1f} s; in force: src={st['src']} scrc={st['scrc']:04X}")
    return 0
