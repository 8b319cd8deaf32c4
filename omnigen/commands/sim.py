"""`omnigen sim`: the compiled firmware in simavr (or its bit-exact twin), driven path vs ideal.

    omnigen sim [--robot FILE] [--firmware ELF | --model | --pty] [path options | --room-mm WxH | --room FILE]
                [--servo-model robot|ideal] [--slew-deg-s V] [--dead-time-ms T]
                [--presteer-ms T] [--scenario FILE] [--true-robot FILE] [--eeprom FILE]
                [--plot FILE.png] [--json]

Default firmware: the one for the requested robot and path, generated and built into
build/sim/<key>/ when missing. `--pty` starts the harness on a pseudo-terminal of its own and
prints its path alone on the first line, for pyserial and for people. `--true-robot` drives a
robot that differs from its file (omnigen.model.true_robot); a robot with sensors is co-simulated
(omnigen.run.cosim); `--eeprom` starts the firmware with an
EEPROM image, which a run reads and leaves unchanged and `--pty` saves at exit.
"""
from __future__ import annotations

import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from .. import inputs
from ..twin import store
from ..model.chassis import MODULES
from ..errors import UserError
from ..gen.generate import source_name_for
from ..twin.sched import image_crc
from .args import (add_path_args, add_robot_arg, check_out_file, finite_float, given, load_robot, print_json,
                   schedule_from_args, write_outputs)


def register(sub) -> None:
    p = sub.add_parser("sim", help="run the firmware in simavr and compare the driven path with the plan")
    add_robot_arg(p)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--firmware", metavar="ELF",
                     help="this ELF instead of one built for the robot and path (default: built into "
                          "build/sim/<hash>/ when missing)")
    src.add_argument("--model", action="store_true",
                     help="the bit-exact Python twin of the firmware, no simavr (default: the firmware in simavr)")
    p.add_argument("--pty", action="store_true",
                   help="run the firmware on a pseudo-terminal, paced to real time, until killed (default: off)")
    p.add_argument("--control", action="store_true",
                   help="with --pty: take harness commands on stdin while it runs, one JSON reply each on "
                        "stdout (`ir 0 0` an obstacle at FL, `reset`, `power`, `state`, `quit`: "
                        "docs/harness.md#control-channel; `pose`: the true robot's x, y and heading so far, "
                        "docs/sim.md; default: off, stdin unused)")
    p.add_argument("--eeprom", metavar="FILE",
                   help="the simulated EEPROM image (4096 bytes): a run reads it and leaves it unchanged; "
                        "--pty loads it if it exists and saves it at exit (default: a blank EEPROM)")
    p.add_argument("--true-robot", metavar="FILE",
                   help="the robot the simulator drives differs from the robot file as FILE says: servo "
                        "offsets and reversal, motor gains, a battery profile on the ADC, the floor's "
                        "disturbances (contact, wheel slip, yaw) and the sensors' errors (docs/sim.md; "
                        "default: exactly the robot file); a robot with [imu] or [encoders] is always "
                        "co-simulated, its sensors reading the (true) robot's motion (--pty too)")
    add_path_args(p)
    p.add_argument("--servo-model", choices=("robot", "ideal"), default="robot",
                   help="robot (the default): the robot file's slew rate and dead time; ideal: instant servos")
    p.add_argument("--slew-deg-s", type=finite_float, metavar="V",
                   help="servo slew rate in deg/s (default: the robot's servo.slew_deg_per_s)")
    p.add_argument("--dead-time-ms", type=finite_float, metavar="T",
                   help="servo dead time in ms (default: the robot's servo.dead_time_ms)")
    p.add_argument("--presteer-ms", type=finite_float, metavar="T",
                   help="firmware pre-steer time in ms, rebuilds the firmware (default: the robot's "
                        "servo.presteer_ms)")
    p.add_argument("--scenario", metavar="FILE",
                   help="IR scenario: lines `t_s sensor level` (sensor 0..3 = FL FR RL RR or a pin name; "
                        "default: no obstacle)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="ideal vs driven path, servo angles and wheel speeds, as PNG (default: no plot)")
    p.add_argument("--json", action="store_true", help="print the JSON report only (default: a text report)")
    p.set_defaults(func=run)


def servo_model_from_args(args, robot):
    from ..model.drive_model import ServoModel  # numpy: at run time only (the parser loads none)
    if args.servo_model == "ideal":
        if args.slew_deg_s is not None or args.dead_time_ms is not None:
            raise UserError("--slew-deg-s/--dead-time-ms: only with --servo-model robot (got --servo-model ideal)")
        return ServoModel.ideal()
    model = ServoModel.from_robot(robot)
    if args.slew_deg_s is not None:
        if args.slew_deg_s <= 0:
            raise UserError(f"--slew-deg-s: not positive (got {args.slew_deg_s:g}; expected > 0 deg/s)")
        model = ServoModel(args.slew_deg_s, model.dead_time_s, model.deadband_deg)
    if args.dead_time_ms is not None:
        if not 0 <= args.dead_time_ms <= 1000:
            raise UserError(f"--dead-time-ms: out of range (got {args.dead_time_ms:g}; expected 0..1000 ms)")
        model = ServoModel(model.slew_deg_per_s, args.dead_time_ms / 1000, model.deadband_deg)
    return model


def read_scenario(path: str, robot) -> list[tuple[float, int, int]]:
    """IR events from a scenario file, checked here so a bad line is one clear error."""
    names = {p.name.lower(): i for i, p in enumerate(robot.pins.ir[m] for m in MODULES)}
    names.update({m.lower(): i for i, m in enumerate(MODULES)})
    try:
        text = inputs.read_text(path)
    except OSError as e:
        raise UserError(f"--scenario: cannot read {path} (got {e.strerror}; expected a readable file)") from None
    events = []
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        try:
            t_s, sensor, level = float(parts[0]), parts[1].lower(), int(parts[2])
            ch = int(sensor) if sensor.isdigit() else names[sensor]
            if len(parts) != 3 or not (math.isfinite(t_s) and t_s >= 0) or ch not in range(4) or level not in (0, 1):
                raise ValueError
        except (ValueError, IndexError, KeyError):
            raise UserError(f"--scenario: {path}:{n}: not `t_s sensor level` (got {raw.strip()!r}; expected "
                            "e.g. `12.5 FL 0`: time >= 0 s, sensor 0..3, FL..RR or its pin, level 0 or 1)") from None
        events.append((t_s, ch, level))
    return events


JSON_KEYS = ("completed", "reason", "driven_mm", "planned_mm", "max_deviation_mm", "rms_deviation_mm",
             "deadband_residual_mm", "max_servo_error_ticks", "max_slip_mm_s", "stops", "duration_s", "finished")
DRIFT_KEYS = ("max_drift_mm", "end_drift_mm")      # with --true-robot (a path's run)
END_KEYS = ("end_offset_mm", "end_heading_deg")     # with --true-robot: the last pose from the plan's end
# with a room: what the driven run covered (deviation by arc length)
ROOM_KEYS = ("strategy", "coverage_pct", "hull_coverage_pct", "collision_mm2", "cusps", "reachable_pct", "coverage_of_reachable_pct",
             "unreachable_mm2", "unreachable")


def run(args) -> int:
    import numpy as np

    from ..gen import plotting
    from ..run import cosim, sim
    from ..model import true_robot
    from ..plan.cover_schedule import CoverSchedule
    plot = check_out_file(args, "plot", ".png")        # before any work: a bad name costs nothing
    if args.eeprom and args.model:
        raise UserError("--eeprom: needs the firmware (got --model; the twin reads no EEPROM)")
    if args.eeprom and not Path(args.eeprom).parent.is_dir():
        raise UserError(f"--eeprom: the directory {str(Path(args.eeprom).parent)!r} does not exist (got "
                        f"{args.eeprom!r}; expected FILE in an existing directory)")
    eeprom = read_eeprom(args.eeprom) if args.eeprom and not args.pty else None
    if args.eeprom and args.pty and os.path.lexists(args.eeprom):
        # loaded if it is there (saved at exit): checked before any planning, as a run's is; the
        # harness refused a directory in its own words after the plan, and took a 135-byte file
        # it then could not save to
        read_eeprom(args.eeprom)
    if args.control and not args.pty:
        raise UserError("--control: only with --pty (got --control alone; expected `omnigen sim --pty --control`)")
    if args.model and args.pty:
        raise UserError("--pty: needs the firmware (got --model; the twin has no serial port)")
    if args.model and args.scenario:
        raise UserError("--scenario: needs the firmware (got --model; the twin models no IR sensors)")
    if args.firmware and not Path(args.firmware).is_file():
        raise UserError(f"--firmware: not found (got {args.firmware!r}; expected an ELF built by "
                        "`make` or `omnigen build`)")
    robot = sim.with_presteer(load_robot(args), args.presteer_ms)
    true = true_robot.load(args.true_robot) if args.true_robot else true_robot.IDEAL
    adc = true_robot.adc_points(robot, true)          # checks the battery against the wiring
    servo_model = servo_model_from_args(args, robot)
    # a firmware that reads sensors: the (true) robot's physics steps with the run, --pty too
    cosimulated = not args.model and cosim.sensed(robot)
    ir = read_scenario(args.scenario, robot) if args.scenario else []
    if args.pty and args.firmware and not _path_typed(args):
        # the firmware holds its schedule and a pty run measures nothing: no path to plan (the
        # default spiral took seconds before the pty came up)
        if args.control or cosimulated:
            return _pty_control(robot, Path(args.firmware), args.eeprom, adc, true, cosimulated, args.control)
        return _pty(robot, Path(args.firmware), args.eeprom, adc)
    sched = schedule_from_args(args, robot)
    room = isinstance(sched, CoverSchedule)
    if room and args.scenario:
        raise UserError(f"--scenario: not with a room (got it with {sched.path.option}; expected a path: the "
                        "coverage of a run held by obstacles is not measured)")
    if eeprom is not None:
        check_stored_schedule(args.eeprom, eeprom, sched)
    if args.firmware:
        elf = Path(args.firmware)
    elif not args.model:
        elf = sim.firmware_for(robot, sched, source_name_for(args.robot))
    if args.pty:
        if args.control or cosimulated:
            return _pty_control(robot, elf, args.eeprom, adc, true, cosimulated, args.control)
        return _pty(robot, elf, args.eeprom, adc)
    if args.model:
        result = sim.run_model(robot, sched, servo_model, true)
    else:
        with tempfile.TemporaryDirectory(prefix="omnigen-ee-") as tmp:
            copy = None
            if eeprom is not None:           # the harness saves its EEPROM at exit: a copy keeps the file
                copy = Path(tmp) / "eeprom.bin"
                shutil.copyfile(args.eeprom, copy)
            run_firmware = cosim.run_firmware if cosimulated else sim.run_firmware
            result = run_firmware(robot, sched, elf, servo_model, ir, eeprom=copy, true=true)
    if plot is not None:
        png = plotting.room_run_png(sched, result) if room else plotting.sim_png([result], sched)
        write_outputs(args, [("plot", plot.parent, {plot.name: png}, False)])
    rep = result.report()
    if args.json:
        out = {k: rep[k] for k in JSON_KEYS + (ROOM_KEYS if room else ()) if k in rep}
        if args.true_robot:
            out.update(true_robot=args.true_robot, **{k: rep[k] for k in DRIFT_KEYS + END_KEYS if k in rep})
        if cosimulated:
            out["co_simulated"] = True
        print_json(out)
        return 0
    print(f"{result.source} run of {sched.path.description} ({sched.plan.planner} planner), "
          f"{rep['duration_s']:.1f} s")
    if args.true_robot:
        print(f"  true robot: {args.true_robot} ({true_robot.describe(true)})")
    if cosimulated:
        print(f"  co-simulated: the firmware's {cosim.describe_sensors(robot)} read the simulated robot's "
              f"motion frame by frame (one frame late); `run` at {cosim.run_at_s(robot):g} s")
    if eeprom is not None:
        what = "its stored schedule" if store.stored_image(eeprom) is not None else "no stored schedule"
        print(f"  EEPROM: {args.eeprom} ({what}; read, left unchanged)")
    how = "by arc length" if room else "nearest point"
    if not rep["completed"]:
        print(f"  NOT COMPLETED ({rep['reason']}): driven {rep['driven_mm']:.0f} of {rep['planned_mm']:.0f} mm; the "
              "figures below are over the driven part only")
    print(f"  deviation from the planned path{'' if rep['completed'] else ' (driven part)'}: "
          f"max {rep['max_deviation_mm']:.3f} mm at "
          f"{tuple(rep['worst_point_mm'])}, RMS {rep['rms_deviation_mm']:.3f} mm ({how})")
    if room:
        c = result.driven.coverage
        print(f"  covered (the driven path's sweep): {rep['coverage_pct']:.2f} % of {c.free_mm2 / 1e6:.3f} m², "
              f"missed {c.missed.area / 1e6:.3f} m², collision {rep['collision_mm2']:.0f} mm², closest to a wall "
              f"or obstacle {c.min_clearance_mm:.1f} mm; {rep['cusps']} cusps")
        print(f"  the plan covers {sched.cover.coverage.coverage_pct:.2f} %")
    else:
        print(f"  departure from the ideal path:   max {rep['departure_mm']:.1f} mm")
    if robot.servo.deadband_us > 0:
        print(f"  servo deadband ({robot.servo.deadband_us:g} µs), open loop: the driven path "
              f"{rep['deadband_residual_mm']:.3f} mm from the same run without it at most (heading feedback, "
              "not open loop, takes that back)")
    print(f"  servo pulse error:               max {rep['max_servo_error_ticks']:.3f} ticks")
    print(f"  slip (forward-model residual):   max {rep['max_slip_mm_s']:.2f} mm/s")
    if "max_drift_mm" in rep:
        print(f"  drift from the robot file's robot: max {rep['max_drift_mm']:.1f} mm, at the end "
              f"{rep['end_drift_mm']:.1f} mm; driven {rep['driven_mm']:.0f} of {rep['planned_mm']:.0f} mm")
    if args.true_robot and "end_offset_mm" in rep:
        print(f"  end: {rep['end_offset_mm']:.1f} mm and {rep['end_heading_deg']:+.2f}° from the plan's end")
    for stop in rep["stops"]:
        cleared = "never cleared" if stop["cleared_t_s"] is None else f"cleared at {stop['cleared_t_s']:.3f} s"
        print(f"  obstacle at {stop['t_s']:.3f} s: motors off after {stop['latency_ms']:.2f} ms; {cleared}")
    if not rep["finished"]:
        path = result.path
        driven = float(np.sum(np.hypot(np.diff(path.x_mm), np.diff(path.y_mm))))
        held = [s_["t_s"] for s_ in rep["stops"] if s_["cleared_t_s"] is None]
        since = f"from {held[0]:.3f} s (scenario time) " if held else ""
        print(f"  NOT FINISHED: held by an obstacle {since}to the end of the simulation; "
              f"driven {driven:.0f} of {sched.plan.length_mm:.0f} mm of the schedule")
    if plot is not None:
        print(f"  plot: {plot}")
    return 0


def _path_typed(args) -> bool:
    """Some path option typed (its checks then run, as without --firmware)."""
    from ..plan.path_kinds import all_options
    return any(given(args, o.dest) for o in all_options())


def read_eeprom(path: str) -> bytes:
    """The EEPROM image a run starts with: an existing file of the chip's size."""
    try:
        data = inputs.read_bytes(path)
    except FileNotFoundError:
        raise UserError(f"--eeprom: not found (got {path!r}; expected an EEPROM image, e.g. saved by "
                        "`omnigen sim --pty --eeprom FILE`)") from None
    except OSError as e:
        raise UserError(f"--eeprom: cannot read {path} (got {e.strerror}; expected a readable file)") from None
    if len(data) != store.EEPROM_BYTES:
        raise UserError(f"--eeprom: not an EEPROM image (got {path!r}, {len(data)} bytes; expected a raw "
                        f"{store.EEPROM_BYTES}-byte image)")
    return data


def check_stored_schedule(path: str, eeprom: bytes, sched) -> None:
    """A stored schedule is what the firmware runs: the path options must be the ones it was
    made with, so that the run is measured against its plan."""
    stored = store.stored_image(eeprom)
    if stored is not None and stored != sched.image:
        raise UserError(f"--eeprom: {path} holds a stored schedule other than the path options' (got image CRC "
                        f"0x{image_crc(stored):04x}, the path's is 0x{image_crc(sched.image):04x}; "
                        "expected the path options the stored schedule was made with: the firmware runs it)")


FEED_POLL_S = 0.005     # a paced co-simulation polls the run's events this often (wall time)


def _pty_control(robot, elf, eeprom, adc, true, feed: bool = False, serve: bool = True) -> int:
    """`sim --pty --control`: the harness's control commands on this process's stdin, one JSON
    reply line each on stdout (EOF or `quit` ends the run), and one of its own: `pose`, the true
    robot's pose so far (the pins' record through the drive model of `true`), as a tape and a
    protractor would read it at the bench. SIGTERM and Ctrl-C end the run as `quit` does (the
    EEPROM saved). feed: the robot's sensors read `true` as the session goes (omnigen.run.cosim's
    Paced, from a thread); serve False (`--pty --true-robot` without --control): no stdin, only
    the pty's path printed, the run goes on until SIGTERM or Ctrl-C."""
    from ..run import cosim, sim
    from ..run.harness import Control, ControlError, adc_script

    def ended(signum, frame):
        # SIGTERM ends the run as `quit` does; the terminal closing (SIGHUP) too, its status
        # the shell's for a hangup
        raise SystemExit(0 if signum == signal.SIGTERM else 128 + signum)
    old = {s: signal.signal(s, ended) for s in (signal.SIGTERM, signal.SIGHUP)}   # before the harness
    try:
        with tempfile.TemporaryDirectory(prefix="omnigen-pty-") as tmp:
            extra = cosim.harness_args(robot)
            if adc:
                script = Path(tmp) / "adc.txt"
                script.write_text(adc_script(adc))
                extra += ["--adc-script", str(script)]
            paced = None
            ctl = Control(elf, robot=robot, eeprom=eeprom, pty=True, args=extra)
            lock, stop = threading.Lock(), threading.Event()
            try:
                if feed:
                    paced = cosim.Paced(ctl, robot, true)
                    feeder = threading.Thread(target=_feed, args=(paced, lock, stop), daemon=True)
                    feeder.start()
                tracker = sim.TruePose(robot, true)
                print(ctl.pty, flush=True)
                if not serve:
                    while True:
                        time.sleep(3600)
                print(json.dumps(ctl.hello), flush=True)
                # bytes that are not UTF-8 kept as they came (a strict locale's decoder raised on them)
                stdin = io.TextIOWrapper(sys.stdin.buffer, encoding="utf-8", errors="surrogateescape") \
                    if hasattr(sys.stdin, "buffer") else sys.stdin
                for raw in stdin:
                    line = raw.strip()
                    if not line:
                        continue
                    word = line.split()[0]
                    try:
                        with lock:
                            if not line.replace("\t", " ").isprintable():   # NUL, control or undecodable bytes
                                got = ascii(line.encode("utf-8", "surrogateescape"))[1:]
                                reply = json.dumps({"ok": False, "error": f"not a command line (got {got}: "
                                                    "control or undecodable bytes; expected printable text, e.g. "
                                                    "state)"})
                            elif word == "pose" and line == "pose":
                                reply = json.dumps({"ok": True, "cycle": ctl.state()["cycle"],
                                                    **tracker.pose(ctl.trace())})
                            elif word == "pose":
                                reply = json.dumps({"ok": False, "error": "pose: takes no argument"})
                            elif word == "events" and line == "events":
                                reply = json.dumps({"ok": True, "events": ctl.events()})
                            else:
                                reply = ctl.raw(line)
                                if '"unknown command' in reply:          # the harness's list, and this one
                                    reply = reply.replace(', quit)', ', quit, pose)')
                    except ControlError as e:
                        raise UserError(f"sim --pty --control: {e}") from None
                    print(reply, flush=True)
                    if line.split() == ["quit"]:    # `quit now` is refused, and the run goes on
                        break
            except KeyboardInterrupt:
                pass
            finally:
                stop.set()
                with lock:
                    ctl.close()
            return ctl.exit_status or 0
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def _feed(paced, lock, stop) -> None:
    """The paced co-simulation's loop (a thread): poll until stopped or the harness has gone. An
    error (an encoder the firmware cannot count) is one line on stderr and the sensors freeze."""
    from ..run.harness import ControlError
    while not stop.wait(FEED_POLL_S):
        with lock:
            if stop.is_set():
                return
            try:
                paced.poll()
            except ControlError:
                return
            except UserError as e:
                print(f"error: {e}", file=sys.stderr, flush=True)
                return


def _pty(robot, elf, eeprom=None, adc=()) -> int:
    """Hand over to the harness in pty mode: it prints the pty's path on its first line. A
    SIGTERM or Ctrl-C here is passed on, so the harness saves its EEPROM and exits too. `adc`:
    the battery's points at its ADC pin (t_s, channel, mV), the harness's clock."""
    from ..run.cosim import harness_args
    from ..run.harness import adc_script, harness_binary, part_args, pin_args
    cmd = [str(harness_binary()), "--elf", str(elf), *part_args(elf), "--pty", *pin_args(robot),
           *harness_args(robot)]
    if eeprom:
        cmd += ["--eeprom", str(eeprom)]
    with tempfile.TemporaryDirectory(prefix="omnigen-pty-") as tmp:
        if adc:
            script = Path(tmp) / "adc.txt"
            script.write_text(adc_script(adc))
            cmd += ["--adc-script", str(script)]
        sys.stdout.flush()
        proc = None
        caught = []

        def forward(signum, frame):
            if proc is None:            # before the harness started: passed on once it has
                caught.append(signum)
            else:
                proc.send_signal(signum)
            hung_up.extend([signum] if signum == signal.SIGHUP else [])
        # the handlers first: a SIGTERM right after the harness started would otherwise end
        # this process by default and leave the harness running, orphaned. The terminal closing
        # (SIGHUP) is passed on too: the harness saves its EEPROM as for SIGTERM
        hung_up: list[int] = []
        old = {s: signal.signal(s, forward) for s in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)}
        try:
            proc = subprocess.Popen(cmd)
            for signum in caught:
                proc.send_signal(signum)
            status = proc.wait()
            return 128 + signal.SIGHUP if hung_up and status == 0 else status
        finally:
            for s, handler in old.items():
                signal.signal(s, handler)
