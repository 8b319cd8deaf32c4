"""The path kinds: one entry each, read by everything that offers a path.

A kind declares its name, the option that selects it, its own further options (units in the
names, ranges and defaults in the help), the library parameters those options feed (so a
ParamError names the option the user typed), how to build its omnigen.plan.paths.Path, the
rows it adds to the path table of docs/schedule.md and the cases the schedule matrix runs.
`add_arguments` makes the argparse group of `schedule`, `generate`, `sim` and `flash` from
KINDS (then the room and planning options); `path_from` builds the path the given options
describe; tools/schedule_matrix.py runs every kind's `examples`; `doc_table` is the table of
docs/schedule.md (`omnigen regen path-docs`). Adding a kind is one entry in KINDS (docs/contributing.md).

Only argparse is imported at module level: the CLI builds its parser from this module before
it knows whether it will need numpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, Mapping

from ..errors import UserError
from ..generator_defaults import DEFAULT_TOLERANCE_MM
from ..options import Options, finite_float


@dataclass(frozen=True)
class Option:
    """One command-line option: its spellings (the first is the one help shows; later ones are
    old spellings that still work), help text with its default, and its value's type."""
    flags: tuple[str, ...]
    help: str
    metavar: str | None = None
    type: Callable | None = None
    choices: tuple[str, ...] | None = None
    flag: bool = False              # a switch (store_true)
    default: object = None
    needs: str | None = None        # how a stray-option error names what it needs (default: its kind)

    @property
    def dest(self) -> str:
        return self.flags[0].lstrip("-").replace("-", "_")

    def add_to(self, group) -> None:
        if self.flag:
            group.add_argument(*self.flags, action="store_true", help=self.help)
            return
        kwargs = {"help": self.help, "default": self.default}
        for key in ("metavar", "type", "choices"):
            if getattr(self, key) is not None:
                kwargs[key] = getattr(self, key)
        group.add_argument(*self.flags, **kwargs)


def mm(*flags: str, metavar: str, help: str, **kw) -> Option:
    """A length in mm (a finite number; its range is the library's to check)."""
    return Option(flags, help, metavar=metavar, type=finite_float, **kw)


def text(*flags: str, metavar: str, help: str, **kw) -> Option:
    return Option(flags, help, metavar=metavar, **kw)


@dataclass(frozen=True)
class PathKind:
    """One path source. `build(b, robot)` returns the Path (b: a Build, the options given);
    `params` maps the library function's parameters to option dests; `doc` are the kind's
    rows (usage, what it drives) of the docs table; `examples` its schedule-matrix cases
    (label -> options; `{two}`/`{many}` stand for the matrix's CSV files)."""
    name: str
    source: Option
    build: Callable
    params: Mapping[str, str]
    doc: tuple[tuple[str, str], ...]
    examples: Mapping[str, tuple[str, ...]]
    options: tuple[Option, ...] = ()
    label: str | None = None            # how errors name the source (default: its option as typed)
    needs: str | None = None            # how stray-option errors name it (default: its option as typed)
    absorbs: tuple[str, ...] = ()       # other kinds' source dests that are this kind's when both are given
    check: Callable | None = None       # further rules among its own options: check(b)

    @property
    def dest(self) -> str:
        return self.source.dest


@dataclass
class Build:
    """What a kind's build sees: the options and the name of its source as errors show it."""
    opts: Options
    src: str

    def value(self, dest: str):
        return self.opts.value(dest)

    def need(self, dest: str):
        """A required option's value, or the error naming it."""
        value = self.opts.value(dest)
        if value is None:
            name = self.opts.name(dest)
            raise UserError(f"{name}: missing (got {self.src} without it; expected {self.src} ... {name} ...)")
        return value

    def stray(self, dest: str, needs: str) -> None:
        if self.opts.given(dest):
            raise UserError(f"{self.opts.name(dest)}: only applies to {needs} (got it with {self.src}; "
                            f"expected it with {needs})")


# ---- the kinds' builds (numpy, scipy and sympy come with omnigen.plan.paths: at build time only) ----
def _spiral(b: Build, robot):
    from ..model import kinematics
    from . import paths
    spacing = b.value("spacing_mm")
    turns = b.value("turns")
    return paths.spiral(kinematics.width_over_wheels_mm(robot.geometry) if spacing is None else spacing,
                        5.0 if turns is None else turns)


def _circle(b: Build, robot):
    from . import paths
    return paths.circle(b.value("circle_mm"))


def _line(b: Build, robot):
    from . import paths
    return paths.line(b.value("line_mm"))


def _figure8(b: Build, robot):
    from . import paths
    return paths.figure8(b.value("figure8_mm"))


def _lane_change(b: Build, robot):
    from . import paths
    return paths.lane_change(b.value("lane_change_mm"), b.need("length_mm"))


def _explicit(b: Build, robot):
    from . import paths
    return paths.explicit(b.value("y"), b.need("x_range"))


def _parametric(b: Build, robot):
    from . import paths
    return paths.parametric(b.value("x"), b.need("y"), b.need("t_range"))


def _polar(b: Build, robot):
    from . import paths
    return paths.polar(b.value("r"), b.need("theta_range"))


# the default corner radius: 1 % wider than radius_min (the planner keeps its curvature a few
# servo ticks inside 1/radius_min), rounded up to the mm
FILLET_MARGIN = 1.01
CORNERED = ("fillet", "clothoid")


def _csv(b: Build, robot):
    from . import paths
    if b.value("corners") not in CORNERED:
        smoothing = b.value("smoothing_mm")
        return paths.waypoints(b.value("csv"), 0.0 if smoothing is None else smoothing)
    # --corners fillet|clothoid: R at least radius_min (the robot cannot turn tighter; a corner it
    # cannot follow would be a departure, not a corner)
    from .tables import steering_radius_min_mm
    rmin = steering_radius_min_mm(robot)
    radius = b.value("corner_radius_mm")
    radius = float(math.ceil(rmin * FILLET_MARGIN)) if radius is None else radius
    if radius < rmin * (1 - 1e-12):
        raise UserError(f"{b.opts.name('corner_radius_mm')}: tighter than the robot can turn (got {radius:g}; "
                        f"expected >= radius_min {rmin:.2f} mm for robot {robot.name})")
    with b.opts.renaming(radius_mm="corner_radius_mm", csv_file="csv"):
        return paths.fillet_waypoints(b.value("csv"), radius, clothoid=b.value("corners") == "clothoid")


def _csv_check(b: Build) -> None:
    if b.value("corners") in CORNERED:
        b.stray("smoothing_mm", "--corners spline")
    else:
        b.stray("corner_radius_mm", "--csv --corners fillet|clothoid")


KINDS: tuple[PathKind, ...] = (
    PathKind(
        "spiral",
        Option(("--spiral",), "Archimedean spiral from the origin outward, the paper's coverage run (the default "
                              "path)", flag=True),
        _spiral, {"spacing_mm": "spacing_mm", "turns": "turns"},
        doc=(("`--spiral [--spacing-mm MM] [--turns N]`",
              "Archimedean spiral r = bθ from the origin outward, counter-clockwise; b = spacing/2π. Default "
              "spacing: the robot's width over the wheels (260.5 mm for the paper robot: floor covered once); "
              "default 5 turns (20.56 m)"),),
        examples={"spiral": ("--spiral", "--turns", "2")},
        options=(mm("--spacing-mm", metavar="MM",
                    help="spiral: distance between turns (default: the robot's width over the wheels)"),
                 Option(("--turns",), "spiral: number of turns (default 5)", metavar="N", type=finite_float)),
        needs="--spiral"),
    PathKind(
        "circle", mm("--circle-mm", "--circle", metavar="R",
                     help="one circle of signed radius R mm, > 0 turns left (default: none)"),
        _circle, {"radius_mm": "circle_mm"},
        doc=(("`--circle-mm R`", "one circle, R > 0 turns left"),),
        examples={"circle": ("--circle-mm", "500")}),
    PathKind(
        "line", mm("--line-mm", "--line", metavar="L", help="a straight line of length L mm (default: none)"),
        _line, {"length_mm": "line_mm"},
        doc=(("`--line-mm L`", "straight"),),
        examples={}),
    PathKind(
        "figure-8", mm("--figure8-mm", "--figure8", metavar="R",
                       help="two circles of radius R mm, left then right (default: none)"),
        _figure8, {"radius_mm": "figure8_mm"},
        doc=(("`--figure8-mm R`", "two circles of radius \\|R\\|, first towards sign(R), then the other way (a "
                                  "curvature step at the crossing)"),),
        examples={"figure-8": ("--figure8-mm", "500")}),
    PathKind(
        "lane change", mm("--lane-change-mm", "--lane-change", metavar="OFFSET",
                          help="a smooth lateral offset of OFFSET mm (> 0 to the left) over --length-mm (default: "
                               "none)"),
        _lane_change, {"offset_mm": "lane_change_mm", "length_mm": "length_mm"},
        doc=(("`--lane-change-mm OFFSET --length-mm L`",
              "y = OFFSET·(u − sin 2πu / 2π), u = x/L: straight, with zero curvature, at both ends"),),
        examples={"lane change": ("--lane-change-mm", "300", "--length-mm", "1500")},
        options=(mm("--length-mm", "--length", metavar="L",
                    help="lane change: its length along x in mm (no default: required with --lane-change-mm)"),)),
    PathKind(
        "y = f(x)", text("--y", metavar="EXPR",
                         help="y = f(x) with --x-range (the paper's form), or y(t) with --x; mm (default: none)"),
        _explicit, {"y_expr": "y", "x_range": "x_range"},
        doc=(("`--y EXPR --x-range A:B`", "the paper's y = f(x), driven towards +x"),),
        examples={"y = f(x)": ("--y", "150*sin(x/250)", "--x-range", "0:1500")},
        options=(text("--x-range", metavar="A:B",
                      help="--y f(x): x from A to B mm, driven towards +x (no default: required with --y)"),),
        needs="--y EXPR in x"),
    PathKind(
        "parametric", text("--x", metavar="EXPR",
                           help="parametric x(t) in mm, with --y EXPR in t and --t-range (default: none)"),
        _parametric, {"x_expr": "x", "y_expr": "y", "t_range": "t_range"},
        doc=(("`--x EXPR --y EXPR --t-range A:B`", "parametric (x(t), y(t))"),),
        examples={"parametric": ("--x", "700*sin(t)", "--y", "450*(1-cos(t))", "--t-range", "0:2.5")},
        options=(text("--t-range", metavar="A:B",
                      help="parametric: t from A to B (no default: required with --x)"),),
        label="--x/--y", needs="--x EXPR --y EXPR", absorbs=("y",)),
    PathKind(
        "polar", text("--r", metavar="EXPR", help="polar r(theta) in mm, with --theta-range (default: none)"),
        _polar, {"r_expr": "r", "theta_range": "theta_range"},
        doc=(("`--r EXPR --theta-range A:B`", "polar r(θ), θ in radians (`pi` allowed in ranges)"),),
        examples={"polar": ("--r", "450+80*cos(3*theta)", "--theta-range", "0:pi")},
        options=(text("--theta-range", metavar="A:B",
                      help="polar: theta from A to B radians, pi allowed (no default: required with --r)"),)),
    PathKind(
        "csv", text("--csv", metavar="FILE",
                    help="waypoints x_mm,y_mm joined by a cubic smoothing spline (default: none)"),
        _csv, {"csv_file": "csv", "smoothing_mm": "smoothing_mm"},
        doc=(("`--csv FILE [--smoothing-mm MM]`",
              "waypoints `x_mm,y_mm` (optional header, `#` comments) joined by scipy's `splprep` cubic spline "
              "(C², so curvature-continuous); 0 (default) passes through every waypoint, otherwise the RMS "
              "distance from them may reach about MM. Two waypoints give a straight segment (a spline of "
              "degree 1), three a quadratic one"),
             ("`--csv FILE --corners fillet [--corner-radius-mm R]`",
              "the waypoints as a polyline: straight legs, each inner corner a circular arc of radius R tangent "
              "to both legs (it starts R·tan(turn/2) before the waypoint, so it passes R·(1/cos(turn/2) − 1) "
              "inside it). R at least the robot's radius_min (default radius_min + 1 %, rounded up to the mm: "
              "the planner keeps its curvature a few servo ticks inside 1/radius_min); a radius whose fillets "
              "do not fit a leg, or a corner that turns back on its leg, is an error naming it. `--corners "
              "spline` is the row above. Circular fillets step the curvature at their ends: the track planner "
              "ramps it at the servos' slew (the departure names it)"),
             ("`--csv FILE --corners clothoid [--corner-radius-mm R]`",
              "the same polyline, each inner corner two mirrored clothoids (curvature linear in arc length, 0 "
              "on the legs, 1/R at the corner's middle), so the curvature is continuous and ramps at "
              "1/(R²·turn). Each clothoid turns half the corner over R·turn, so a corner takes more of its legs "
              "than a circular fillet's (a 90° corner of R: 1.87·R before the waypoint, against R). R and the "
              "legs are checked as for `fillet`, and the error names clothoid corners; the curvature reaches "
              "1/R only at each corner's middle")),
        examples={"CSV, 2 waypoints": ("--csv", "{two}"), "CSV, 26 waypoints": ("--csv", "{many}")},
        options=(mm("--smoothing-mm", metavar="MM",
                    help="CSV: allowed RMS distance from the waypoints (default 0: through every one)"),
                 Option(("--corners",),
                        "CSV: spline (the default) joins the waypoints by a smooth spline; fillet: straight legs, "
                        "each corner a circular arc of --corner-radius-mm; clothoid: straight legs, each corner two "
                        "clothoids reaching 1/R at its middle (the curvature continuous)",
                        choices=("spline", *CORNERED)),
                 mm("--corner-radius-mm", metavar="R",
                    help="CSV with --corners fillet or clothoid: the corners' radius, at least the robot's "
                         "radius_min (default: radius_min + 1 %%, rounded up to the mm)",
                    needs="--csv --corners fillet|clothoid")),
        check=_csv_check),
)
DEFAULT_KIND = KINDS[0]

# A room is a source too, of a coverage plan rather than a path (omnigen.plan.cover_schedule).
ROOM_OPTIONS = (
    text("--room-mm", metavar="WxH",
         help="cover a W x H mm rectangular room, corners (0, 0) and (W, H) (default: none)"),
    text("--room", metavar="FILE",
         help="cover a room: a GeoJSON polygon in mm, its holes (or further polygons) furniture (default: none)"),
    Option(("--coverage",), "with a room: the coverage strategy; best: the highest coverage without collision "
                            "(default best)", choices=("spiral", "rows", "crab-rows", "best")),
    Option(("--compact",), "with a room: a cell's alike rows as REPEAT records (schedule format 3) where the "
                           "replay stays within 2 mm of the plain image's distance from the plan; auto (the "
                           "default): only when every segment written out (format 2) would not fit the EEPROM's "
                           "schedule area", choices=("auto", "always", "never")),
    Option(("--cell-directions",), "with a room: crab rows along one direction for the room (room), or along "
                                   "each part of the floor's longer way, joined by quarter turns at radius_min "
                                   "(per-cell); auto (the default): per-cell for a robot with [imu], whose "
                                   "heading hold keeps the turns, else room", choices=("auto", "per-cell", "room")),
)
ROOM_SOURCES = ("room_mm", "room")
ROOM_DOC = ("`--room-mm WxH` or `--room FILE` `[--coverage spiral\\|rows\\|crab-rows\\|best]`",
            "a room's coverage plan (docs/coverage.md): legs encoded directly, with reverse, crabs and cusps, or "
            "the spiral through the planner below; `--json` adds `strategy`, `coverage_pct`, `collision_mm2`, "
            "`cusps`")

# How any path or room is planned.
PLAN_OPTIONS = (
    Option(("--reverse",), "drive the path the other way, from its end to its start (default: from its start)",
           flag=True),
    Option(("--planner",), "track (the default): a curvature-limited follower that rejoins the ideal path; "
                           "clamp: the paper's rule (radius_min / straight), open loop",
           choices=("track", "clamp"), default="track"),
    Option(("--speed-mm-s",), "cruise speed in mm/s (default and maximum: the robot's drive.max_speed_mm_s)",
           metavar="V", type=finite_float),
    mm("--tolerance-mm", metavar="T", help="largest distance of the replayed schedule from the planned path "
                                          f"(default {DEFAULT_TOLERANCE_MM:g} mm)"),
    mm("--max-departure-mm", metavar="D", help="refuse a plan further than D mm from the path anywhere "
                                               "(default: none; a plan more than 1 mm off is a warning)"),
)


def all_options() -> tuple[Option, ...]:
    """Every option of the path group, in the order help shows them."""
    return (*(o for k in KINDS for o in (k.source, *k.options)), *ROOM_OPTIONS, *PLAN_OPTIONS)


def add_arguments(parser) -> tuple[str, ...]:
    """The path and planning options as one argument group of `parser`; their dests."""
    g = parser.add_argument_group(
        "path", "one path source (default: --spiral); negative values as --circle-mm -500 or "
                "--x-range -100:100")
    for option in all_options():
        option.add_to(g)
    return tuple(o.dest for o in all_options())


def kind_of(opts: Options) -> PathKind:
    """The one kind the options select (the spiral when none), or the error naming two."""
    chosen = [k for k in KINDS if opts.given(k.dest)]
    absorbed = {d for k in chosen for d in k.absorbs}
    chosen = [k for k in chosen if k.dest not in absorbed]
    if len(chosen) > 1:
        a, b = chosen[:2]
        raise UserError(f"{opts.name(b.dest)}: conflicts with {opts.name(a.dest)} (got two path sources; "
                        "expected one)")
    return chosen[0] if chosen else DEFAULT_KIND


def path_from(opts: Options, robot):
    """The Path the options describe (UserError naming the option as typed on bad input); the
    path's `option` names its source for later messages (the schedule's)."""
    from . import paths
    kind = kind_of(opts)
    b = Build(opts, kind.label or opts.name(kind.dest))
    for other in KINDS:
        if other is not kind:
            for option in other.options:
                b.stray(option.dest, option.needs or other.needs or opts.name(other.dest))
    if kind.check is not None:
        kind.check(b)
    with opts.renaming(**kind.params):
        path = kind.build(b, robot)
    if opts.value("reverse"):
        path = paths.reverse(path)
    return replace(path, option=b.src)


def room_conflicts() -> tuple[str, ...]:
    """The dests that cannot go with a room, in the order an error names the first one given:
    the sources, then the kinds' own options, --reverse among them before the corner options
    (the order the messages have always had)."""
    own = [o.dest for k in KINDS for o in k.options]
    own.insert(own.index("corners"), "reverse")
    return (*ROOM_SOURCES, *(k.dest for k in KINDS), *own)


# ---- the docs' table (omnigen regen path-docs) -----------------------------------------------------
def doc_table() -> str:
    """The path table of docs/schedule.md (omnigen.dev.path_doc writes it there)."""
    rows = [row for k in KINDS for row in k.doc] + [ROOM_DOC]
    return "| option | path |\n|---|---|\n" + "".join(f"| {usage} | {what} |\n" for usage, what in rows)


@dataclass(frozen=True)
class Example:
    kind: PathKind
    label: str
    argv: tuple[str, ...]


def examples() -> tuple[Example, ...]:
    """Every kind's schedule-matrix cases, in registry order."""
    return tuple(Example(k, label, argv) for k in KINDS for label, argv in k.examples.items())
