"""`omnigen angles`: servo angles, wheel headings, speed ratios and pulses for given radii and
crab headings."""
from __future__ import annotations

import math

from ..model.chassis import MODULES
from ..errors import UserError
from .args import add_robot_arg, finite_float, load_robot, options_for, print_json, radius_arg


def register(sub) -> None:
    p = sub.add_parser("angles", help="servo angles, wheel speed ratios and pulses for signed radii and crab "
                                      "headings")
    add_robot_arg(p)
    p.add_argument("--radius-mm", "--radius", type=radius_arg, action="append", default=[], metavar="R",
                   help="signed radius in mm (R > 0 turns left; inf = straight, -500 or -inf as they are); "
                        "repeatable (no default: at least one --radius-mm or --crab-deg)")
    p.add_argument("--crab-deg", type=finite_float, action="append", default=[], metavar="PHI",
                   help="crab: every wheel at heading PHI degrees (> 0 to the left), the chassis translating "
                        "that way; repeatable, within the robot's crab range (the summary shows it; default: none)")
    p.add_argument("--json", action="store_true", help="print the JSON contract (default: a text table)")
    p.set_defaults(func=run)


def crab_report(robot, phi_deg: float) -> dict:
    """One crab heading: each module's servo angle and pulse (every wheel at phi, one speed), and
    the yaw the swing into it from straight ahead gives the chassis (the offset modules' contact
    points swing about their servo axes), which the swing back to straight ahead returns."""
    from ..model import kinematics      # numpy: the command's, not the parser's
    from ..plan import legs
    servo = kinematics.crab_servo_deg(robot.geometry, [phi_deg])[:, 0]
    straight = kinematics.straight_servo_by_module_deg(robot.geometry)
    yaw = legs.swing(robot, straight, servo).theta_rad[-1]
    return {"crab_deg": float(phi_deg), "swing_yaw_deg": math.degrees(float(yaw)),
            "modules": {m: {"servo_deg": float(servo[i]), "heading_deg": float(phi_deg), "speed_ratio": 1.0,
                            "pulse_us": float(kinematics.servo_pulse_us(robot, m, servo[i]))}
                        for i, m in enumerate(MODULES)}}


def check_crab(robot, phi_deg: float, crab_range_deg: float) -> None:
    if abs(phi_deg) > crab_range_deg + 1e-9:
        raise UserError(f"--crab-deg: {phi_deg:g}° is beyond the crab range of {robot.name} (got {phi_deg:g}; "
                        f"expected within ±{crab_range_deg:.2f}°: every servo at its straight-ahead angle ± PHI "
                        "stays within servo.max_deg and the pulse limits for any trim)")


def angles_report(robot, radii_mm, crabs_deg=()) -> dict:
    from ..model import kinematics
    from ..model.robot import GEOMETRY_FORMS, bench_geometry
    crab_range = kinematics.crab_range_deg(robot)
    for phi in crabs_deg:
        check_crab(robot, phi, crab_range)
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
    g = robot.geometry
    return {"robot": robot.name,
            "geometry": {"paper": {k: float(getattr(g, k)) for k in GEOMETRY_FORMS["paper"]},
                         "bench": bench_geometry(g)},
            "radius_min_mm": kinematics.radius_min_mm(robot),
            "radius_straight_mm": kinematics.radius_straight_mm(robot),
            "crab_range_deg": crab_range,
            "results": results,
            "crab": [crab_report(robot, phi) for phi in crabs_deg]}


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


def _radius_title(radius_mm) -> str:
    return "R = inf (straight)" if radius_mm is None else f"R = {radius_mm:g} mm"


def run(args) -> int:
    if not args.radius_mm and not args.crab_deg:
        raise UserError("angles: nothing to compute (got neither --radius-mm nor --crab-deg; expected e.g. "
                        "--radius-mm 500 or --crab-deg 10)")
    robot = load_robot(args)
    with options_for(args, radius_mm="radius_mm"):
        report = angles_report(robot, args.radius_mm, args.crab_deg)
    if args.json:
        print_json(report)
        return 0
    print(f"robot {report['robot']}: radius_min_mm {report['radius_min_mm']:.2f}, "
          f"radius_straight_mm {report['radius_straight_mm']:.0f}, crab_range_deg ±{report['crab_range_deg']:.2f}")
    for form, keys in report["geometry"].items():
        print(f"  geometry, {form} form: " + ", ".join(f"{k} {v:.6g}" for k, v in keys.items())
              + (" (between the steering axes)" if form == "bench" else ""))
    from ..model import kinematics
    print(f"  radius_min set by {kinematics.radius_min_cause(robot)}")
    shown = [(res, _radius_title(res["radius_mm"])) for res in report["results"]]
    shown += [(res, f"crab {res['crab_deg']:+g}° (the swing into it yaws the chassis {res['swing_yaw_deg']:+.2f}°; "
                    "the swing back returns it)") for res in report["crab"]]
    for res, title in shown:
        print(f"\n{title}")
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
