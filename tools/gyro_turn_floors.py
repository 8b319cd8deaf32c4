"""How far the floor moves `omnigen calibrate gyro --turn`'s angle: the sensors robot's compiled
firmware co-simulated (omnigen.run.cosim.run, unpaced) drives the command's two circles (a left
and a right one at radius_min, 180° each at 120 mm/s, the heading hold off) on each floor of
FLOORS; the encoders' angle (omnigen.model.gyro_turn, as the command computes it from the physics'
encoder counts between rest and rest) is compared with the physics' true turn. The scale error
is that of the two circles' difference, which is what the command sets the scale from (a yaw
both circles get alike drops out of it, as it does from the gyro's reading).

    python tools/gyro_turn_floors.py docs/bringup.md        # make gyro-turn-floors, ~30 s
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from omnigen.gen import doc_sections  # noqa: E402
from omnigen.model import gyro_turn, true_robot  # noqa: E402
from omnigen.model import robot as robot_mod  # noqa: E402
from omnigen.model.chassis import MODULES  # noqa: E402
from omnigen.model import calibration  # noqa: E402
from omnigen.plan import paths, schedule  # noqa: E402
from omnigen.plan.compiled import compiled  # noqa: E402
from omnigen.run import cosim, sim  # noqa: E402
from omnigen.target import trim_q8  # noqa: E402
from omnigen.twin import settings  # noqa: E402

ROBOT_FILE = "robots/zheng2013_sensors.toml"
FLOORS = (
    ("the planner's (ideal)", ""),
    ("left motor 3 % fast", "[motor_gain]\nleft = 1.03\n"),
    ("side slip weight 1, not 100", "[contact]\nside_slip_weight = 1.0\n"),
    ("dynamic tyre", '[contact]\ntyre = "dynamic"\n'),
    ("random wheel slip 2 % (100 ms)", "seed = 1\n[wheel_slip]\nfraction = 0.02\ncorrelation_s = 0.1\n"),
    ("yaw 0.05 °/s while driving", "[yaw]\nrate_deg_s = 0.05\nat_rest = false\n"),
)
TURN_DEG, SPEED_MM_S = 180.0, 120
REFRESH_S = 0.2
BEGIN = "<!-- BEGIN GENERATED: gyro turn floors -->"
END = "<!-- END GENERATED: gyro turn floors -->"


def measure(robot, elf, text: str) -> dict:
    """The two circles on one floor: each circle's encoders' angle, the true one, the sides."""
    rb = compiled(robot)
    radius = math.ceil(rb.table.radius_min_mm)
    while calibration.kappa_q32(radius) > rb.table.kappa_max_q32:
        radius += 1
    step, a = calibration.step_q16(SPEED_MM_S), calibration.accel_q16(robot.drive.accel_mm_s2)
    ticks = calibration.plan_ticks(step, a, radius * math.radians(TURN_DEG))
    drive_s = ticks / calibration.TICK_HZ
    loop = next(s.id for s in settings.specs(robot) if s.setting.key == "imu.closed_loop")
    t, uart, marks = 11.0, [(10.8, f"set {loop} 0\n".encode())], []
    for r in (radius, -radius):
        uart.append((t, f"drive {r} 0\n".encode()))           # steer first, then roll
        start = t + 0.6
        k = 0
        while k * REFRESH_S < drive_s:
            uart.append((start + k * REFRESH_S, f"drive {r} {SPEED_MM_S}\n".encode()))
            k += 1
        uart.append((start + drive_s, f"drive {r} 0\n".encode()))
        end = start + drive_s + 1.5
        marks.append((r, start - 0.05, end))
        t = end + 0.2
    res = cosim.run(robot, elf, true_robot.parse(text, "<floor>"), time_s=t + 0.5, uart=uart)
    poses = res.poses
    cm = gyro_turn.mm_per_count(robot)
    trims = {m: trim_q8(robot.modules[m].trim_us) for m in MODULES}
    rev = {m: robot.modules[m].reversed for m in MODULES}
    out = []
    for r, t0, t1 in marks:
        p0 = min(poses, key=lambda p: abs(p.t_s - t0))
        p1 = min(poses, key=lambda p: abs(p.t_s - t1))
        counts = [p1.encoder_counts[i] - p0.encoder_counts[i] for i in (0, 1)]     # FL, FR: left, right
        deg = gyro_turn.steering_deg(robot, rb.table, calibration.kappa_q32(r), trims, rev)
        angle = gyro_turn.turn_angle(robot.geometry, deg, counts[0] * cm, counts[1] * cm, cm)
        out.append((angle, math.degrees(p1.theta_rad - p0.theta_rad)))
    (left, true_l), (right, true_r) = out
    enc = left.turn_deg - right.turn_deg
    true = true_l - true_r
    return {"left": (left.turn_deg, true_l, left.sides_off), "right": (right.turn_deg, true_r, right.sides_off),
            "scale_ppm": (enc / true - 1) * 1e6, "resolution_ppm": (left.resolution_deg + right.resolution_deg)
            / abs(enc) * 1e6, "radius_mm": radius}


def section(rows) -> str:
    lines = ["| floor | left circle: encoders / true | right circle: encoders / true | sides off (left, right) "
             "| the two circles' angle, off the true |", "|---|---|---|---|---|"]
    for name, m in rows:
        (le, lt, lo), (re_, rt, ro) = m["left"], m["right"]
        lines.append(f"| {name} | {le:+.3f}° / {lt:+.3f}° | {re_:+.3f}° / {rt:+.3f}° | {lo * 100:+.2f} %, "
                     f"{ro * 100:+.2f} % | {m['scale_ppm']:+.0f} ppm |")
    m = rows[0][1]
    return ("\n".join(lines) + f"\n\nradius {m['radius_mm']} mm, {TURN_DEG:g}° a circle at {SPEED_MM_S} mm/s; the "
            f"encoders' resolution bound over both circles: ±{m['resolution_ppm']:.0f} ppm "
            "(`make gyro-turn-floors`, tools/gyro_turn_floors.py).\n")


def main(doc: str | None) -> None:
    robot = robot_mod.load(ROBOT_FILE)
    elf = sim.firmware_for(robot, schedule.schedule_for(robot, paths.line(150.0)), ROBOT_FILE)
    rows = [(name, measure(robot, elf, text)) for name, text in FLOORS]
    body = section(rows)
    print(body)
    if doc:
        doc_sections.rewrite(doc, lambda text: doc_sections.replace_section(text, BEGIN, END, body, doc))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else None)
