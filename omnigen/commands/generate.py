"""`omnigen generate`: tables + schedule + the robot's config and pin-map headers in one go.

    omnigen generate [--robot FILE] [path options] [--out DIR]

Writes DIR (default build/gen/): tables.h/.c, schedule.h/.c/.bin, board.h, config.h. This is
what `make` calls. Default path: the paper's spiral, 5 turns, at the robot's max speed.
"""
from __future__ import annotations


def register(sub) -> None:
    from ..cli import add_robot_arg
    from .schedule import add_path_args
    p = sub.add_parser("generate", help="tables, schedule and config headers for the firmware")
    add_robot_arg(p)
    add_path_args(p)
    p.add_argument("--out", default="build/gen", metavar="DIR",
                   help="output directory, created if its parent exists (default build/gen)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..cli import check_out_dir, load_robot, options_for
    from ..generate import generated_files, source_name_for, write_generated
    from .schedule import check_image_size, schedule_from_args
    out = check_out_dir(args, "out")        # before any work
    robot = load_robot(args)
    sched = schedule_from_args(args, robot)
    check_image_size(sched)
    files = generated_files(robot, source_name_for(args.robot), sched)
    with options_for(args, out_dir="out"):
        written = write_generated(files, out)
    rep = sched.report()
    print(f"generated {len(written)} files in {out}: {', '.join(p.name for p in written)}")
    print(f"  schedule: {rep['segments']} segments, {rep['bytes']} bytes, {rep['length_mm']:.0f} mm, "
          f"{rep['duration_s']:.1f} s, max deviation {rep['max_deviation_mm']:.3f} mm ({rep['planner']})")
    return 0
