"""The on-MCU float baseline of the benchmark: the paper's closed form in C with avr-libc math.

Generated from the float model's own sympy expressions (kinematics.SERVO_INNER/OUTER,
BD_INNER/OUTER), never hand-typed, so the baseline is the same model the tables are proved
against. It is written as a fair competitor: the robot's constants folded in, common
subexpressions shared (sympy.cse), two solves per curvature (inner and outer wheel at |R|)
carried to the four modules by symmetry, compiled -Os like the firmware. Same signature and
output as the table lookup (`kin_lookup`), so the benchmark calls both on the same inputs.
"""
from __future__ import annotations

import math

from ..model import kinematics
from .. import target
from ..model.chassis import MODULES
from ..gen.codegen import render
from ..plan.tables import ocr_limits

TICK_US = target.SERVO_TICK_US


def _float_printer():
    """C99 printer for single-precision math (sinf, atan2f, sqrtf; float literals). sympy loads
    here, not with the module: every omnigen command imports this one through the CLI."""
    from sympy.codegen.ast import float32, real
    from sympy.printing.c import C99CodePrinter

    class FloatPrinter(C99CodePrinter):
        def _print_Pow(self, expr):
            # x**2 as a multiply: avr-libc's powf would be a strawman.
            if expr.exp == 2:
                return f"({self._print(expr.base)}*{self._print(expr.base)})"
            return super()._print_Pow(expr)

    return FloatPrinter({"type_aliases": {real: float32}})


def _expressions(geometry):
    """The four model expressions with the robot's constants folded in: functions of r = |R|."""
    import sympy as sp
    subs = {kinematics.L: sp.Float(geometry.pivot_distance_mm, 17),
            kinematics.alpha: sp.Float(math.radians(geometry.pivot_angle_deg), 17),
            kinematics.l: sp.Float(geometry.link_mm, 17),
            kinematics.gamma: sp.Float(math.radians(geometry.link_wheel_angle_deg), 17)}
    names = ("servo_inner_rad", "bd_inner_mm", "servo_outer_rad", "bd_outer_mm")
    exprs = [sp.N(e.subs(subs), 15) for e in (kinematics.SERVO_INNER, kinematics.BD_INNER,
                                              kinematics.SERVO_OUTER, kinematics.BD_OUTER)]
    # One precision for every constant, so equal subexpressions are equal for cse.
    return names, [e.xreplace({f: sp.Float(f, 9) for f in e.atoms(sp.Float)}) for e in exprs]


def render_baseline(robot, source_name: str) -> dict[str, str]:
    """{"float_kin.c": C source} for `robot`: float_kin_lookup(kappa_q32, &cmd)."""
    import sympy as sp
    names, exprs = _expressions(robot.geometry)
    printer = _float_printer()
    temps, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("t"))
    body = [f"const float {sym} = {printer.doprint(val)};" for sym, val in temps]
    body += [f"const float {n} = {printer.doprint(e)};" for n, e in zip(names, reduced)]
    # Per module: OCR = pulse/tick - 1 with pulse = center + sign·deg·us_per_deg + trim; the
    # servo angle is (inner or outer FL solution) with the module's symmetry sign.
    modules = []
    for m in MODULES:
        mod = robot.modules[m]
        sign = -1.0 if mod.reversed else 1.0
        per_rad = sign * math.degrees(1.0) * robot.servo.us_per_deg / TICK_US
        offset = (robot.servo.center_pulse_us + mod.trim_us) / TICK_US - 1.0
        modules.append({"name": m, "per_rad": repr(per_rad) + "f", "offset": repr(offset) + "f"})
    ocr_min, ocr_max = ocr_limits(robot)
    straight_rad = math.radians(kinematics.straight_servo_deg(robot.geometry))
    text = render("float_kin.c.j2", source=source_name, robot=robot, body=body,
                  modules=modules, ocr_min=ocr_min, ocr_max=ocr_max,
                  straight_rad=repr(straight_rad) + "f")
    return {"float_kin.c": text}
