"""`omnigen angles`: servo angles, wheel headings, speed ratios and pulses for given radii."""
from __future__ import annotations

import math

from .. import kinematics
from ..chassis import MODULES
from .args import add_robot_arg, load_robot, options_for, print_json, radius_arg


def register(sub) -> None:
    p = sub.add_parser("angles", help="servo angles, wheel speed ratios and pulses for signed radii")
    add_robot_arg(p)
    p.add_argument("--radius-mm", "--radius", type=radius_arg, action="append", required=True, metavar="R",
                   help="signed radius in mm (R > 0 turns left; inf = straight, -500 or -inf as they are); "
                        "repeatable (no default: at least one)")
    p.add_argument("--json", action="store_true", help="print the JSON contract (default: a text table)")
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
                            "speed_ratio": float(st.speed_ratio[i, j]),
                            "pulse_us": float(kinematics.servo_pulse_us(robot, m, st.servo_deg[i, j]))}
                        for i, m in enumerate(MODULES)},
        })
    return {"robot": robot.name,
            "radius_min_mm": kinematics.radius_min_mm(robot),
            "radius_straight_mm": kinematics.radius_straight_mm(robot),
            "results": results}


def beyond_limits(robot, module: str, values: dict) -> list[str]:
    """Why a module's command cannot be carried out as computed (empty when it can)."""
    sv = robot.servo
    notes = []
    if abs(values["servo_deg"]) > sv.max_deg * (1 + 1e-12):
        notes.append(f"servo {values['servo_deg']:+.3f}° beyond servo.max_deg ±{sv.max_deg:g}°")
    pulse = values["pulse_us"]
    if pulse > sv.pulse_max_us:
        notes.append(f"pulse {pulse:.2f} µs beyond servo.pulse_max_us {sv.pulse_max_us:g} µs (after trim "
                     f"{robot.modules[module].trim_us:g} µs): the firmware clamps it there")
    elif pulse < sv.pulse_min_us:
        notes.append(f"pulse {pulse:.2f} µs below servo.pulse_min_us {sv.pulse_min_us:g} µs (after trim "
                     f"{robot.modules[module].trim_us:g} µs): the firmware clamps it there")
    return notes


def run(args) -> int:
    robot = load_robot(args)
    with options_for(args, radius_mm="radius_mm"):
        report = angles_report(robot, args.radius_mm)
    if args.json:
        print_json(report)
        return 0
    print(f"robot {report['robot']}: radius_min_mm {report['radius_min_mm']:.2f}, "
          f"radius_straight_mm {report['radius_straight_mm']:.0f}")
    for res in report["results"]:
        r = res["radius_mm"]
        print(f"\nR = {'inf (straight)' if r is None else f'{r:g} mm'}")
        print(f"  {'module':<6} {'servo_deg':>10} {'heading_deg':>12} {'speed_ratio':>12} {'pulse_us':>9}")
        notes = []
        for m, v in res["modules"].items():
            why = beyond_limits(robot, m, v)
            notes += [f"  ! {m}: {w}" for w in why]
            print(f"  {m:<6} {v['servo_deg']:>+10.3f} {v['heading_deg']:>+12.3f} "
                  f"{v['speed_ratio']:>12.4f} {v['pulse_us']:>9.2f}{' !' if why else ''}")
        for note in notes:
            print(note)
    return 0
