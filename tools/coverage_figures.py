"""Draw docs/figures/coverage_*.png and print the table of docs/coverage.md.

Every strategy on the two rooms the project measures itself on: an empty 3 m x 2 m room and a
4 m x 3 m room with a 0.8 m x 0.6 m table away from the walls, planned and evaluated with the
legs' motion model (omnigen.coverage). Run by `make figures`:

    python tools/coverage_figures.py robots/zheng2013.toml docs/figures
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import shapely

from omnigen import coverage as C, coverage_plot as P, room as R
from omnigen.errors import UserError
from omnigen.robot import load

ROOMS = {
    "empty": R.rectangle(3000, 2000, name="3 m x 2 m, empty"),
    "table": R.rectangle(4000, 3000, [shapely.box(1600, 1200, 2400, 1800)], name="4 m x 3 m, table 0.8 x 0.6 m"),
}


def main(robot_path: str, out_dir: str) -> None:
    robot = load(robot_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    print("| room | strategy | coverage | collision | min clearance | length | time | cusps | legs | plan time |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for key, room in ROOMS.items():
        best = None
        for strategy in (*C.STRATEGIES, "best"):
            t0 = time.perf_counter()
            try:
                p = best if strategy == "best" else C.plan(room, robot, strategy)
            except UserError as e:
                why = str(e).split(": ", 1)[-1].split(" (")[0]
                print(f"| {room.name} | {strategy} | not planned: {why} | | | | | | | |")
                continue
            dt = time.perf_counter() - t0
            if strategy != "best":
                if C._valid(p) and (best is None or C._pick([best, p]) is p):
                    best = p
                P.plot_plan(room, p, str(out / f"coverage_{key}_{strategy}.png"))
            s = p.summary()
            name = f"best = {p.strategy}" if strategy == "best" else strategy
            print(f"| {room.name} | {name} | {s['coverage_pct']:.1f} % | {s['collision_mm2']:.0f} mm² | "
                  f"{s['min_clearance_mm']:.1f} mm | {s['length_mm'] / 1000:.1f} m | {s['time_s']:.0f} s | "
                  f"{s['cusps']} | {s['legs']} | {'' if strategy == 'best' else f'{dt:.1f} s'} |")


if __name__ == "__main__":
    main(*sys.argv[1:3])
