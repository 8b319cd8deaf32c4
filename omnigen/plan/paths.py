"""Path sources: a curve the user describes -> arc-length samples with signed curvature.

Every source ends as a `Path`: uniform arc-length samples s_mm (spacing <= 1 mm) with the
exact position, heading and signed curvature of the curve at each sample (kappa > 0 turns
left). Curves given by a parameter t go through one sampler: derivatives
x', y', x'', y'' (closed forms, sympy, or the smoothing spline), a fine t grid for the arc
length (cumulative Simpson, `cumulative_simpson`), then the curve evaluated again at the t of each uniform s.

Sources: Archimedean spiral (the paper's coverage run), circle, line, figure eight, lane
change, sympy expressions y = f(x), parametric (x(t), y(t)), polar r(theta), and CSV
waypoints joined by a cubic smoothing spline (scipy's splprep: C2, so curvature-continuous).

Bad input raises ParamError naming the function's parameter (`radius_mm`, `y_expr`, `x_range`,
...; the CLI renames it to the option the user typed): unparsable expression, unknown symbol,
empty or reversed range, NaN/inf values, a pole or jump, a cusp or a zero-speed point, an
unusable CSV. `Path.option` names the parameters that defined a path, for later messages.
"""
from __future__ import annotations

import csv
import itertools
import keyword
import math
import re
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path as FsPath

import numpy as np

from .. import inputs
from ..errors import ParamError

MAX_SPACING_MM = 1.0        # sample spacing ceiling: chord error kappa*h^2/8 < 1e-4 mm at R = 1 m
MIN_SAMPLES = 2001          # short paths are sampled finer than 1 mm
UNDERSAMPLED_FRACTION = 0.01  # of the fine steps failing the cusp or jump checks: a curve too long to sample
MAX_LENGTH_MM = 65_000.0    # the schedule's position is uint32 mm*2^16 (65.5 m); no longer paths
# the shortest path planned: below ~0.1 mm no schedule step is left, and a circle of 1e-20 mm
# radius sampled its 2001 points so close that the follower's window overflowed (a traceback)
MIN_LENGTH_MM = 1.0
FINE_PER_SAMPLE = 4         # t-grid points per output sample for the arc-length integral
CUSP_TURN_RAD = 0.5         # heading change between adjacent fine t samples that means a cusp


@dataclass(frozen=True)
class Path:
    """A curve sampled uniformly in arc length. Arrays have shape (N,)."""
    description: str            # one line, echoed into generated files
    option: str                 # what defined it, for messages: the source's parameters, or the
                                # command-line options once the CLI has named them
    s_mm: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    heading_rad: np.ndarray     # unwrapped tangent direction
    kappa_per_mm: np.ndarray    # signed curvature, > 0 turns left
    # the points a user gave (CSV waypoints, (N, 2) mm), drawn on plots and measured against
    # the plan; None for a path given by a formula
    waypoints_mm: np.ndarray | None = field(default=None, compare=False, repr=False)

    @property
    def length_mm(self) -> float:
        return float(self.s_mm[-1])

    @property
    def spacing_mm(self) -> float:
        return float(self.s_mm[1] - self.s_mm[0])

    @property
    def pose0(self) -> tuple[float, float, float]:
        return float(self.x_mm[0]), float(self.y_mm[0]), float(self.heading_rad[0])


def sample_count(length_mm: float) -> int:
    """Samples for a path of this length: spacing <= MAX_SPACING_MM and >= MIN_SAMPLES."""
    return max(MIN_SAMPLES, int(math.ceil(length_mm / MAX_SPACING_MM)) + 1)


def _check_length(length_mm: float, param) -> None:
    if math.isnan(length_mm) or length_mm <= 0:
        raise ParamError(param, f"the path has no length (got {length_mm:g} mm; expected > 0)")
    if length_mm < MIN_LENGTH_MM:
        raise ParamError(param, f"the path is too short to schedule (got {length_mm:.3g} mm; expected at least "
                         f"{MIN_LENGTH_MM:g} mm: lengths are in mm)")
    if length_mm > MAX_LENGTH_MM:      # inf too: a length beyond a double's range
        raise ParamError(param, f"the path is {length_mm / 1000:.4g} m long, beyond the schedule "
                         f"format's range (got {length_mm:.6g} mm; expected <= {MAX_LENGTH_MM:.0f} mm)")


# ---- curves given by a parameter ---------------------------------------------------------------
@dataclass(frozen=True)
class ParametricCurve:
    """x(t), y(t) and their first and second derivatives, each a numpy function of t."""
    x: object
    y: object
    dx: object
    dy: object
    ddx: object
    ddy: object


def _evaluate(fn, t, param, tname: str):
    with np.errstate(all="ignore"):
        try:
            v = np.asarray(fn(t))
        except Exception as e:     # noqa: BLE001 - a function numpy cannot evaluate, whatever it raises
            raise ParamError(param, f"cannot evaluate the curve numerically ({type(e).__name__}: {' '.join(str(e).split())[:60]}; "
                             "expected elementary functions)") from None
    if np.iscomplexobj(v):          # (-8)^(1/3), sqrt(-1): numpy's value is complex
        off = np.broadcast_to(v.imag != 0, t.shape)
        if off.any():
            raise ParamError(param, f"not a real number at {tname} = {t[np.argmax(off)]:.6g} (got a complex "
                             "value; expected a real curve over the whole range, e.g. -cbrt(8) for (-8)^(1/3))")
        v = v.real
    v = np.broadcast_to(v, t.shape).astype(float)
    bad = ~np.isfinite(v)
    if bad.any():
        raise ParamError(param, f"not a finite number at {tname} = {t[np.argmax(bad)]:.6g} (got NaN or "
                         f"inf; expected a curve defined over the whole range)")
    return v


def _check_continuous(t, bad, param, tname: str) -> None:
    """Raise for the first pole or jump of `bad`, _discontinuities' mask."""
    if bad.any():
        i = int(np.argmax(bad))
        raise ParamError(param, f"not continuous near {tname} = {(t[i] + t[i + 1]) / 2:.6g} (got a pole or a "
                         f"jump between {tname} = {t[i]:.6g} and {t[i + 1]:.6g}: the value leaps where its "
                         "derivative does not; expected a curve continuous over the whole range)")


def _discontinuities(t, values, derivatives) -> np.ndarray:
    """A pole or a jump between two fine samples: the step of x (or y) from one to the next
    disagrees with its derivative at both ends. Where the derivative has one sign at both ends
    a curve the grid resolves moves that way, by at most a few times the larger of the two
    over the step; across tan's pole at pi/2 the value falls from +1/h to -1/h while the
    derivative stays positive."""
    h = np.diff(t)
    speed = np.hypot(*derivatives)
    floor = 1e-3 * np.minimum(speed[:-1], speed[1:])     # rounding noise where a component is ~0
    bad = np.zeros(len(h), dtype=bool)
    # a curve of 1e300 mm overflows a product to inf, whose sign still holds: no warning line
    # before the length's error
    with np.errstate(over="ignore", invalid="ignore"):
        for v, d in zip(values, derivatives):
            rate = np.diff(v) / h
            a, b = d[:-1], d[1:]
            one_sign = a * b > 0
            backwards = one_sign & (rate * a < 0) & (np.abs(rate) > floor)
            leap = one_sign & (np.abs(rate) > 4 * np.maximum(np.abs(a), np.abs(b)) + floor)
            bad |= backwards | leap
    return bad


def from_parametric(curve: ParametricCurve, t0: float, t1: float, *, param, tname: str,
                    description: str) -> Path:
    """Sample a parametric curve uniformly in arc length from t0 to t1 (t0 < t1). `param`
    (a name or a tuple of names) is what errors about the whole curve blame."""
    n_fine = 40_001
    for _ in range(2):                  # a second pass when the curve turns out longer
        t = np.linspace(t0, t1, n_fine)
        dx, dy = _evaluate(curve.dx, t, param, tname), _evaluate(curve.dy, t, param, tname)
        speed = np.hypot(dx, dy)
        # the tangent turning back or jumping: a cusp, a corner (abs(x)) or a pole of even order
        turn = np.abs(np.angle(np.exp(1j * np.diff(np.arctan2(dy, dx)))))
        cusp = turn > CUSP_TURN_RAD
        jumps = _discontinuities(t, (_evaluate(curve.x, t, param, tname), _evaluate(curve.y, t, param, tname)),
                                 (dx, dy))
        with np.errstate(over="ignore", invalid="ignore"):
            s_fine = cumulative_simpson(speed, t)
        length = float(s_fine[-1])
        # a cusp, a pole or a jump is a few samples; most of them failing is a curve far longer
        # than the samples resolve (a circle over 0:1e6 rad, a spiral of 1e9 turns): its length,
        # not a cusp, is what is wrong
        if max(cusp.mean(), jumps.mean()) > UNDERSAMPLED_FRACTION and not length <= MAX_LENGTH_MM:
            _check_length(length, param)
        if cusp.any():
            where = t[np.argmax(cusp)]
            raise ParamError(param, f"the curve has a cusp, a corner or a pole near {tname} = {where:.6g} (got "
                             f"its tangent turning by more than {CUSP_TURN_RAD:g} rad between two of {n_fine} "
                             f"samples; expected a regular curve: (dx/d{tname}, dy/d{tname}) continuous and != 0)")
        _check_continuous(t, jumps, param, tname)
        _check_length(length, param)
        needed = FINE_PER_SAMPLE * sample_count(length)
        if needed <= n_fine:
            break
        n_fine = needed
    peak = float(np.max(speed))
    slow = speed <= 1e-9 * peak
    if slow.any():
        raise ParamError(param, f"the curve stops near {tname} = {t[np.argmax(slow)]:.6g} (got a zero "
                         f"velocity; expected a regular curve: (dx/d{tname}, dy/d{tname}) != 0)")
    if np.any(np.diff(s_fine) <= 0):
        raise ParamError(param, f"arc length does not grow along {tname} (got a degenerate curve; "
                         "expected a regular curve)")

    n = sample_count(length)
    s = np.linspace(0.0, length, n)
    ts = np.interp(s, s_fine, t)
    ts[0], ts[-1] = t0, t1
    x = _evaluate(curve.x, ts, param, tname)
    y = _evaluate(curve.y, ts, param, tname)
    dx, dy = _evaluate(curve.dx, ts, param, tname), _evaluate(curve.dy, ts, param, tname)
    ddx, ddy = _evaluate(curve.ddx, ts, param, tname), _evaluate(curve.ddy, ts, param, tname)
    sp2 = dx * dx + dy * dy
    kappa = (dx * ddy - dy * ddx) / (sp2 * np.sqrt(sp2))      # signed: > 0 turns left
    heading = np.unwrap(np.arctan2(dy, dx))
    if not np.all(np.isfinite(kappa)):
        raise ParamError(param, "curvature is not finite (got NaN or inf; expected a regular curve)")
    return Path(description, _names(param), s, x, y, heading, kappa)


def cumulative_simpson(f: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The integral of f over t from t[0] to each t[i] (Simpson's rule over every pair of
    intervals, each interval's share taken from the parabola through the three points that
    begin it, the last one's from the three that end it) -- the value scipy.integrate's
    cumulative_simpson(f, x=t, initial=0) gives, to the last bit, without importing
    scipy.integrate (which costs more than generating a schedule's path)."""
    h = np.diff(t)

    def first_of_three(y, dx):
        # over [t0, t1] of the parabola through (t0, y0), (t1, y1), (t2, y2); dx: the widths
        a, b = dx[:-1], dx[1:]
        ab = a + b
        r, q = a / ab, a / b
        rq = r * q
        return a / 6 * ((3 - r) * y[:-2] + (3 + rq + r) * y[1:-1] + -rq * y[2:])

    forward = first_of_three(f, h)
    backward = np.flip(first_of_three(np.flip(f), np.flip(h)))
    parts = np.empty(len(h))
    parts[:-1:2] = forward[::2]
    parts[1::2] = backward[::2]
    parts[-1] = backward[-1]
    return np.concatenate([[0.0], np.cumsum(parts) + 0.0])


def _names(param) -> str:
    return param if isinstance(param, str) else "/".join(param)


# ---- closed-form sources -------------------------------------------------------------------------
def spiral(spacing_mm: float, turns: float) -> Path:
    """Archimedean spiral r = b*theta from its centre outward, counter-clockwise (turning left);
    b = spacing/(2 pi), so neighbouring turns are `spacing_mm` apart."""
    if not (math.isfinite(spacing_mm) and spacing_mm > 0):
        raise ParamError("spacing_mm", f"not a positive length (got {spacing_mm!r}; expected > 0 mm)", spacing_mm)
    if not (math.isfinite(turns) and turns > 0):
        raise ParamError("turns", f"not a positive number of turns (got {turns!r}; expected > 0)", turns)
    # its length in closed form first: a spiral of 1e9 turns samples every 25,000th turn at one
    # angle, which looks like a cusp at the centre rather than 8e20 mm of path
    with np.errstate(over="ignore", invalid="ignore"):
        length = float(spiral_arc_length_mm(spacing_mm, 2 * math.pi * turns))
    if not length <= MAX_LENGTH_MM:
        _check_length(length, ("spacing_mm", "turns"))
    b = spacing_mm / (2 * math.pi)
    c, s_ = np.cos, np.sin
    curve = ParametricCurve(
        x=lambda t: b * t * c(t), y=lambda t: b * t * s_(t),
        dx=lambda t: b * (c(t) - t * s_(t)), dy=lambda t: b * (s_(t) + t * c(t)),
        ddx=lambda t: b * (-2 * s_(t) - t * c(t)), ddy=lambda t: b * (2 * c(t) - t * s_(t)))
    return from_parametric(curve, 0.0, 2 * math.pi * turns, param=("spacing_mm", "turns"), tname="theta",
                           description=f"Archimedean spiral, spacing {spacing_mm:.3f} mm, {turns:g} turns")


def spiral_arc_length_mm(spacing_mm: float, theta) -> np.ndarray:
    """Closed-form arc length of r = b*theta from 0 (for tests and docs)."""
    b = spacing_mm / (2 * math.pi)
    th = np.asarray(theta, dtype=float)
    return b / 2 * (th * np.sqrt(1 + th * th) + np.arcsinh(th))


def from_curvature(description: str, param, length_mm: float, kappa_of_s, odd: bool = False) -> Path:
    """A path of known curvature kappa(s) (1/mm, s in mm from the start at the origin heading
    +x), integrated exactly (constant-curvature pieces); `param` names the parameter(s) a bad
    length blames. odd: an odd sample count, so the middle of the path is a sample (figure
    eight's crossing)."""
    _check_length(length_mm, param)
    n = sample_count(length_mm)
    s = np.linspace(0.0, length_mm, n + (odd and n % 2 == 0))
    kappa = kappa_of_s(s)
    x, y, th = integrate_arcs(np.diff(s), kappa, (0.0, 0.0, 0.0), per_step=kappa_of_s(s[:-1] + np.diff(s) / 2))
    return Path(description, param, s, x, y, th, kappa)


def line(length_mm: float) -> Path:
    if not (math.isfinite(length_mm) and length_mm > 0):
        raise ParamError("length_mm", f"not a positive length (got {length_mm!r}; expected > 0 mm)", length_mm)
    return from_curvature(f"straight line, {length_mm:g} mm", "length_mm", length_mm, lambda s: np.zeros_like(s))


def circle(radius_mm: float) -> Path:
    """One full circle, starting at the origin heading +x; R > 0 turns left, R < 0 right."""
    if not math.isfinite(radius_mm) or radius_mm == 0:
        raise ParamError("radius_mm", f"not a signed radius (got {radius_mm!r}; expected a non-zero number of "
                         "mm, > 0 turns left)", radius_mm)
    return from_curvature(f"circle, radius {radius_mm:g} mm", "radius_mm", 2 * math.pi * abs(radius_mm),
                 lambda s: np.full_like(s, 1.0 / radius_mm))


def figure8(radius_mm: float) -> Path:
    """Two full circles of radius |R| through the origin: the first turning towards sign(R), then
    the other way. Curvature steps from +1/R to -1/R at the crossing."""
    if not math.isfinite(radius_mm) or radius_mm == 0:
        raise ParamError("radius_mm", f"not a signed radius (got {radius_mm!r}; expected a non-zero number of "
                         "mm, > 0 starts turning left)", radius_mm)
    half = 2 * math.pi * abs(radius_mm)
    return from_curvature(f"figure eight, two circles of radius {radius_mm:g} mm", "radius_mm", 2 * half,
                 lambda s: np.where(s <= half, 1.0, -1.0) / radius_mm, odd=True)


def lane_change(offset_mm: float, length_mm: float) -> Path:
    """y(x) = offset*(u - sin(2 pi u)/(2 pi)), u = x/length: straight at both ends (y' = y'' = 0)."""
    if not math.isfinite(offset_mm) or offset_mm == 0:
        raise ParamError("offset_mm", f"not a lateral offset (got {offset_mm!r}; expected a non-zero number "
                         "of mm, > 0 to the left)", offset_mm)
    if not (math.isfinite(length_mm) and length_mm > 0):
        raise ParamError("length_mm", f"not a positive length (got {length_mm!r}; expected > 0 mm for "
                         "the lane change)", length_mm)
    k = 2 * math.pi / length_mm
    a = offset_mm / length_mm
    curve = ParametricCurve(
        x=lambda t: t, y=lambda t: a * (t - np.sin(k * t) / k),
        dx=lambda t: np.ones_like(t), dy=lambda t: a * (1 - np.cos(k * t)),
        ddx=lambda t: np.zeros_like(t), ddy=lambda t: a * k * np.sin(k * t))
    return from_parametric(curve, 0.0, length_mm, param=("offset_mm", "length_mm"), tname="x",
                           description=f"lane change, offset {offset_mm:g} mm over {length_mm:g} mm")


# ---- sympy expressions ---------------------------------------------------------------------------
_ALLOWED_CHARS = re.compile(r"^[0-9A-Za-z+\-*/^()., \t]*$")
_ATTRIBUTE = re.compile(r"[A-Za-z)]\s*\.|\.\s*[A-Za-z]")   # x.attr, (..).attr, 1.e5
_FUNCTION_NAMES = ("sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh",
                   "asinh", "acosh", "atanh", "exp", "log", "sqrt", "cbrt")


def _namespace():
    import sympy as sp
    ns = {name: getattr(sp, name) for name in _FUNCTION_NAMES}
    ns.update(ln=sp.log, abs=sp.Abs, Abs=sp.Abs, pi=sp.pi, e=sp.E, E=sp.E)
    return ns


MAX_EXPRESSION_CHARS = 500


def _check_powers(expr, text: str, param, expected: str) -> None:
    """A power of numbers beyond a double's range, refused before sympy computes it exactly.
    Inner powers first (post-order), so an outer one is only evaluated (mpmath, not exact) when
    its parts are in range."""
    import sympy as sp
    for node in sp.postorder_traversal(expr):
        if not (isinstance(node, sp.Pow) and node.base.is_number and node.exp.is_number):
            continue
        value = node.evalf(15)
        if value == 0:
            continue
        try:
            magnitude = abs(complex(value))
        except OverflowError:
            magnitude = math.inf
        except (TypeError, ValueError):     # zoo, nan: the checks after parsing name them
            continue
        if not sys.float_info.min <= magnitude <= sys.float_info.max:     # 10^-10^10 too
            raise ParamError(param, f"a number beyond a double's range in {text!r} (got {node}; expected "
                             f"{expected} whose numbers stay within 2.2e-308..1.8e308)")


def parse_expression(text: str, variable: str | None, param: str):
    """A sympy expression in `variable` (None: a constant), from a restricted namespace."""
    import sympy as sp
    from sympy.core.function import AppliedUndef
    from sympy.parsing.sympy_parser import convert_xor, parse_expr, standard_transformations

    expected = f"an expression in {variable}" if variable else "a number (pi allowed)"
    if not isinstance(text, str) or not text.strip():
        raise ParamError(param, f"empty expression (got {text!r}; expected {expected})")
    if len(text) > MAX_EXPRESSION_CHARS:
        raise ParamError(param, f"cannot parse {text[:40]!r}... (got {len(text)} characters; expected {expected} "
                         f"of at most {MAX_EXPRESSION_CHARS}, e.g. 100*sin(x/200))")
    if not _ALLOWED_CHARS.match(text) or _ATTRIBUTE.search(text):
        raise ParamError(param, f"cannot parse {text!r} (got characters outside numbers, names, "
                         f"+ - * / ^ ( ) and ','; expected {expected}, e.g. 100*sin(x/200))")
    # Python's own words parse: `x if x else 1` was the curve x, `x or 1` a Python truth value
    words = [w for w in re.findall(r"[A-Za-z_][A-Za-z0-9_]*", text) if keyword.iskeyword(w)]
    if words:
        raise ParamError(param, f"cannot parse {text!r} (got the Python word {words[0]!r}; expected {expected} of "
                         "numbers, names and + - * / ^ ( ), e.g. 100*sin(x/200))")
    local = _namespace()
    if variable:
        local[variable] = sp.Symbol(variable, real=True)
    glob = {"__builtins__": {}, "Integer": sp.Integer, "Float": sp.Float, "Rational": sp.Rational,
            "Symbol": sp.Symbol, "Function": sp.Function}
    try:
        # unevaluated first: sympy evaluates 10^10^10 exactly, ten billion digits (it hung)
        _check_powers(parse_expr(text, local_dict=local, evaluate=False,
                                 global_dict={**glob, "Add": sp.Add, "Mul": sp.Mul, "Pow": sp.Pow},
                                 transformations=standard_transformations + (convert_xor,)), text, param, expected)
        expr = parse_expr(text, local_dict=local, global_dict=glob,
                          transformations=standard_transformations + (convert_xor,))
    except ParamError:
        raise
    except Exception as e:      # sympy raises many kinds (SyntaxError, TokenError, TypeError, ...)
        raise ParamError(param, f"cannot parse {text!r} ({type(e).__name__}; expected {expected}, "
                         "e.g. 100*sin(x/200))") from None
    if not isinstance(expr, sp.Expr):
        raise ParamError(param, f"not an expression {text!r} (got a {type(expr).__name__}; expected "
                         f"{expected})")
    undefined = sorted(str(f.func) for f in expr.atoms(AppliedUndef))
    if undefined:
        raise ParamError(param, f"unknown function {undefined[0]!r} in {text!r} (expected one of "
                         f"{', '.join(_FUNCTION_NAMES)}, ln, abs)")
    unknown = sorted(str(sym) for sym in expr.free_symbols if str(sym) != variable)
    if unknown:
        raise ParamError(param, f"unknown symbol {unknown[0]!r} in {text!r} (expected {expected}; "
                         "constants: pi, e)")
    if expr.has(sp.zoo, sp.oo, -sp.oo, sp.nan):
        raise ParamError(param, f"not finite {text!r} (got {expr}; expected {expected} with a finite value)")
    return expr


def parse_range(text: str, param: str) -> tuple[float, float]:
    """'A:B' with A < B, each a number or a constant expression such as 2*pi."""
    parts = str(text).split(":")
    if len(parts) != 2:
        raise ParamError(param, f"not a range (got {text!r}; expected START:END, e.g. 0:500 or "
                         "-100:100)")
    ends = []
    for part in parts:
        expr = parse_expression(part, None, param)
        value = float(expr.evalf()) if expr.is_real is not False else float("nan")
        if not math.isfinite(value):
            raise ParamError(param, f"not a finite range end (got {part!r}; expected a number)")
        ends.append(value)
    a, b = ends
    if a == b:
        raise ParamError(param, f"empty range (got {text!r}; expected START < END)")
    if a > b:
        raise ParamError(param, f"reversed range (got {text!r}; expected START < END, e.g. {parts[1]}:{parts[0]})")
    return a, b


def _dirac_delta(x, *order):
    return np.zeros_like(np.asarray(x, dtype=float))


def _lambdify(expr, variable: str, param):
    import sympy as sp
    sym = sp.Symbol(variable, real=True)
    try:
        # abs' second derivative is a DiracDelta at its kink, which numpy has no name for: 0 off
        # the kink (a kink turning the tangent visibly is a corner, which from_parametric refuses)
        fn = sp.lambdify(sym, expr, modules=[{"DiracDelta": _dirac_delta}, "numpy"])
    except Exception as e:
        raise ParamError(param, f"cannot evaluate {expr} numerically ({type(e).__name__}; expected "
                         "elementary functions)") from None
    return fn


def curve_from_exprs(x_expr, y_expr, variable: str, param) -> ParametricCurve:
    import sympy as sp
    sym = sp.Symbol(variable, real=True)
    exprs = [x_expr, y_expr, sp.diff(x_expr, sym), sp.diff(y_expr, sym),
             sp.diff(x_expr, sym, 2), sp.diff(y_expr, sym, 2)]
    return ParametricCurve(*(_lambdify(e, variable, param) for e in exprs))


def explicit(y_expr: str, x_range: str) -> Path:
    """The paper's y = f(x), driven towards +x from x = A to B."""
    import sympy as sp
    a, b = parse_range(x_range, "x_range")
    y = parse_expression(y_expr, "x", "y_expr")
    curve = curve_from_exprs(sp.Symbol("x", real=True), y, "x", "y_expr")
    return from_parametric(curve, a, b, param="y_expr", tname="x",
                           description=f"y = {y_expr} for x in [{a:g}, {b:g}] mm")


def parametric(x_expr: str, y_expr: str, t_range: str) -> Path:
    a, b = parse_range(t_range, "t_range")
    x = parse_expression(x_expr, "t", "x_expr")
    y = parse_expression(y_expr, "t", "y_expr")
    curve = curve_from_exprs(x, y, "t", ("x_expr", "y_expr"))
    return from_parametric(curve, a, b, param=("x_expr", "y_expr"), tname="t",
                           description=f"x = {x_expr}, y = {y_expr} for t in [{a:g}, {b:g}]")


def polar(r_expr: str, theta_range: str) -> Path:
    import sympy as sp
    a, b = parse_range(theta_range, "theta_range")
    r = parse_expression(r_expr, "theta", "r_expr")
    th = sp.Symbol("theta", real=True)
    curve = curve_from_exprs(r * sp.cos(th), r * sp.sin(th), "theta", "r_expr")
    return from_parametric(curve, a, b, param="r_expr", tname="theta",
                           description=f"r = {r_expr} for theta in [{a:g}, {b:g}] rad")


# ---- CSV waypoints ---------------------------------------------------------------------------------
def read_waypoints(csv_file: str) -> np.ndarray:
    """(x_mm, y_mm) rows; an optional header line; blank lines and '#' comments ignored."""
    p = "csv_file"
    try:
        text = inputs.read_text(FsPath(csv_file))
    except FileNotFoundError:
        raise ParamError(p, f"file not found (got {csv_file!r}; expected a CSV of x_mm,y_mm rows)") from None
    except IsADirectoryError:
        raise ParamError(p, f"is a directory (got {csv_file!r}; expected a CSV of x_mm,y_mm rows)") from None
    except OSError as e:
        raise ParamError(p, f"cannot read {csv_file!r} (got {e.strerror}; expected a readable CSV)") from None
    except UnicodeDecodeError as e:
        raise ParamError(p, f"{csv_file}: not UTF-8 text (got byte {e.object[e.start]:#04x} at offset {e.start}; "
                         "expected a UTF-8 CSV of x_mm,y_mm rows)") from None
    points = []
    header_seen = False
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in row]
        if not cells or not any(cells) or cells[0].startswith("#"):
            continue
        if len(cells) != 2:
            raise ParamError(p, f"{csv_file}:{lineno}: not two columns (got {row!r}; expected x_mm,y_mm)")
        try:
            x, y = float(cells[0]), float(cells[1])
        except ValueError:
            if not points and not header_seen:
                header_seen = True      # a header row, e.g. x_mm,y_mm
                continue
            raise ParamError(p, f"{csv_file}:{lineno}: not numbers (got {row!r}; expected x_mm,y_mm)") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ParamError(p, f"{csv_file}:{lineno}: not finite (got {row!r}; expected finite mm)")
        if points and (x, y) == points[-1]:
            raise ParamError(p, f"{csv_file}:{lineno}: repeats the previous waypoint (got {row!r}; expected "
                             "distinct consecutive waypoints)")
        points.append((x, y))
    if len(points) < 2:
        raise ParamError(p, f"{csv_file}: fewer than two waypoints (got {len(points)}; expected >= 2 rows "
                         "of x_mm,y_mm)")
    return np.array(points)


def waypoints(csv_file: str, smoothing_mm: float = 0.0) -> Path:
    """CSV waypoints joined by a parametric cubic smoothing spline (scipy splprep; C2, so the
    curvature is continuous). smoothing_mm = 0 passes through every waypoint; otherwise the RMS
    distance from the waypoints may reach about smoothing_mm. Fewer than four waypoints get
    the spline of the highest degree they allow: two give a straight segment (degree 1), three
    a quadratic."""
    from scipy.interpolate import splev, splprep

    if not (math.isfinite(smoothing_mm) and smoothing_mm >= 0):
        raise ParamError("smoothing_mm", f"not a length (got {smoothing_mm!r}; expected >= 0 mm)", smoothing_mm)
    pts = read_waypoints(csv_file)
    chord = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    degree = min(3, len(pts) - 1)
    try:
        tck, _ = splprep([pts[:, 0], pts[:, 1]], u=chord, k=degree, s=len(pts) * smoothing_mm ** 2)
    except Exception as e:      # FITPACK's errors are ValueError/TypeError with its own text
        raise ParamError("csv_file", f"{csv_file}: cannot fit a spline through the waypoints ({e}; expected "
                         "distinct waypoints along a path)") from None

    def der(order, axis):
        if order > degree:          # a spline of degree k has no derivative beyond the k-th: zero
            return lambda t: np.zeros_like(np.asarray(t, dtype=float))
        return lambda t: np.asarray(splev(t, tck, der=order))[axis]
    curve = ParametricCurve(der(0, 0), der(0, 1), der(1, 0), der(1, 1), der(2, 0), der(2, 1))
    name = FsPath(csv_file).name
    kind = {1: "straight segment", 2: "quadratic spline", 3: "cubic spline"}[degree]
    path = from_parametric(curve, 0.0, float(chord[-1]), param="csv_file", tname="chord length",
                           description=f"{len(pts)} waypoints from {name}, {kind}, smoothing "
                                       f"{smoothing_mm:g} mm")
    return replace(path, waypoints_mm=pts)


# ---- shared geometry ---------------------------------------------------------------------------------
def fillet_waypoints(csv_file: str, radius_mm: float, clothoid: bool = False) -> Path:
    """CSV waypoints joined as a polyline whose corners are rounded, tangent to both legs:
    straight legs, no overshoot between sparse points, through the first and last waypoint.

    Circular (the default): each corner an arc of radius_mm, starting radius * tan(turn / 2)
    before the waypoint; the curvature steps from 0 to 1/radius_mm there. clothoid: each corner
    two mirrored clothoids (curvature linear in arc length, 0 on the legs, 1/radius_mm at the
    corner's middle), so the curvature is continuous; each turns half the corner over
    radius * turn, which takes more of the legs than the arc, and the curvature reaches
    1/radius_mm only at one point."""
    if not (math.isfinite(radius_mm) and radius_mm > 0):
        raise ParamError("radius_mm", f"not a positive radius (got {radius_mm!r}; expected > 0 mm)", radius_mm)
    pts = read_waypoints(csv_file)
    legs = np.diff(pts, axis=0)
    length = np.hypot(legs[:, 0], legs[:, 1])
    heading = np.arctan2(legs[:, 1], legs[:, 0])
    turn = (np.diff(heading) + math.pi) % (2 * math.pi) - math.pi        # signed, > 0 turns left
    if np.any(np.abs(np.abs(turn) - math.pi) < 1e-9):
        i = int(np.argmax(np.abs(np.abs(turn) - math.pi) < 1e-9)) + 1
        raise ParamError("csv_file", f"{csv_file}: waypoint {i + 1} turns back on its leg (got a 180° corner; "
                         f"expected a corner a {'clothoid' if clothoid else 'fillet'} can round)")
    if clothoid:
        from scipy.special import fresnel
        # a clothoid of length L from curvature 0 to 1/R: its end at a * (C(L/a), S(L/a)),
        # a = sqrt(pi R L); L = R |turn| turns it by |turn| / 2. The corner's mirror line goes
        # through the waypoint, normal to the end's heading: the tangent length X + Y tan(turn/2).
        ramp = radius_mm * np.abs(turn)
        a = np.sqrt(math.pi * radius_mm * np.maximum(ramp, 1e-300))
        fs, fc = fresnel(ramp / a)
        cut = np.where(ramp > 0, a * fc + a * fs * np.tan(np.abs(turn) / 2), 0.0)
    else:
        cut = radius_mm * np.tan(np.abs(turn) / 2)                        # tangent length either side
    room = np.concatenate([[0.0], cut]) + np.concatenate([cut, [0.0]])    # per leg: both ends' cuts
    if np.any(room > length * (1 + 1e-9)):
        i = int(np.argmax(room > length * (1 + 1e-9)))
        # the corner that takes most of the leg (cut[j] is the corner at waypoint j + 2): one
        # turning almost back needs a radius of kilometres, which alone says little
        ends = [j for j in (i - 1, i) if 0 <= j < len(cut)]
        j = max(ends, key=lambda j: cut[j])
        raise ParamError("radius_mm", f"the {'clothoid corners' if clothoid else 'fillets'} at leg {i + 1} "
                         f"(waypoints {i + 1}-{i + 2}, {length[i]:.1f} mm) need {room[i]:.1f} mm of it (got "
                         f"{radius_mm:g}, its corner at waypoint {j + 2} turning {math.degrees(abs(turn[j])):.8g}°; "
                         "expected a radius whose corners fit the legs, or waypoints further apart)", radius_mm)
    # curvature along the path, (length, curvature at its start, at its end): linear in each piece
    pieces = []
    for i in range(len(length)):
        pieces.append((max(length[i] - room[i], 0.0), 0.0, 0.0))
        if i < len(turn):
            k = math.copysign(1.0 / radius_mm, turn[i])
            if clothoid:
                pieces += [(radius_mm * abs(turn[i]), 0.0, k), (radius_mm * abs(turn[i]), k, 0.0)]
            else:
                pieces.append((radius_mm * abs(turn[i]), k, k))
    pieces = [p for p in pieces if p[0] > 0]
    lengths = np.array([p[0] for p in pieces])
    k0, k1 = np.array([p[1] for p in pieces]), np.array([p[2] for p in pieces])
    ends = np.cumsum(lengths)
    total = float(ends[-1])
    _check_length(total, "csv_file")
    n = sample_count(total)
    s = np.linspace(0.0, total, n)
    # the curvature's exact integral: a piece turns by its mean curvature times its length
    starts = ends - lengths
    turned = np.concatenate([[0.0], np.cumsum(lengths * (k0 + k1) / 2)])
    idx = np.clip(np.searchsorted(ends, s, side="right"), 0, len(pieces) - 1)
    u = np.clip(s - starts[idx], 0.0, lengths[idx])
    slope = (k1 - k0)[idx] / lengths[idx]
    heading_at = turned[idx] + k0[idx] * u + slope * u * u / 2
    heading_at[-1] = turned[-1]
    per_step = np.diff(heading_at) / np.diff(s)
    kappa = k0[idx] + slope * u
    x, y, th = integrate_arcs(np.diff(s), kappa, (float(pts[0, 0]), float(pts[0, 1]), float(heading[0])),
                              per_step=per_step)
    name = FsPath(csv_file).name
    kind = "clothoid corners" if clothoid else "fillets"
    return Path(f"{len(pts)} waypoints from {name}, {kind} of radius {radius_mm:g} mm", "csv_file", s, x, y, th,
                kappa, pts)


def reverse(path: Path) -> Path:
    """The same curve driven the other way, from its end to its start (forwards, the heading
    turned by 180°, the curvature's sign flipped)."""
    s = path.length_mm - path.s_mm[::-1]
    w = None if path.waypoints_mm is None else path.waypoints_mm[::-1].copy()
    return Path(path.description + ", reversed", path.option, s, path.x_mm[::-1].copy(), path.y_mm[::-1].copy(),
                path.heading_rad[::-1] + math.pi, -path.kappa_per_mm[::-1], w)


def integrate_arcs(step_mm, kappa_nodes, pose0, per_step=None):
    """Poses after each step of an arc-length grid, each step an exact arc.

    step_mm (N-1,) lengths; kappa_nodes (N,) curvature at the nodes; per_step (N-1,) curvature
    held over each step (default: the mean of its two nodes, which is exact in heading for a
    curvature linear between nodes; kappa_nodes is unused when per_step is given). Returns x,
    y, heading arrays (N,).
    """
    h = np.asarray(step_mm, dtype=float)
    if per_step is None:
        k = np.asarray(kappa_nodes, dtype=float)
        km = (k[:-1] + k[1:]) / 2
    else:
        km = np.asarray(per_step, dtype=float)
    dth = km * h
    th = pose0[2] + np.concatenate([[0.0], np.cumsum(dth)])
    chord = h * np.sinc(dth / (2 * np.pi))        # 2 sin(dth/2)/kappa, exact arc chord
    mid = th[:-1] + dth / 2
    x = pose0[0] + np.concatenate([[0.0], np.cumsum(chord * np.cos(mid))])
    y = pose0[1] + np.concatenate([[0.0], np.cumsum(chord * np.sin(mid))])
    return x, y, th


def distance_to_polyline(px, py, path_x, path_y, tree=None):
    """Nearest-point distance from each point (px, py) to the polyline through path_x, path_y.

    The eight nearest vertices (k-d tree) and their adjacent segments are checked exactly: a
    long segment (a slide sideways, where the chassis path starts) can be nearest while its
    ends are not, when the path comes back near itself.
    """
    from scipy.spatial import cKDTree

    px, py = np.atleast_1d(np.asarray(px, float)), np.atleast_1d(np.asarray(py, float))
    verts = np.column_stack([path_x, path_y])
    tree = tree or cKDTree(verts)
    k = min(8, len(verts))
    _, idx = tree.query(np.column_stack([px, py]), k=k)
    idx = np.atleast_2d(idx.T).T if k > 1 else idx[:, None]
    best = np.full(px.shape, np.inf)
    n = len(verts)
    for col in range(idx.shape[1]):
        for off in (-1, 0):
            a = np.clip(idx[:, col] + off, 0, n - 2)
            ax, ay = verts[a, 0], verts[a, 1]
            bx, by = verts[a + 1, 0], verts[a + 1, 1]
            dx, dy = bx - ax, by - ay
            ll = dx * dx + dy * dy
            u = np.clip(((px - ax) * dx + (py - ay) * dy) / np.where(ll > 0, ll, 1.0), 0.0, 1.0)
            best = np.minimum(best, np.hypot(px - ax - u * dx, py - ay - u * dy))
    return best


PRUNE_MAX_HITS = 256       # distance_along: more samples in a point's ball take the exhaustive search


def _segment_distance(qx, qy, ax, ay, bx, by):
    """Distance from (qx, qy) to the segment a-b, element by element (one formula, so the
    pruned and the exhaustive search give the same bits)."""
    dx, dy = bx - ax, by - ay
    ll = dx * dx + dy * dy
    u = np.clip(((qx - ax) * dx + (qy - ay) * dy) / np.where(ll > 0, ll, 1.0), 0.0, 1.0)
    return np.hypot(qx - ax - u * dx, qy - ay - u * dy)


def _distance_along_all(px, py, vx, vy, lo, hi, chunk: int):
    """The minimum over every segment lo..hi-1 of each point (the exhaustive search)."""
    n = len(vx)
    out = np.empty(px.shape)
    for c0 in range(0, len(px), chunk):
        sl = slice(c0, c0 + chunk)
        l, h = lo[sl], hi[sl]
        width = int(np.max(h - l)) if len(l) else 0
        idx = l[:, None] + np.arange(max(width, 1))[None, :]
        valid = idx < h[:, None]
        a = np.minimum(idx, n - 2)
        d = _segment_distance(px[sl, None], py[sl, None], vx[a], vy[a], vx[a + 1], vy[a + 1])
        out[sl] = np.min(np.where(valid, d, np.inf), axis=1)
    return out


def distance_along(px, py, ps, path_x, path_y, path_s, window_mm: float, chunk: int = 4096):
    """Distance from each point (px, py), which is at ps along its own path, to the polyline
    (path_x, path_y) with arc lengths path_s, looking only at the polyline within window_mm of
    ps: a path that retraces itself (a cusp, a row driven back) is never matched to the other
    pass, and an along-track offset below the window costs nothing.

    Exact, but pruned: the segment at ps bounds each point's distance (d0), and only segments
    with a sample point within d0 + half the samples' spacing can be nearer (a k-d tree of
    points along every segment finds them). Points with a large d0, where that ball would hold
    much of the window, take the exhaustive search. Both take the minimum of the same formula
    over a set holding the nearest segment, so the result is the same to the bit.
    """
    px, py, ps = (np.atleast_1d(np.asarray(a, float)) for a in (px, py, ps))
    vx, vy, vs = (np.asarray(a, float) for a in (path_x, path_y, path_s))
    n = len(vx)
    lo = np.clip(np.searchsorted(vs, ps - window_mm, side="left") - 1, 0, n - 2)
    hi = np.clip(np.searchsorted(vs, ps + window_mm, side="right"), 1, n - 1)
    if len(px) == 0 or n < 2 or len(px) * (n - 1) <= 65536:
        return _distance_along_all(px, py, vx, vy, lo, hi, chunk)
    # the bound: the segment at ps (clipped to the window), and its neighbours within it
    j0 = np.clip(np.searchsorted(vs, ps, side="right") - 1, lo, hi - 1)
    out = np.full(px.shape, np.inf)
    for off in (-1, 0, 1):
        j = np.clip(j0 + off, lo, hi - 1)
        out = np.minimum(out, _segment_distance(px, py, vx[j], vy[j], vx[j + 1], vy[j + 1]))
    # sample points along each segment, no point of a segment farther than `half` from one
    seg_len = np.hypot(np.diff(vx), np.diff(vy))
    half = max(float(np.median(seg_len)) / 2, float(np.sum(seg_len)) / (8 * (n - 1)), 1e-12)
    per = np.maximum(1, np.ceil(seg_len / (2 * half)).astype(np.int64))
    if not (np.all(np.isfinite(out)) and max(np.max(np.abs(vx)), np.max(np.abs(vy)), np.max(np.abs(px)),
                                             np.max(np.abs(py))) < 1e100) or int(per.sum()) > 8 * n:
        return _distance_along_all(px, py, vx, vy, lo, hi, chunk)
    seg = np.repeat(np.arange(n - 1), per)
    first = np.concatenate([[0], np.cumsum(per)[:-1]])
    t = (np.arange(len(seg)) - first[seg] + 0.5) / per[seg]
    sx = vx[seg] + t * (vx[seg + 1] - vx[seg])
    sy = vy[seg] + t * (vy[seg + 1] - vy[seg])
    far = out > window_mm / 8
    near = np.flatnonzero(~far)
    if len(near):
        from scipy.spatial import cKDTree
        tree = cKDTree(np.column_stack([sx, sy]))
        radius = (out + half) * (1 + 1e-9) + 1e-9       # a margin for rounding
        # a ball holding many samples (a path coiled within it) is the exhaustive search's:
        # the lists of hits would take the memory
        counts = tree.query_ball_point(np.column_stack([px[near], py[near]]), radius[near], return_length=True)
        far[near[counts > PRUNE_MAX_HITS]] = True
        near = near[counts <= PRUNE_MAX_HITS]
        for c0 in range(0, len(near), chunk):
            part = near[c0:c0 + chunk]
            hits = tree.query_ball_point(np.column_stack([px[part], py[part]]), radius[part], return_sorted=False)
            n_hits = np.fromiter(map(len, hits), np.int64, len(hits))
            if not n_hits.sum():
                continue
            cand = seg[np.fromiter(itertools.chain.from_iterable(hits), np.int64, int(n_hits.sum()))]
            who = np.repeat(part, n_hits)
            keep = (cand >= lo[who]) & (cand < hi[who])
            cand, who = cand[keep], who[keep]
            d = _segment_distance(px[who], py[who], vx[cand], vy[cand], vx[cand + 1], vy[cand + 1])
            np.minimum.at(out, who, d)
    if far.any():
        f = np.flatnonzero(far)
        out[f] = _distance_along_all(px[f], py[f], vx, vy, lo[f], hi[f], chunk)
    return out
