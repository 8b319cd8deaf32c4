"""`omnigen generate`: tables + schedule + the robot's config and pin-map headers in one go.

    omnigen generate [--robot FILE] [path options] [--out DIR] [--if-changed]

Writes DIR (default build/gen/): tables.h/.c, schedule.h/.c/.bin, board.h, config.h, and
inputs.json, the record of what they came from. Only files whose content changes are
rewritten. `--if-changed` (what `make` calls on every run) does nothing when DIR's record
equals this run's inputs: the same robot file content, path options and generator. Default
path: the paper's spiral, 5 turns, at the robot's max speed.

A run's result is cached (omnigen.gen.gencache: under ~/.cache/omnigen/generate or
$OMNIGEN_CACHE_DIR, keyed on all of its inputs and the generator's own sources): the same
inputs again write the same bytes and print the same lines without planning anything.
"""
from __future__ import annotations

import contextlib
import sys

from ..allocator import keep_freed_memory
from ..gen import gencache
from ..gen.generate import generated_files, inputs_record, is_current, source_name_for, write_generated
from .args import (add_path_args, add_robot_arg, check_image_size, check_out_dir, load_robot, options_for,
                   path_options, schedule_from_args)


def register(sub) -> None:
    p = sub.add_parser("generate", help="tables, schedule and config headers for the firmware")
    add_robot_arg(p)
    add_path_args(p)
    p.add_argument("--out", default="build/gen", metavar="DIR",
                   help="output directory, created if its parent exists (default build/gen)")
    p.add_argument("--if-changed", action="store_true",
                   help="do nothing when DIR was generated from these very inputs (default: generate)")
    p.set_defaults(func=run)


def run(args) -> int:
    out = check_out_dir(args, "out")        # before any work
    robot = load_robot(args)
    source = source_name_for(args.robot)
    inputs = inputs_record(robot, source, path_options(args))
    if args.if_changed and is_current(out, inputs):
        print(f"{out}: up to date for {source}")
        return 0
    key = gencache.key_for(inputs, {"csv": getattr(args, "csv", None), "room": getattr(args, "room", None)})
    entry = gencache.load(key)
    if entry is None:
        entry = _compute(args, robot, source)
        gencache.store(key, entry)
    else:
        for line in entry.stderr:           # the warnings the run that computed it printed
            print(line, file=sys.stderr)
    with options_for(args, out_dir="out"):
        written = write_generated(entry.files, out, inputs)
    print(f"generated {len(written)} files in {out}: {', '.join(p.name for p in written)}")
    for line in entry.summary:
        print(line)
    return 0


def _compute(args, robot, source: str) -> gencache.Entry:
    """Plan, fit and render: the files and what the run says about them (its warnings shown
    as they come, and kept for the cache)."""
    keep_freed_memory()         # the planning's large temporaries: omnigen/allocator.py
    tee = gencache.Tee(sys.stderr)
    with contextlib.redirect_stderr(tee):
        sched = schedule_from_args(args, robot)
        check_image_size(sched)
        files = generated_files(robot, source, sched)
    rep = sched.report()
    summary = [f"  schedule: {rep['segments']} segments, {rep['bytes']} bytes, {rep['length_mm']:.0f} mm, "
               f"{rep['duration_s']:.1f} s, max deviation {rep['max_deviation_mm']:.3f} mm ({rep['planner']})"]
    return gencache.Entry(files, tee.lines(), summary)
