"""Twin of firmware/core/kin.c: the servo commands and side speed ratios of a curvature
(`kin_lookup`) or a crab angle (`kin_crab`), bit-exact, over numpy arrays of inputs.

The tables (omnigen.plan.tables.Table: nodes of two columns, the inner and the outer wheel of the
front-left geometry) are interpolated at |κ|; the left wheels read the inner column when κ >= 0,
the right ones when κ < 0; each module's OCR is its straight-ahead base plus its sign (mirror
and reversal) times the column value, in 1/256 tick, kept as bits 8..23 and clamped to the pulse
limits. docs/tables.md, docs/fixedpoint.md.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.chassis import LAYOUT, MODULES

RATIO_ONE_Q14 = 1 << 14
# Which table column a module reads for a left turn (κ > 0): the inner wheels are on the left.
MODULE_COLUMN = {m.name: 0 if m.side == "left" else 1 for m in LAYOUT}


@dataclass(frozen=True)
class KinModules:
    """kin_modules_t: each module's calibration as kin_set_module leaves it (from the settings)."""
    base_q8: dict           # straight-ahead OCR in 1/256 tick, +128
    sign: dict              # ±1: mirror times reversal (kin_lookup)
    reversed: dict          # bool (kin_crab turns a reversed servo the other way)


def kin_set_module(table, trim_q8: int, reversed_: bool, module: str) -> tuple[int, int]:
    """(BASE, SIGN) of one module: BASE = center + trim ± straight, SIGN = mirror · reversal."""
    rev = -1 if reversed_ else 1
    return table.center_q8 + trim_q8 + rev * table.straight_q8[module], table.mirror[module] * rev


def kin_modules(table, trims_q8: dict | None = None, reversed_: dict | None = None) -> KinModules:
    """The calibration for these trims (1/256 tick) and reversals; None: the table's defaults."""
    if trims_q8 is None and reversed_ is None:
        return KinModules(dict(table.base_q8), dict(table.sign), {m: table.sign[m] != table.mirror[m] for m in MODULES})
    rev0 = {m: table.sign[m] != table.mirror[m] for m in MODULES}         # the robot file's
    rev = reversed_ or rev0
    trims = trims_q8 or {m: table.base_q8[m] - kin_set_module(table, 0, rev0[m], m)[0] for m in MODULES}
    base, sign = {}, {}
    for m in MODULES:
        base[m], sign[m] = kin_set_module(table, trims[m], rev[m], m)
    return KinModules(base, sign, dict(rev))


def kin_position(layout, u: np.ndarray) -> np.ndarray:
    """Node index << 16 | fraction of |κ| = u, as kin.c computes it (the mul form as it would)."""
    if layout.mul is not None:
        return (u >> 16) * layout.mul + (((u & 0xFFFF) * layout.mul) >> 16)
    return u >> layout.shift if layout.shift >= 0 else u << -layout.shift


def kin_interp(col: np.ndarray, at, frac) -> np.ndarray:
    """Column values (nodes, 2) at flat index at = 2*node + column, towards the next node."""
    flat = col.ravel()
    a = flat[at]
    d = flat[at + 2] - a                  # fits int16: checked when the table is built
    return a + ((d * frac + 0x8000) >> 16)  # round half up (gcc's >> on int32 is arithmetic)


def kin_lookup_arrays(layout, servo_q8, ratio_q14, base_q8, sign, ocr_min, ocr_max, kappa_q32):
    """kin_lookup from the table's parts: (ocr (4, N), ratio_q14 (2, N)), int64."""
    k = np.asarray(kappa_q32, dtype=np.int64).ravel()
    left = (k < 0).astype(np.int64)
    right = 1 - left
    u = np.minimum(np.abs(k), layout.kappa_max_q32)
    pos = kin_position(layout, u)
    at, frac = 2 * (pos >> 16), pos & 0xFFFF
    at_left, at_right = at + left, at + right
    x = {0: kin_interp(servo_q8, at_left, frac), 1: kin_interp(servo_q8, at_right, frac)}
    ocr = np.empty((4, k.size), dtype=np.int64)
    for i, m in enumerate(MODULES):
        s = base_q8[m] + sign[m] * x[MODULE_COLUMN[m]]
        # kin.c keeps bits 8..23 (s is within [0, 2^24): checked when the table is built)
        ocr[i] = np.clip(((s & 0xFFFFFFFF) >> 8) & 0xFFFF, ocr_min, ocr_max)
    ratio = np.stack([kin_interp(ratio_q14, at_left, frac), kin_interp(ratio_q14, at_right, frac)])
    return ocr, ratio


def kin_lookup(table, kappa_q32, modules: KinModules | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Servo OCRs (4, N) and side speed ratios Q14 (2, N: left, right) for kappa_q32 (N,), with
    the modules' calibration (default: the table's, the robot file's)."""
    mod = modules or kin_modules(table)
    return kin_lookup_arrays(table.layout, table.servo_q8, table.ratio_q14, mod.base_q8, mod.sign,
                             table.ocr_min, table.ocr_max, kappa_q32)


def crab_ocr(crab, base_q8: dict, reversed_: dict, ocr_min: int, ocr_max: int, phi_cdeg) -> np.ndarray:
    """kin_crab's OCRs (4, N): x = phi·mul >> shift (1/256 tick), OCR = (BASE ± x) >> 8 (minus
    for a reversed servo; no mirror: a crab turns every servo one way), clamped."""
    phi = np.clip(np.asarray(phi_cdeg, dtype=np.int64).ravel(), -crab.max_cdeg, crab.max_cdeg)
    x = (phi * crab.mul) >> crab.shift
    ocr = np.stack([((base_q8[m] + (-x if reversed_[m] else x)) & 0xFFFFFFFF) >> 8 for m in MODULES]) & 0xFFFF
    return np.clip(ocr, ocr_min, ocr_max)


def kin_crab(table, phi_cdeg, modules: KinModules | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Servo OCRs (4, N) and ratios Q14 (2, N), all one (every wheel at the chassis speed)."""
    mod = modules or kin_modules(table)
    ocr = crab_ocr(table.crab, mod.base_q8, mod.reversed, table.ocr_min, table.ocr_max, phi_cdeg)
    return ocr, np.full((2, ocr.shape[1]), RATIO_ONE_Q14, dtype=np.int64)
