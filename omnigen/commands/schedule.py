"""`omnigen schedule`: a path -> a fixed-point curvature schedule, replayed and measured.

    omnigen schedule [--robot FILE] [path options] [--planner track|clamp] [--speed-mm-s V]
                     [--tolerance-mm T] [--out DIR] [--plot FILE.png] [--json]

The path options (`add_path_args`, `path_from_args`, `schedule_from_args`) are shared with
`omnigen generate` and `omnigen sim`. Everything is computed and rendered first; files are
written last, so bad input leaves nothing behind.
"""
from __future__ import annotations

import argparse
import io
from pathlib import Path as FsPath

from ..errors import UserError
from ..generate import source_name_for

SOURCES = ("--spiral", "--circle", "--line", "--figure8", "--lane-change", "--y", "--x", "--r", "--csv")


def register(sub) -> None:
    from ..cli import add_robot_arg
    p = sub.add_parser("schedule", help="path -> fixed-point curvature schedule (schedule.h/.c/.bin)",
                       description="Plan a path for the robot, fit a fixed-point curvature schedule, replay it "
                                   "bit-exactly and report the deviation. Default path: the paper's spiral.")
    add_robot_arg(p)
    add_path_args(p)
    p.add_argument("--out", metavar="DIR", help="write schedule.h, schedule.c and schedule.bin into DIR")
    p.add_argument("--plot", metavar="FILE.png", help="plot ideal vs scheduled path and kappa(s) (PNG)")
    p.add_argument("--json", action="store_true", help="print the JSON report only")
    p.set_defaults(func=run)


def add_path_args(parser: argparse.ArgumentParser) -> None:
    """The path and planning options, as one argument group."""
    from ..cli import finite_float
    g = parser.add_argument_group(
        "path", "one path source (default: --spiral); lengths in mm; a range with a negative start "
                "as --x-range=-100:100")
    g.add_argument("--spiral", action="store_true",
                   help="Archimedean spiral from the origin outward (the paper's coverage run)")
    g.add_argument("--spacing-mm", type=finite_float, metavar="MM",
                   help="spiral: distance between turns (default: the robot's width over the wheels)")
    g.add_argument("--turns", type=finite_float, metavar="N", help="spiral: number of turns (default 5)")
    g.add_argument("--circle", type=finite_float, metavar="R", help="one circle of signed radius R (> 0 turns left)")
    g.add_argument("--line", type=finite_float, metavar="L", help="a straight line of length L")
    g.add_argument("--figure8", type=finite_float, metavar="R", help="two circles of radius R, left then right")
    g.add_argument("--lane-change", type=finite_float, metavar="OFFSET",
                   help="a smooth lateral offset (> 0 to the left) over --length")
    g.add_argument("--length", type=finite_float, metavar="L", help="lane change: its length along x")
    g.add_argument("--y", metavar="EXPR", help="y = f(x) with --x-range (the paper's form), or y(t) with --x")
    g.add_argument("--x-range", metavar="A:B", help="--y f(x): x from A to B, driven towards +x")
    g.add_argument("--x", metavar="EXPR", help="parametric x(t), with --y EXPR in t and --t-range")
    g.add_argument("--t-range", metavar="A:B", help="parametric: t from A to B")
    g.add_argument("--r", metavar="EXPR", help="polar r(theta), with --theta-range")
    g.add_argument("--theta-range", metavar="A:B", help="polar: theta from A to B (radians; pi allowed)")
    g.add_argument("--csv", metavar="FILE", help="waypoints x_mm,y_mm joined by a cubic smoothing spline")
    g.add_argument("--smoothing-mm", type=finite_float, metavar="MM",
                   help="CSV: allowed RMS distance from the waypoints (default 0: through every one)")
    g.add_argument("--planner", choices=("track", "clamp"), default="track",
                   help="track (default): a curvature-limited follower that rejoins the ideal path; "
                        "clamp: the paper's rule (radius_min / straight), open loop")
    g.add_argument("--speed-mm-s", type=finite_float, metavar="V",
                   help="cruise speed (default and maximum: the robot's drive.max_speed_mm_s)")
    g.add_argument("--tolerance-mm", type=finite_float, default=None, metavar="T",
                   help="largest distance of the replayed schedule from the planned path (default 0.05)")


def _given(args, dest: str) -> bool:
    value = getattr(args, dest, None)
    return value is not None and value is not False      # 0 is a given (bad) value


def path_from_args(args, robot):
    """The Path the options describe (UserError naming the option on bad input)."""
    from .. import kinematics, paths

    given = {opt for opt in SOURCES if _given(args, opt.lstrip("-").replace("-", "_"))}
    if "--x" in given:
        given.discard("--y")        # --x and --y together: one parametric source
    spiral_opts = [o for o in ("--spacing-mm", "--turns") if _given(args, o.lstrip("-").replace("-", "_"))]
    if spiral_opts and not given:
        given = {"--spiral"}
    if len(given) > 1:
        a, b = sorted(given, key=SOURCES.index)[:2]
        raise UserError(f"{b}: conflicts with {a} (got two path sources; expected one)")
    source = next(iter(given)) if given else "--spiral"

    def stray(option: str, needs: str):
        if _given(args, option.lstrip("-").replace("-", "_")):
            raise UserError(f"{option}: only applies to {needs} (got it with {source}; expected it with {needs})")

    if source != "--spiral":
        for o in spiral_opts:
            stray(o, "--spiral")
    if source != "--lane-change":
        stray("--length", "--lane-change")
    if source != "--y":
        stray("--x-range", "--y EXPR in x")
    if source != "--x":
        stray("--t-range", "--x EXPR --y EXPR")
    if source != "--r":
        stray("--theta-range", "--r")
    if source != "--csv":
        stray("--smoothing-mm", "--csv")

    def need(option: str):
        value = getattr(args, option.lstrip("-").replace("-", "_"))
        if value is None:
            raise UserError(f"{option}: missing (got {source} without it; expected {source} ... {option} ...)")
        return value

    if source == "--spiral":
        spacing = args.spacing_mm if args.spacing_mm is not None else kinematics.width_over_wheels_mm(robot.geometry)
        return paths.spiral(spacing, args.turns if args.turns is not None else 5.0)
    if source == "--circle":
        return paths.circle(args.circle)
    if source == "--line":
        return paths.line(args.line)
    if source == "--figure8":
        return paths.figure8(args.figure8)
    if source == "--lane-change":
        return paths.lane_change(args.lane_change, need("--length"))
    if source == "--y":
        return paths.explicit(args.y, need("--x-range"))
    if source == "--x":
        return paths.parametric(args.x, need("--y"), need("--t-range"))
    if source == "--r":
        return paths.polar(args.r, need("--theta-range"))
    return paths.waypoints(args.csv, args.smoothing_mm if args.smoothing_mm is not None else 0.0)


def schedule_options(args) -> dict:
    """Keyword arguments of schedule.schedule_for from the options."""
    from ..schedule import DEFAULT_TOLERANCE_MM
    return {"planner": args.planner, "speed_mm_s": args.speed_mm_s,
            "tolerance_mm": DEFAULT_TOLERANCE_MM if args.tolerance_mm is None else args.tolerance_mm}


def schedule_from_args(args, robot):
    """path_from_args + schedule_for: what `generate` and `sim` call."""
    from ..schedule import schedule_for
    return schedule_for(robot, path_from_args(args, robot), **schedule_options(args))


# ---- plot ---------------------------------------------------------------------------------------
def plot_png(sched) -> bytes:
    """The analogue of the paper's Fig. 7: ideal vs scheduled path, infeasible stretches marked,
    and kappa(s) below."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from .. import planner as planner_mod
    from ..schedule import GRID_MM

    pl, path, rep = sched.plan, sched.path, sched.replay
    rpt = sched.report()
    fig, (ax, axk) = plt.subplots(2, 1, figsize=(8.5, 11), gridspec_kw={"height_ratios": [2.2, 1]})
    ax.plot(path.x_mm, path.y_mm, color="0.55", lw=1.0, label="ideal path")
    over_k, over_rate, _ = planner_mod.infeasible_masks(path, pl.limits)
    first = True
    for mask, colour in ((over_k, "tab:red"), (over_rate, "tab:orange")):
        for a, b in planner_mod._runs(mask):
            ax.plot(path.x_mm[a:b + 1], path.y_mm[a:b + 1], color=colour, lw=3.0, alpha=0.6,
                    label="infeasible (curvature)" if colour == "tab:red" and first else None)
            first = first and colour != "tab:red"
    ax.plot(rep.x_mm, rep.y_mm, color="tab:blue", lw=1.0, label=f"scheduled ({pl.planner}), bit-exact replay")
    ax.plot(rep.x_mm[0], rep.y_mm[0], "ko", ms=4)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{path.description}\nplanner {pl.planner}: departure {rpt['departure_mm']:.1f} mm, "
                 f"deviation max {rpt['max_deviation_mm']:.3f} mm (RMS {rpt['rms_deviation_mm']:.3f}); "
                 f"{rpt['segments']} segments, {rpt['bytes']} bytes", fontsize=9)

    kmax = pl.limits.kappa_max_per_mm
    ideal_k = np.interp(pl.ideal_s_mm, path.s_mm, path.kappa_per_mm)
    axk.plot(pl.s_mm, ideal_k * 1000, color="0.55", lw=1.0, label="ideal (at the tracked point)")
    axk.plot(pl.s_mm, pl.kappa_per_mm * 1000, color="tab:green", lw=1.0, label="planned")
    s_tick = np.concatenate([[0], np.cumsum(rep.ds_q16)])[:-1] / 65536.0
    axk.step(s_tick, rep.kappa_q32 / 2**32 * 1000, where="post", color="tab:blue", lw=0.8,
             label="schedule, per tick")
    for sgn in (1, -1):
        axk.axhline(sgn * kmax * 1000, color="tab:red", ls="--", lw=0.8)
    for st in pl.stretches:
        lo = np.searchsorted(pl.ideal_s_mm, st.start_mm)
        hi = np.searchsorted(pl.ideal_s_mm, st.start_mm + st.length_mm)
        axk.axvspan(pl.s_mm[min(lo, len(pl.s_mm) - 1)], pl.s_mm[min(hi, len(pl.s_mm) - 1)],
                    color="tab:red" if st.kind == "curvature" else "tab:orange", alpha=0.12)
    span = max(1.5 * kmax, 1.1 * float(np.max(np.abs(pl.kappa_per_mm))))
    axk.set_ylim(-span * 1000, span * 1000)
    axk.set_xlim(0, max(pl.length_mm, GRID_MM))
    axk.set_xlabel("s along the schedule (mm)")
    axk.set_ylabel("curvature (1/m)")
    axk.grid(alpha=0.3)
    axk.legend(loc="upper right", fontsize=8)
    axk.set_title(f"±1/radius_min = ±{kmax * 1000:.3f} /m (dashed); infeasible stretches shaded", fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


# ---- the command --------------------------------------------------------------------------------
def _text_report(sched, written) -> str:
    r = sched.report()
    pl = sched.plan
    lines = [f"path: {sched.path.description} ({sched.path.length_mm:.1f} mm)",
             f"planner {r['planner']}: {r['segments']} segments, {r['bytes']} bytes, {r['length_mm']:.1f} mm, "
             f"{r['duration_s']:.2f} s at up to {sched.speed_mm_s:g} mm/s",
             f"replay (bit-exact): max deviation {r['max_deviation_mm']:.4f} mm, RMS {r['rms_deviation_mm']:.4f} mm "
             f"from the planned path",
             f"departure from the ideal path: {r['departure_mm']:.1f} mm; infeasible: {r['infeasible_mm']:.1f} mm"]
    for rj in pl.rejoins:
        st = rj.stretch
        where = (f"{st.kind} at {st.start_mm:.1f} mm for {st.length_mm:.1f} mm "
                 f"(peak {st.peak:.4g}, limit {st.limit:.4g})")
        if rj.at_mm is None:
            lines.append(f"  {where}: never back within 1 mm of the ideal path")
        else:
            lines.append(f"  {where}: back within 1 mm of the ideal path {rj.after_mm:.1f} mm after it "
                         f"(at {rj.ideal_at_mm:.1f} mm of the ideal path)")
    lines += [f"wrote {p}" for p in written]
    return "\n".join(lines)


def run(args) -> int:
    from ..cli import load_robot, print_json
    from ..codegen import write_files
    from ..schedule import render_schedule

    if args.plot is not None and not args.plot.lower().endswith(".png"):
        raise UserError(f"--plot: not a PNG file name (got {args.plot!r}; expected FILE.png)")
    robot = load_robot(args)
    sched = schedule_from_args(args, robot)
    files = render_schedule(sched, source_name_for(args.robot)) if args.out else {}
    png = plot_png(sched) if args.plot else None
    written = []
    if args.out:
        written += write_files(args.out, files)
    if png is not None:
        target = FsPath(args.plot)
        written += write_files(target.parent if str(target.parent) else ".", {target.name: png})
    if args.json:
        print_json(sched.report())
    else:
        print(_text_report(sched, written))
    return 0
