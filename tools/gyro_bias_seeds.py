"""The gyro bias estimate's effect on the closed-loop rooms, over the gyro noise's seeds.

Co-simulates the sensors robot (robots/zheng2013_sensors.toml) in the rooms of docs/control.md
with the gyro's noise floor (0.05 °/s rms, docs/control.md) for each seed of the true-robot file,
`run` sent after the boot's bias plus a rest of REST_S seconds (the firmware takes every read at
rest into the bias), and prints each run's coverage, area outside the floor and end off (distance,
heading), then each room's worst and rms end heading. docs/control.md states what it measured:

    python tools/gyro_bias_seeds.py [--seeds 0-4] [--rest-s 0,30] [--rooms empty,table] [--jobs 2]
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import control_figures as CF  # noqa: E402  (the rooms, their schedules and the noise floor)

from omnigen.model import drive_model as dm  # noqa: E402
from omnigen.model import true_robot  # noqa: E402
from omnigen.model.robot import load  # noqa: E402
from omnigen.run import cosim, sim  # noqa: E402

SENSORS = "robots/zheng2013_sensors.toml"


def _job(job) -> tuple:
    room, seed, rest_s, bias_deg_s = job
    robot = load(SENSORS)
    sched = CF._schedule(robot, room)
    elf = str(sim.firmware_for(robot, sched, SENSORS))
    text = f"seed = {seed}\n[gyro]\nbias_deg_s = {bias_deg_s!r}\nnoise_deg_s = {CF.GYRO_NOISE_DEG_S!r}\n"
    tr = true_robot.parse(text, f"<seed {seed}>")
    r = cosim.run_firmware(robot, sched, elf, dm.ServoModel.from_robot(robot), true=tr,
                           run_at=cosim.RUN_AT_IMU_S + rest_s).report()
    return room, seed, rest_s, bias_deg_s, r, sched.duration_s


def _seeds(text: str) -> list[int]:
    """"A-B" or "A": the true-robot file's seeds (0 to its maximum)."""
    a, _, b = text.partition("-")
    try:
        lo, hi = int(a), int(b or a)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a seed range: give A-B or A, e.g. 0-4") from None
    if not 0 <= lo <= hi <= true_robot.SEED_MAX:
        raise argparse.ArgumentTypeError(f"{text!r}: the seeds must be 0 <= A <= B <= {true_robot.SEED_MAX}")
    return list(range(lo, hi + 1))


def _rests(text: str) -> list[float]:
    """"0,30,60": the rests before `run` in seconds, each 0 to 600."""
    try:
        out = [float(t) for t in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a list of seconds: give e.g. 0,60") from None
    if not all(0 <= t <= 600 for t in out):
        raise argparse.ArgumentTypeError(f"{text!r}: each rest must be 0 to 600 s")
    return out


def _bias(text: str) -> float:
    try:
        b = float(text)
    except ValueError:
        b = math.nan
    if not -10 <= b <= 10:
        raise argparse.ArgumentTypeError(f"{text!r}: give the gyro's bias in °/s, -10 to 10")
    return b


def _rooms(text: str) -> list[str]:
    out = text.split(",")
    if not all(r in CF.ROOMS for r in out):
        raise argparse.ArgumentTypeError(f"{text!r}: the rooms are {', '.join(CF.ROOMS)} (comma-separated)")
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=_seeds, default="0-4", help="the true robot's seeds, A-B")
    ap.add_argument("--rest-s", type=_rests, default="0", help="rests before `run` after the boot's bias, s")
    ap.add_argument("--rooms", type=_rooms, default="empty,table")
    ap.add_argument("--bias-deg-s", type=_bias, default=0.0, help="the gyro's bias besides its noise")
    ap.add_argument("--jobs", type=int, choices=range(1, 9), default=2, metavar="1..8")
    a = ap.parse_args(argv)
    jobs = [(room, seed, rest, a.bias_deg_s) for rest in a.rest_s for room in a.rooms for seed in a.seeds]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.jobs) as pool:
        done = list(pool.map(_job, jobs))
    print("| room | rest before `run` | seed | coverage | outside / collision | end off |")
    print("|---|---|---|---|---|---|")
    for room, seed, rest_s, bias, r, dur in done:
        print(f"| {CF.ROOMS[room].name} ({dur:.0f} s) | {rest_s:g} s | {seed} | {r['coverage_pct']:.1f} % | "
              f"{r['collision_mm2']:,.0f} mm² | {r['end_offset_mm']:.0f} mm / {r['end_heading_deg']:+.2f}° |")
    for rest in sorted({j[2] for j in jobs}):
        for room in a.rooms:
            h = [r["end_heading_deg"] for rm, _, rs, _, r, _ in done if rm == room and rs == rest]
            d = [r["end_offset_mm"] for rm, _, rs, _, r, _ in done if rm == room and rs == rest]
            print(f"{CF.ROOMS[room].name}, rest {rest:g} s: end heading worst {max(map(abs, h)):.2f}°, "
                  f"rms {math.sqrt(sum(x * x for x in h) / len(h)):.2f}°; end off worst {max(d):.0f} mm")
    print(f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)


if __name__ == "__main__":
    main()
