"""A schedule from the path options a run was given (omnigen.options.Options): what `schedule`,
`generate`, `sim` and `flash` call and tools/schedule_matrix.py runs. The path kinds and their
options are omnigen.plan.path_kinds'; a room's are here. Errors name the options as typed;
warnings go to `warn` (the commands print them on stderr) as they arise, before any error
that follows them."""
from __future__ import annotations

import hashlib
from typing import Callable

from .. import inputs
from ..errors import UserError
from ..generator_defaults import DEFAULT_TOLERANCE_MM
from ..options import Options
from .path_kinds import ROOM_SOURCES, path_from, room_conflicts


def recorded(opts: Options, dests) -> dict:
    """The options given among `dests`, by dest (what a generated directory records); a CSV's
    content hash beside its name, so an edited file regenerates."""
    given = {d: opts.value(d) for d in dests if opts.given(d)}
    if "csv" in given:
        try:
            given["csv_sha256"] = hashlib.sha256(inputs.read_bytes(given["csv"])).hexdigest()
        except OSError:         # a device that never ends too (inputs.TooLarge)
            pass                # path_from names the file and its problem
    return given


def schedule_options(opts: Options) -> dict:
    """Keyword arguments of schedule.schedule_for from the options."""
    tolerance = opts.value("tolerance_mm")
    return {"planner": opts.value("planner") or "track", "speed_mm_s": opts.value("speed_mm_s"),
            "tolerance_mm": DEFAULT_TOLERANCE_MM if tolerance is None else tolerance}


def room_from(opts: Options):
    """The room of --room-mm or --room (None without either); a room is the only path source."""
    rooms = [d for d in ROOM_SOURCES if opts.given(d)]
    if not rooms:
        for dest in ("coverage", "cell_directions"):
            if opts.given(dest):
                raise UserError(f"{opts.name(dest)}: only applies to a room (got it without one; "
                                "expected --room-mm WxH or --room FILE)")
        return None
    src = opts.name(rooms[0])
    others = [d for d in room_conflicts() if d != rooms[0] and opts.given(d)]
    if others:
        raise UserError(f"{opts.name(others[0])}: conflicts with {src} (got a room and another path "
                        "option; expected one path source)")
    if opts.typed("planner"):
        raise UserError(f"{opts.name('planner')}: does not apply to a room (got it with {src}; a room's "
                        "spiral is planned with track, its rows are legs)")
    if opts.typed("max_departure_mm"):
        # accepted and ignored it let a user believe the room's plan was held to it
        raise UserError(f"{opts.name('max_departure_mm')}: does not apply to a room (got it with {src}; a "
                        "room's plan is its own path, reported by its coverage and collision)")
    from .room import load_room, parse_room_mm      # shapely: only for a room
    if rooms[0] == "room_mm":
        return parse_room_mm(opts.value("room_mm"), src)
    return load_room(opts.value("room"))


def schedule_from(opts: Options, robot, warn: Callable[[str], None]):
    """path_from + schedule_for, or a room's coverage schedule. A path shorter than the robot,
    or a plan more than 1 mm off the path, is one warning line; a plan further off than
    --max-departure-mm an error."""
    from .schedule import departure_note, scale_note, schedule_for
    room = room_from(opts)
    if room is not None:
        return cover_schedule_from(opts, robot, room)
    limit = opts.value("max_departure_mm")
    if limit is not None and not limit >= 0:
        raise UserError(f"--max-departure-mm: not a distance (got {limit:g}; expected >= 0 mm)")
    path = path_from(opts, robot)
    with opts.renaming(planner="planner", speed_mm_s="speed_mm_s", tolerance_mm="tolerance_mm"):
        sched = schedule_for(robot, path, **schedule_options(opts))
    note = scale_note(robot, path)
    if note:
        warn(f"warning: {path.option}: {note}")
    mm, s, x, y = sched.departure_at()
    if limit is not None and mm > limit:
        raise UserError(f"--max-departure-mm: the plan is {mm:.1f} mm off the path at s = {s:.0f} mm "
                        f"(x {x:.1f}, y {y:.1f} mm) (got --max-departure-mm {limit:g}; expected a path the robot "
                        f"follows within it, or a larger --max-departure-mm)")
    note = departure_note(sched)
    if note:
        warn(f"warning: {path.option}: {note}")
    return sched


def check_image_size(sched, warn: Callable[[str], None]) -> None:
    """The image against the EEPROM area and the flash: warning lines, or UserError."""
    from .. import mcu
    from .schedule import size_notes
    warnings, error = size_notes(sched.image, mcu.part_of(sched.robot))
    if error:
        raise UserError(f"{sched.path.option}: {error} (expected a shorter or simpler path, or a larger "
                        "--tolerance-mm)")
    for w in warnings:
        warn(f"warning: {sched.path.option}: {w}")


def cover_schedule_from(opts: Options, robot, room):
    """The room's coverage plan (--coverage, default best) as a schedule; a plan that would
    touch a wall or an obstacle is refused."""
    from .cover_schedule import cover_schedule_for
    strategy = opts.value("coverage") or "best"
    with opts.renaming(speed_mm_s="speed_mm_s", tolerance_mm="tolerance_mm"):
        cs = cover_schedule_for(robot, room, strategy, opts.value("speed_mm_s"), opts.value("tolerance_mm"),
                                compact=opts.value("compact") or "auto",
                                cell_directions=opts.value("cell_directions") or "auto")
    c = cs.cover.coverage
    if c.collision_mm2 > 1e-6 or c.clearance_violation_mm2 > 1e-6:
        raise UserError(f"--coverage {strategy}: the plan for {room.name} touches a wall or an obstacle (got "
                        f"{c.collision_mm2:.0f} mm² of the footprint outside the free area, "
                        f"{c.clearance_violation_mm2:.0f} mm² within the clearance; expected none: try "
                        "--coverage best)")
    return cs
