"""`omnigen schedule`: a path -> a fixed-point curvature schedule, replayed and measured.

    omnigen schedule [--robot FILE] [path options] [--planner track|clamp] [--speed-mm-s V]
                     [--tolerance-mm T] [--out DIR] [--plot FILE.png] [--json]

The path options (`add_path_args`, `path_from_args`, `schedule_from_args`) are shared with
`omnigen generate` and `omnigen sim`. Output paths are checked first; everything is computed
and rendered next; files are written last, so bad input leaves nothing behind.
"""
from __future__ import annotations

import argparse
import hashlib
import sys
from dataclasses import replace
from pathlib import Path

from ..generator_defaults import DEFAULT_TOLERANCE_MM
from ..errors import UserError
from ..target import TICK_HZ
from .args import (
    add_robot_arg,
    check_out_dir,
    check_out_file,
    finite_float,
    given,
    load_robot,
    option_name,
    options_for,
    print_json,
    write_outputs,
)

# The path sources, by argparse dest (one per run; the spiral by default). A room is a source too:
# its coverage plan is the path (omnigen.plan.cover_schedule).
SOURCES = ("spiral", "circle_mm", "line_mm", "figure8_mm", "lane_change_mm", "y", "x", "r", "csv")
ROOM_SOURCES = ("room_mm", "room")


def register(sub) -> None:
    p = sub.add_parser("schedule", help="path -> fixed-point curvature schedule (schedule.h/.c/.bin)",
                       description="Plan a path for the robot, fit a fixed-point curvature schedule, replay it "
                                   "bit-exactly and report the deviation. Default path: the paper's spiral.")
    add_robot_arg(p)
    add_path_args(p)
    p.add_argument("--out", metavar="DIR",
                   help="write schedule.h, schedule.c and schedule.bin into DIR (created if its parent exists; "
                        "default: write nothing)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="plot ideal vs scheduled path and curvature along it, as PNG (default: no plot)")
    p.add_argument("--export", metavar="FILE.csv|FILE.geojson",
                   help="write the planned poses every 10 mm (s_mm, x_mm, y_mm, heading_deg, kappa_per_mm, "
                        "speed_mm_s, t_s) as CSV or GeoJSON in mm (default: none)")
    p.add_argument("--json", action="store_true", help="print the JSON report only (default: a text report)")
    p.set_defaults(func=run)


def add_path_args(parser: argparse.ArgumentParser) -> None:
    """The path and planning options, as one argument group. Lengths carry their unit in the
    name; the old spellings (--circle, --line, --figure8, --lane-change, --length) still work."""
    g = parser.add_argument_group(
        "path", "one path source (default: --spiral); negative values as --circle-mm -500 or "
                "--x-range -100:100")
    dests = []

    def add(*names, **kwargs):
        dests.append(g.add_argument(*names, **kwargs).dest)
    add("--spiral", action="store_true",
                   help="Archimedean spiral from the origin outward, the paper's coverage run (the default path)")
    add("--spacing-mm", type=finite_float, metavar="MM",
                   help="spiral: distance between turns (default: the robot's width over the wheels)")
    add("--turns", type=finite_float, metavar="N", help="spiral: number of turns (default 5)")
    add("--circle-mm", "--circle", type=finite_float, metavar="R",
                   help="one circle of signed radius R mm, > 0 turns left (default: none)")
    add("--line-mm", "--line", type=finite_float, metavar="L",
                   help="a straight line of length L mm (default: none)")
    add("--figure8-mm", "--figure8", type=finite_float, metavar="R",
                   help="two circles of radius R mm, left then right (default: none)")
    add("--lane-change-mm", "--lane-change", type=finite_float, metavar="OFFSET",
                   help="a smooth lateral offset of OFFSET mm (> 0 to the left) over --length-mm (default: none)")
    add("--length-mm", "--length", type=finite_float, metavar="L",
                   help="lane change: its length along x in mm (no default: required with --lane-change-mm)")
    add("--y", metavar="EXPR",
                   help="y = f(x) with --x-range (the paper's form), or y(t) with --x; mm (default: none)")
    add("--x-range", metavar="A:B",
                   help="--y f(x): x from A to B mm, driven towards +x (no default: required with --y)")
    add("--x", metavar="EXPR", help="parametric x(t) in mm, with --y EXPR in t and --t-range (default: none)")
    add("--t-range", metavar="A:B", help="parametric: t from A to B (no default: required with --x)")
    add("--r", metavar="EXPR", help="polar r(theta) in mm, with --theta-range (default: none)")
    add("--theta-range", metavar="A:B",
                   help="polar: theta from A to B radians, pi allowed (no default: required with --r)")
    add("--csv", metavar="FILE",
                   help="waypoints x_mm,y_mm joined by a cubic smoothing spline (default: none)")
    add("--smoothing-mm", type=finite_float, metavar="MM",
                   help="CSV: allowed RMS distance from the waypoints (default 0: through every one)")
    add("--corners", choices=("spline", "fillet", "clothoid"),
        help="CSV: spline (the default) joins the waypoints by a smooth spline; fillet: straight legs, "
             "each corner a circular arc of --corner-radius-mm; clothoid: straight legs, each corner two "
             "clothoids reaching 1/R at its middle (the curvature continuous)")
    add("--corner-radius-mm", type=finite_float, metavar="R",
        help="CSV with --corners fillet or clothoid: the corners' radius, at least the robot's radius_min "
             "(default: "
             "radius_min + 1 %%, rounded up to the mm)")
    add("--room-mm", metavar="WxH",
                   help="cover a W x H mm rectangular room, corners (0, 0) and (W, H) (default: none)")
    add("--room", metavar="FILE",
                   help="cover a room: a GeoJSON polygon in mm, its holes (or further polygons) furniture "
                        "(default: none)")
    add("--coverage", choices=("spiral", "rows", "crab-rows", "best"),
                   help="with a room: the coverage strategy; best: the highest coverage without collision "
                        "(default best)")
    add("--compact", choices=("auto", "always", "never"),
        help="with a room: a cell's alike rows as REPEAT records (schedule format 3) where the replay stays "
             "within 2 mm of the plain image's distance from the plan; auto (the default): only when every "
             "segment written out (format 2) would not fit the EEPROM's schedule area")
    add("--reverse", action="store_true",
        help="drive the path the other way, from its end to its start (default: from its start)")
    add("--planner", choices=("track", "clamp"), default="track",
                   help="track (the default): a curvature-limited follower that rejoins the ideal path; "
                        "clamp: the paper's rule (radius_min / straight), open loop")
    add("--speed-mm-s", type=finite_float, metavar="V",
                   help="cruise speed in mm/s (default and maximum: the robot's drive.max_speed_mm_s)")
    add("--tolerance-mm", type=finite_float, default=None, metavar="T",
                   help="largest distance of the replayed schedule from the planned path "
                        f"(default {DEFAULT_TOLERANCE_MM:g} mm)")
    add("--max-departure-mm", type=finite_float, default=None, metavar="D",
        help="refuse a plan further than D mm from the path anywhere (default: none; a plan more "
             "than 1 mm off is a warning)")
    parser.set_defaults(path_dests=tuple(dests))


def path_options(args) -> dict:
    """The path and planning options given, by dest (what a generated directory records); a
    CSV's content hash beside its name, so an edited file regenerates."""
    given = {d: getattr(args, d) for d in getattr(args, "path_dests", ()) if _given(args, d)}
    if "csv" in given:
        try:
            given["csv_sha256"] = hashlib.sha256(Path(args.csv).read_bytes()).hexdigest()
        except OSError:
            pass                # path_from_args names the file and its problem
    return given


def _given(args, dest: str) -> bool:
    value = getattr(args, dest, None)
    return value is not None and value is not False      # 0 is a given (bad) value


# Per source: its library function's parameters -> the options' dests.
_SOURCE_PARAMS = {
    "spiral": {"spacing_mm": "spacing_mm", "turns": "turns"},
    "circle_mm": {"radius_mm": "circle_mm"},
    "line_mm": {"length_mm": "line_mm"},
    "figure8_mm": {"radius_mm": "figure8_mm"},
    "lane_change_mm": {"offset_mm": "lane_change_mm", "length_mm": "length_mm"},
    "y": {"y_expr": "y", "x_range": "x_range"},
    "x": {"x_expr": "x", "y_expr": "y", "t_range": "t_range"},
    "r": {"r_expr": "r", "theta_range": "theta_range"},
    "csv": {"csv_file": "csv", "smoothing_mm": "smoothing_mm"},
}


def path_from_args(args, robot):
    """The Path the options describe (UserError naming the option as typed on bad input)."""

    from ..model import kinematics      # numpy and scipy: the commands', not the parser's
    from ..plan import paths
    opt = lambda dest: option_name(args, dest)      # noqa: E731
    given = {dest for dest in SOURCES if _given(args, dest)}
    if "x" in given:
        given.discard("y")          # --x and --y together: one parametric source
    spiral_opts = [d for d in ("spacing_mm", "turns") if _given(args, d)]
    if spiral_opts and not given:
        given = {"spiral"}
    if len(given) > 1:
        a, b = sorted(given, key=SOURCES.index)[:2]
        raise UserError(f"{opt(b)}: conflicts with {opt(a)} (got two path sources; expected one)")
    source = next(iter(given)) if given else "spiral"
    src = "--x/--y" if source == "x" else opt(source)

    def stray(dest: str, needs: str):
        if _given(args, dest):
            raise UserError(f"{opt(dest)}: only applies to {needs} (got it with {src}; expected it with {needs})")

    if source != "spiral":
        for d in spiral_opts:
            stray(d, "--spiral")
    if source != "lane_change_mm":
        stray("length_mm", opt("lane_change_mm"))
    if source != "y":
        stray("x_range", "--y EXPR in x")
    if source != "x":
        stray("t_range", "--x EXPR --y EXPR")
    if source != "r":
        stray("theta_range", "--r")
    if source != "csv":
        stray("smoothing_mm", "--csv")
        stray("corners", "--csv")
    if getattr(args, "corners", None) not in ("fillet", "clothoid"):
        stray("corner_radius_mm", "--csv --corners fillet|clothoid")
    if getattr(args, "corners", None) in ("fillet", "clothoid"):
        stray("smoothing_mm", "--corners spline")

    def need(dest: str):
        value = getattr(args, dest)
        if value is None:
            raise UserError(f"{opt(dest)}: missing (got {src} without it; expected {src} ... {opt(dest)} ...)")
        return value

    with options_for(args, **_SOURCE_PARAMS[source]):
        if source == "spiral":
            spacing = args.spacing_mm if args.spacing_mm is not None else \
                kinematics.width_over_wheels_mm(robot.geometry)
            path = paths.spiral(spacing, args.turns if args.turns is not None else 5.0)
        elif source == "circle_mm":
            path = paths.circle(args.circle_mm)
        elif source == "line_mm":
            path = paths.line(args.line_mm)
        elif source == "figure8_mm":
            path = paths.figure8(args.figure8_mm)
        elif source == "lane_change_mm":
            path = paths.lane_change(args.lane_change_mm, need("length_mm"))
        elif source == "y":
            path = paths.explicit(args.y, need("x_range"))
        elif source == "x":
            path = paths.parametric(args.x, need("y"), need("t_range"))
        elif source == "r":
            path = paths.polar(args.r, need("theta_range"))
        elif getattr(args, "corners", None) in ("fillet", "clothoid"):
            path = _fillet_path(args, robot)
        else:
            path = paths.waypoints(args.csv, args.smoothing_mm if args.smoothing_mm is not None else 0.0)
    if getattr(args, "reverse", False):
        path = paths.reverse(path)
    return replace(path, option=src)       # later messages (the schedule's) name the option


# the default fillet: 1 % wider than radius_min (the planner keeps its curvature a few servo
# ticks inside 1/radius_min), rounded up to the mm
FILLET_MARGIN = 1.01


def _fillet_path(args, robot):
    """--csv FILE --corners fillet|clothoid [--corner-radius-mm R]: R at least radius_min (the
    robot cannot turn tighter; a corner it cannot follow would be a departure, not a corner)."""
    import math

    from ..plan import paths
    from ..plan.tables import steering_radius_min_mm
    rmin = steering_radius_min_mm(robot)
    radius = args.corner_radius_mm if args.corner_radius_mm is not None else float(math.ceil(rmin * FILLET_MARGIN))
    if radius < rmin * (1 - 1e-12):
        raise UserError(f"{option_name(args, 'corner_radius_mm')}: tighter than the robot can turn (got {radius:g}; "
                        f"expected >= radius_min {rmin:.2f} mm for robot {robot.name})")
    with options_for(args, radius_mm="corner_radius_mm", csv_file="csv"):
        return paths.fillet_waypoints(args.csv, radius, clothoid=args.corners == "clothoid")


def schedule_options(args) -> dict:
    """Keyword arguments of schedule.schedule_for from the options."""
    return {"planner": args.planner, "speed_mm_s": args.speed_mm_s,
            "tolerance_mm": DEFAULT_TOLERANCE_MM if args.tolerance_mm is None else args.tolerance_mm}


def room_from_args(args):
    """The room of --room-mm or --room (None without either); a room is the only path source."""
    from ..plan.room import load_room, parse_room_mm
    rooms = [d for d in ROOM_SOURCES if _given(args, d)]
    if not rooms:
        if _given(args, "coverage"):
            raise UserError(f"{option_name(args, 'coverage')}: only applies to a room (got it without one; "
                            "expected --room-mm WxH or --room FILE)")
        return None
    src = option_name(args, rooms[0])
    others = [d for d in (*ROOM_SOURCES, *SOURCES, "spacing_mm", "turns", "length_mm", "x_range", "t_range",
                          "theta_range", "smoothing_mm", "reverse", "corners", "corner_radius_mm") if d != rooms[0] and _given(args, d)]
    if others:
        raise UserError(f"{option_name(args, others[0])}: conflicts with {src} (got a room and another path "
                        "option; expected one path source)")
    if given(args, "planner"):
        raise UserError(f"{option_name(args, 'planner')}: does not apply to a room (got it with {src}; a room's "
                        "spiral is planned with track, its rows are legs)")
    if rooms[0] == "room_mm":
        return parse_room_mm(args.room_mm, src)
    return load_room(args.room)


def schedule_from_args(args, robot):
    """path_from_args + schedule_for, or a room's coverage schedule: what `schedule`, `generate`
    and `sim` call. A path shorter than the robot, or a plan more than 1 mm off the path, is one
    warning line on stderr; a plan further off than --max-departure-mm an error."""
    from ..plan.schedule import departure_note, scale_note, schedule_for
    room = room_from_args(args)
    if room is not None:
        return cover_schedule_from_args(args, robot, room)
    limit = getattr(args, "max_departure_mm", None)
    if limit is not None and not limit >= 0:
        raise UserError(f"--max-departure-mm: not a distance (got {limit:g}; expected >= 0 mm)")
    path = path_from_args(args, robot)
    with options_for(args, planner="planner", speed_mm_s="speed_mm_s", tolerance_mm="tolerance_mm"):
        sched = schedule_for(robot, path, **schedule_options(args))
    note = scale_note(robot, path)
    if note:
        print(f"warning: {path.option}: {note}", file=sys.stderr)
    mm, s, x, y = sched.departure_at()
    if limit is not None and mm > limit:
        raise UserError(f"--max-departure-mm: the plan is {mm:.1f} mm off the path at s = {s:.0f} mm "
                        f"(x {x:.1f}, y {y:.1f} mm) (got --max-departure-mm {limit:g}; expected a path the robot "
                        f"follows within it, or a larger --max-departure-mm)")
    note = departure_note(sched)
    if note:
        print(f"warning: {path.option}: {note}", file=sys.stderr)
    return sched


def check_image_size(sched) -> None:
    """The image against the EEPROM area and the flash: warning lines on stderr, or UserError."""
    from ..plan.schedule import size_notes
    warnings, error = size_notes(sched.image)
    if error:
        raise UserError(f"{sched.path.option}: {error} (expected a shorter or simpler path, or a larger "
                        "--tolerance-mm)")
    for w in warnings:
        print(f"warning: {sched.path.option}: {w}", file=sys.stderr)


def cover_schedule_from_args(args, robot, room):
    """The room's coverage plan (--coverage, default best) as a schedule; a plan that would
    touch a wall or an obstacle is refused."""
    from ..plan.cover_schedule import cover_schedule_for
    strategy = args.coverage or "best"
    with options_for(args, speed_mm_s="speed_mm_s", tolerance_mm="tolerance_mm"):
        cs = cover_schedule_for(robot, room, strategy, args.speed_mm_s, args.tolerance_mm,
                                compact=getattr(args, "compact", None) or "auto")
    c = cs.cover.coverage
    if c.collision_mm2 > 1e-6 or c.clearance_violation_mm2 > 1e-6:
        raise UserError(f"--coverage {strategy}: the plan for {room.name} touches a wall or an obstacle (got "
                        f"{c.collision_mm2:.0f} mm² of the footprint outside the free area, "
                        f"{c.clearance_violation_mm2:.0f} mm² within the clearance; expected none: try "
                        "--coverage best)")
    return cs


def _text_report(sched, written) -> str:
    r = sched.report()
    pl = sched.plan
    lines = [f"path: {sched.path.description} ({sched.path.length_mm:.1f} mm)",
             f"planner {r['planner']}: {r['segments']} segments, {r['bytes']} bytes, {r['length_mm']:.1f} mm, "
             f"{r['duration_s']:.2f} s at up to {sched.speed_mm_s:g} mm/s",
             f"replay (bit-exact): max deviation {r['max_deviation_mm']:.4f} mm, RMS {r['rms_deviation_mm']:.4f} mm "
             f"from the planned path",
             f"departure from the ideal path: {r['departure_mm']:.1f} mm; infeasible: {r['infeasible_mm']:.1f} mm",
             f"fit: {r['segments']} segments; n_min {r['n_min']} (the fewest any fit within the curvature tolerance "
             f"of half a servo PWM tick has)" + (f"; refitted {r['refits']} times where the replay strayed"
                                                  if r["refits"] else "")]
    if pl.planner == "clamp" and r["max_deviation_mm"] > sched.tolerance_mm:
        lines.append(f"  the clamp planner's curvature steps cannot be sampled at {TICK_HZ} Hz: its replay is "
                     f"{r['max_deviation_mm']:.3f} mm from its plan, beyond --tolerance-mm {sched.tolerance_mm:g} "
                     "(reported, not bounded; the track planner's is within it)")
    for rj in pl.rejoins:
        st = rj.stretch
        where = f"{st.kind} at {st.start_mm:.1f} mm for {st.length_mm:.1f} mm ({_peak_and_limit(st)})"
        if rj.at_mm is None:
            lines.append(f"  {where}: never back within 1 mm of the ideal path")
        else:
            lines.append(f"  {where}: back within 1 mm of the ideal path {rj.after_mm:.1f} mm after it "
                         f"(at {rj.ideal_at_mm:.1f} mm of the ideal path)")
    lines += [f"wrote {p}" for p in written]
    return "\n".join(lines)


def _peak_and_limit(stretch) -> str:
    """A stretch's peak and limit in 1/m (curvature) or 1/m² (its rate along the path)."""
    if stretch.kind == "curvature":
        return (f"peak {stretch.peak * 1000:.4g} /m, limit {stretch.limit * 1000:.4g} /m = "
                f"radius {1 / stretch.limit:.1f} mm")
    return f"peak {stretch.peak * 1e6:.4g} /m², limit {stretch.limit * 1e6:.4g} /m²"


def _reach_lines(r) -> list[str]:
    """What the strategy can reach, and where it cannot and why (largest parts first)."""
    if "reachable_pct" not in r:
        return []
    lines = [f"reachable: {r['reachable_pct']:.2f} % of the free floor, the plan covers "
             f"{r['coverage_of_reachable_pct']:.2f} % of it"]
    for u in r["unreachable"][:5]:
        b = u["bounds_mm"]
        lines.append(f"  not reachable: {u['area_mm2'] / 1e6:.4f} m² in ({b[0]:.0f}, {b[1]:.0f})-({b[2]:.0f}, "
                     f"{b[3]:.0f}) mm: {u['reason']}")
    if len(r["unreachable"]) > 5:
        lines.append(f"  ... and {len(r['unreachable']) - 5} smaller parts")
    return lines


def _room_report(cs, written) -> str:
    """The text report of a room's coverage schedule."""
    from ..twin.store import AREA_BYTES
    r, c, room = cs.report(), cs.cover.coverage, cs.room
    fits = (f"fits the EEPROM's {AREA_BYTES}-byte schedule area" if r["bytes"] <= AREA_BYTES else
            f"more than the EEPROM's {AREA_BYTES}-byte schedule area: build it in (omnigen generate)")
    how = ("replay (bit-exact, the cusps' swings included)" if cs.base is None else "replay (bit-exact)")
    lines = [f"room: {room.name}, free area {c.free_mm2 / 1e6:.3f} m²" +
             (f", {len(room.obstacles)} obstacle(s)" if room.obstacles else ""),
             f"strategy {r['strategy']}: {cs.path.description}",
             f"plan: covers {r['coverage_pct']:.2f} % ({c.covered_mm2 / 1e6:.3f} m²), missed "
             f"{c.missed.area / 1e6:.3f} m², collision {r['collision_mm2']:.0f} mm², closest to a wall or "
             f"obstacle {c.min_clearance_mm:.1f} mm",
             *_reach_lines(r),
             f"schedule: {r['segments']} segments" +
             (f" in {r['records']} records ({r['repeats']} REPEAT, format 3)" if r.get("repeats") else "") +
             f", {r['bytes']} bytes ({fits}), {r['length_mm'] / 1000:.2f} m, "
             f"{r['duration_s']:.1f} s at up to {cs.speed_mm_s:g} mm/s, {r['cusps']} cusps",
             f"{how}: max deviation {r['max_deviation_mm']:.4f} mm, RMS {r['rms_deviation_mm']:.4f} mm from the plan, "
             "by arc length"]
    return "\n".join(lines + [f"wrote {p}" for p in written])


def _check_export(args, out):
    """--export FILE.csv or FILE.geojson, checked as any output file before the work."""
    value = getattr(args, "export", None)
    if value is None:
        return None
    suffix = Path(value).suffix.lower()
    if suffix not in (".csv", ".geojson"):
        raise UserError(f"{option_name(args, 'export')}: not a CSV or GeoJSON file name (got {value!r}; expected "
                        "FILE.csv or FILE.geojson)")
    return check_out_file(args, "export", suffix, created=out)


def run(args) -> int:

    from ..gen import plotting
    from ..plan.cover_schedule import CoverSchedule
    from ..gen.generate import source_name_for
    from ..plan.schedule import export_text, render_schedule
    out = check_out_dir(args, "out")                    # before any work: a bad name costs nothing
    plot = check_out_file(args, "plot", ".png", created=out)
    export = _check_export(args, out)
    robot = load_robot(args)
    sched = schedule_from_args(args, robot)
    room = isinstance(sched, CoverSchedule)
    check_image_size(sched)
    outputs = []
    if out is not None:
        outputs.append(("out", out, render_schedule(sched, source_name_for(args.robot)), True))
    if plot is not None:
        outputs.append(("plot", plot.parent, {plot.name: plotting.room_schedule_png(sched) if room else plotting.schedule_png(sched)}, False))
    if export is not None:
        if room:
            raise UserError(f"{option_name(args, 'export')}: does not apply to a room (got it with a room; expected "
                            "a path source)")
        outputs.append(("export", export.parent, {export.name: export_text(sched, export.suffix.lower())}, False))
    written = write_outputs(args, outputs) if outputs else []
    if args.json:
        print_json(sched.report())
    else:
        print(_room_report(sched, written) if room else _text_report(sched, written))
    return 0
