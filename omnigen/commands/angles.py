"""`omnigen angles`: servo angles, wheel headings and speed ratios for given radii."""
from __future__ import annotations

import math

from .. import kinematics
from ..cli import add_robot_arg, load_robot, print_json, radius_arg


def register(sub) -> None:
    p = sub.add_parser("angles", help="servo angles and wheel speed ratios for signed radii")
    add_robot_arg(p)
    p.add_argument("--radius", type=radius_arg, action="append", required=True, metavar="R",
                   help="signed radius in mm (R > 0 turns left; inf = straight); repeatable")
    p.add_argument("--json", action="store_true", help="print the JSON contract")
    p.set_defaults(func=run)


def angles_report(robot, radii_mm) -> dict:
    for radius in radii_mm:
        kinematics.check_radius(robot, radius)
    kappa = [0.0 if math.isinf(r) else 1.0 / r for r in radii_mm]
    st = kinematics.inverse(robot.geometry, kappa)
    results = []
    for j, radius in enumerate(radii_mm):
        results.append({
            "radius_mm": None if math.isinf(radius) else float(radius),
            "modules": {m: {"servo_deg": float(st.servo_deg[i, j]),
                            "heading_deg": float(st.heading_deg[i, j]),
                            "speed_ratio": float(st.speed_ratio[i, j])}
                        for i, m in enumerate(kinematics.MODULES)},
        })
    return {"robot": robot.name,
            "radius_min_mm": kinematics.radius_min_mm(robot),
            "radius_straight_mm": kinematics.radius_straight_mm(robot),
            "results": results}


def run(args) -> int:
    robot = load_robot(args)
    report = angles_report(robot, args.radius)
    if args.json:
        print_json(report)
        return 0
    print(f"robot {report['robot']}: radius_min_mm {report['radius_min_mm']:.2f}, "
          f"radius_straight_mm {report['radius_straight_mm']:.0f}")
    for res in report["results"]:
        r = res["radius_mm"]
        print(f"\nR = {'inf (straight)' if r is None else f'{r:g} mm'}")
        print(f"  {'module':<6} {'servo_deg':>10} {'heading_deg':>12} {'speed_ratio':>12} {'pulse_us':>9}")
        for m, v in res["modules"].items():
            pulse = float(kinematics.servo_pulse_us(robot, m, v["servo_deg"]))
            print(f"  {m:<6} {v['servo_deg']:>+10.3f} {v['heading_deg']:>+12.3f} "
                  f"{v['speed_ratio']:>12.4f} {pulse:>9.2f}")
    return 0
