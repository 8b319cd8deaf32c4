"""`omnigen schedule`: a path -> a fixed-point curvature schedule, replayed and measured.

    omnigen schedule [--robot FILE] [path options] [--planner track|clamp] [--speed-mm-s V]
                     [--tolerance-mm T] [--out DIR] [--plot FILE.png] [--json]

The path options (`add_path_args`, `path_from_args`, `schedule_from_args`) are shared with
`omnigen generate` and `omnigen sim`. Output paths are checked first; everything is computed
and rendered next; files are written last, so bad input leaves nothing behind.
"""
from __future__ import annotations

import argparse
import io
from dataclasses import replace

from ..errors import UserError
from ..generate import source_name_for

# The path sources, by argparse dest (one per run; the spiral by default).
SOURCES = ("spiral", "circle_mm", "line_mm", "figure8_mm", "lane_change_mm", "y", "x", "r", "csv")


def register(sub) -> None:
    from ..cli import add_robot_arg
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
    p.add_argument("--json", action="store_true", help="print the JSON report only (default: a text report)")
    p.set_defaults(func=run)


def add_path_args(parser: argparse.ArgumentParser) -> None:
    """The path and planning options, as one argument group. Lengths carry their unit in the
    name; the old spellings (--circle, --line, --figure8, --lane-change, --length) still work."""
    from ..cli import finite_float
    from ..schedule import DEFAULT_TOLERANCE_MM
    g = parser.add_argument_group(
        "path", "one path source (default: --spiral); negative values as --circle-mm -500 or "
                "--x-range -100:100")
    g.add_argument("--spiral", action="store_true",
                   help="Archimedean spiral from the origin outward, the paper's coverage run (the default path)")
    g.add_argument("--spacing-mm", type=finite_float, metavar="MM",
                   help="spiral: distance between turns (default: the robot's width over the wheels)")
    g.add_argument("--turns", type=finite_float, metavar="N", help="spiral: number of turns (default 5)")
    g.add_argument("--circle-mm", "--circle", type=finite_float, metavar="R",
                   help="one circle of signed radius R mm, > 0 turns left (default: none)")
    g.add_argument("--line-mm", "--line", type=finite_float, metavar="L",
                   help="a straight line of length L mm (default: none)")
    g.add_argument("--figure8-mm", "--figure8", type=finite_float, metavar="R",
                   help="two circles of radius R mm, left then right (default: none)")
    g.add_argument("--lane-change-mm", "--lane-change", type=finite_float, metavar="OFFSET",
                   help="a smooth lateral offset of OFFSET mm (> 0 to the left) over --length-mm (default: none)")
    g.add_argument("--length-mm", "--length", type=finite_float, metavar="L",
                   help="lane change: its length along x in mm (no default: required with --lane-change-mm)")
    g.add_argument("--y", metavar="EXPR",
                   help="y = f(x) with --x-range (the paper's form), or y(t) with --x; mm (default: none)")
    g.add_argument("--x-range", metavar="A:B",
                   help="--y f(x): x from A to B mm, driven towards +x (no default: required with --y)")
    g.add_argument("--x", metavar="EXPR", help="parametric x(t) in mm, with --y EXPR in t and --t-range (default: none)")
    g.add_argument("--t-range", metavar="A:B", help="parametric: t from A to B (no default: required with --x)")
    g.add_argument("--r", metavar="EXPR", help="polar r(theta) in mm, with --theta-range (default: none)")
    g.add_argument("--theta-range", metavar="A:B",
                   help="polar: theta from A to B radians, pi allowed (no default: required with --r)")
    g.add_argument("--csv", metavar="FILE",
                   help="waypoints x_mm,y_mm joined by a cubic smoothing spline (default: none)")
    g.add_argument("--smoothing-mm", type=finite_float, metavar="MM",
                   help="CSV: allowed RMS distance from the waypoints (default 0: through every one)")
    g.add_argument("--planner", choices=("track", "clamp"), default="track",
                   help="track (the default): a curvature-limited follower that rejoins the ideal path; "
                        "clamp: the paper's rule (radius_min / straight), open loop")
    g.add_argument("--speed-mm-s", type=finite_float, metavar="V",
                   help="cruise speed in mm/s (default and maximum: the robot's drive.max_speed_mm_s)")
    g.add_argument("--tolerance-mm", type=finite_float, default=None, metavar="T",
                   help="largest distance of the replayed schedule from the planned path "
                        f"(default {DEFAULT_TOLERANCE_MM:g} mm)")
    g.add_argument("--max-departure-mm", type=finite_float, default=None, metavar="D",
                   help="refuse a plan further than D mm from the path anywhere (default: none; a plan more "
                        "than 1 mm off is a warning)")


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
    from .. import kinematics, paths
    from ..cli import option_name, options_for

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
        else:
            path = paths.waypoints(args.csv, args.smoothing_mm if args.smoothing_mm is not None else 0.0)
    return replace(path, option=src)       # later messages (the schedule's) name the option


def schedule_options(args) -> dict:
    """Keyword arguments of schedule.schedule_for from the options."""
    from ..schedule import DEFAULT_TOLERANCE_MM
    return {"planner": args.planner, "speed_mm_s": args.speed_mm_s,
            "tolerance_mm": DEFAULT_TOLERANCE_MM if args.tolerance_mm is None else args.tolerance_mm}


def schedule_from_args(args, robot):
    """path_from_args + schedule_for: what `schedule`, `generate` and `sim` call. A path
    shorter than the robot, or a plan more than 1 mm off the path, is one warning line on
    stderr; a plan further off than --max-departure-mm an error."""
    import sys

    from ..cli import options_for
    from ..schedule import departure_note, scale_note, schedule_for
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
    import sys

    from ..schedule import size_notes
    warnings, error = size_notes(sched.image)
    if error:
        raise UserError(f"{sched.path.option}: {error} (expected a shorter or simpler path, or a larger "
                        "--tolerance-mm)")
    for w in warnings:
        print(f"warning: {sched.path.option}: {w}", file=sys.stderr)


# ---- plot ---------------------------------------------------------------------------------------
def plot_png(sched) -> bytes:
    """The analogue of the paper's Fig. 7: ideal vs scheduled path, infeasible stretches marked,
    and curvature along the path below. Legends sit below their axes, off the data, and name
    every colour drawn."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Patch

    from .. import planner as planner_mod
    from ..schedule import GRID_MM

    pl, path, rep = sched.plan, sched.path, sched.replay
    rpt = sched.report()
    fig, (ax, axk) = plt.subplots(2, 1, figsize=(8.5, 12), gridspec_kw={"height_ratios": [2.2, 1]})
    ax.plot(path.x_mm, path.y_mm, color="0.55", lw=1.0, label="ideal path")
    over_k, over_rate, _ = planner_mod.infeasible_masks(path, pl.limits)
    kinds = ((over_k, "tab:red", "infeasible: curvature beyond 1/radius_min"),
             (over_rate, "tab:orange", "infeasible: curvature rate beyond the servo slew"))
    for mask, colour, label in kinds:
        for n, (a, b) in enumerate(planner_mod._runs(mask)):
            ax.plot(path.x_mm[a:b + 1], path.y_mm[a:b + 1], color=colour, lw=3.0, alpha=0.6,
                    label=label if n == 0 else None)
            if path.s_mm[b] - path.s_mm[a] < 0.01 * path.length_mm:    # too short to see: ringed
                m = (a + b) // 2
                ax.plot(path.x_mm[m], path.y_mm[m], "o", ms=9, mfc="none", mec=colour, mew=1.5)
    ax.plot(rep.x_mm, rep.y_mm, color="tab:blue", lw=1.0, label=f"scheduled ({pl.planner}), bit-exact replay")
    ax.plot(rep.x_mm[0], rep.y_mm[0], "ko", ms=4, label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.07), ncol=2, fontsize=8, frameon=False)
    ax.set_title(f"{path.description}\nplanner {pl.planner}: departure {rpt['departure_mm']:.1f} mm, "
                 f"deviation max {rpt['max_deviation_mm']:.3f} mm (RMS {rpt['rms_deviation_mm']:.3f}); "
                 f"{rpt['segments']} segments, {rpt['bytes']} bytes", fontsize=9)

    kmax = pl.limits.kappa_max_per_mm
    ideal_k = np.interp(pl.ideal_s_mm, path.s_mm, path.kappa_per_mm)
    axk.plot(pl.s_mm, ideal_k * 1000, color="0.55", lw=1.0, label="ideal (at the tracked point)")
    axk.plot(pl.s_mm, pl.kappa_per_mm * 1000, color="tab:green", lw=2.5, alpha=0.5, label="planned")
    s_tick = np.concatenate([[0], np.cumsum(rep.ds_q16)])[:-1] / 65536.0
    axk.step(s_tick, rep.kappa_q32 / 2**32 * 1000, where="post", color="tab:blue", lw=0.8,
             label="schedule, per tick")
    for sgn in (1, -1):
        axk.axhline(sgn * kmax * 1000, color="tab:red", ls="--", lw=0.8,
                    label="±1/radius_min" if sgn > 0 else None)
    shaded = set()
    for st in pl.stretches:
        lo = np.searchsorted(pl.ideal_s_mm, st.start_mm)
        hi = np.searchsorted(pl.ideal_s_mm, st.start_mm + st.length_mm)
        colour = "tab:red" if st.kind == "curvature" else "tab:orange"
        a, b = pl.s_mm[min(lo, len(pl.s_mm) - 1)], pl.s_mm[min(hi, len(pl.s_mm) - 1)]
        axk.axvspan(a, b, color=colour, alpha=0.12)
        if b - a < 0.005 * pl.length_mm:            # too narrow to see: a line as well
            axk.axvline((a + b) / 2, color=colour, alpha=0.5, lw=1.5)
        shaded.add(st.kind)
    handles, labels = axk.get_legend_handles_labels()
    for kind, colour in (("curvature", "tab:red"), ("curvature rate", "tab:orange")):
        if kind in shaded:
            handles.append(Patch(color=colour, alpha=0.12))
            labels.append(f"infeasible stretch: {kind}")
    span = max(1.5 * kmax, 1.1 * float(np.max(np.abs(pl.kappa_per_mm))))
    axk.set_ylim(-span * 1000, span * 1000)
    axk.set_xlim(0, max(pl.length_mm, GRID_MM))
    axk.set_xlabel("s along the schedule (mm)")
    axk.set_ylabel("curvature (1/m)")
    axk.grid(alpha=0.3)
    axk.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=3, fontsize=8,
               frameon=False)
    axk.set_title(f"curvature along the path: ±1/radius_min = ±{kmax * 1000:.3f} /m (dashed)", fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


# ---- the command --------------------------------------------------------------------------------
def _text_report(sched, written) -> str:
    from ..schedule import TICK_HZ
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


def run(args) -> int:
    from ..cli import check_out_dir, check_out_file, load_robot, print_json, write_outputs
    from ..schedule import render_schedule

    out = check_out_dir(args, "out")                    # before any work: a bad name costs nothing
    plot = check_out_file(args, "plot", ".png", created=out)
    robot = load_robot(args)
    sched = schedule_from_args(args, robot)
    check_image_size(sched)
    outputs = []
    if out is not None:
        outputs.append(("out", out, render_schedule(sched, source_name_for(args.robot)), True))
    if plot is not None:
        outputs.append(("plot", plot.parent, {plot.name: plot_png(sched)}, False))
    written = write_outputs(args, outputs) if outputs else []
    if args.json:
        print_json(sched.report())
    else:
        print(_text_report(sched, written))
    return 0
