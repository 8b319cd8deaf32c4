"""Everything the firmware needs for one robot and one path, rendered in memory.

`generated_files` is the generator's pure function: robot + schedule → {filename: text}
(tables, schedule, board pin map, config). `write_generated` writes them, after all rendered,
and removes generated sources a previous run left that this one does not produce.
"""
from __future__ import annotations

from pathlib import Path

from .codegen import write_files


def generated_files(robot, source_name: str, sched=None) -> dict[str, str | bytes]:
    """tables.h/.c, schedule.h/.c/.bin, board.h, config.h. `sched` (a schedule.Schedule)
    replaces the default run (the paper's spiral, 5 turns, at the robot's max speed)."""
    from . import board, schedule, tables
    table = tables.tables_for(robot)
    files = dict(tables.render_tables(robot, table, source_name))
    if sched is None:
        sched = schedule.schedule_for(robot, schedule.default_path(robot))
    files.update(schedule.render_schedule(sched, source_name))
    # The table's straight-ahead OCRs go into config.h, so they equal kin_lookup(0).
    files.update(board.render_board(robot, source_name, table))
    return files


def write_generated(files: dict[str, str | bytes], gen_dir: Path) -> list[Path]:
    """Write every file (all or none, gen_dir and its parents created), then remove the
    generated sources an earlier run left that this one does not produce."""
    gen_dir = Path(gen_dir)
    written = write_files(gen_dir, files, parents=True)
    for stale in gen_dir.glob("*.[ch]"):
        if stale.name not in files:
            stale.unlink()
    (gen_dir / ".generated").touch()
    return written


def source_name_for(robot_arg: str | None) -> str:
    """The robot file as named in banners: deterministic across clones and installs."""
    from .resources import default_robot
    return robot_arg or f"robots/{Path(default_robot()).name}"
