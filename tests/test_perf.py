"""The speed work's own checks: what was made faster computes what it computed before.

- omnigen/_kinematics_numpy.py is sympy's lambdify of the model's expressions, exactly;
- radius_min's vectorised scan finds the bracket the one-point-at-a-time scan found;
- the tables' screened node search chooses what measuring every candidate chooses;
- the schedule's segment cache (core/sched.c) is invisible: cursors that read ahead, follow,
  copy, rewind or jump give the Python twin's numbers, on the host and under simavr.
"""
from __future__ import annotations

import random
import re
import subprocess

import numpy as np
import pytest

from omnigen import kinematics, schedule as S, tables
from omnigen.codegen import write_files
from omnigen.robot import load

from conftest import REPO

CORE = REPO / "firmware" / "core"
OTHER = REPO / "tests" / "robots" / "other.toml"
HOST_CFLAGS = ["-std=c11", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Werror"]
AVR_CFLAGS = ["-mmcu=atmega128", "-Os", "-std=gnu11", "-Wall", "-Wextra", "-Werror"]


# ---- the float model's generated numpy code --------------------------------------------------------
def test_generated_closed_form_is_lambdify_of_the_expressions():
    text = (REPO / "omnigen" / "_kinematics_numpy.py").read_text()
    assert text == kinematics.numpy_source(), "regenerate: python -m omnigen.kinematics"


def test_generated_closed_form_gives_lambdify_s_numbers():
    import sympy as sp
    sym = kinematics.symbolic()
    args = tuple(sym[a] for a in ("r", "L", "alpha", "l", "gamma"))
    radius = np.concatenate([np.geomspace(60.0, 1e7, 5000), [92.0, 327.2785, 1e12]])
    for path in (REPO / "robots" / "zheng2013.toml", OTHER):
        p = kinematics._params(load(path).geometry)
        for name, key in kinematics._NUMERIC.items():
            want = sp.lambdify(args, sym[key], "numpy")(radius, *p)
            got = getattr(kinematics, f"_{name}_f")(radius, *p)
            assert np.array_equal(got, want, equal_nan=True), name


def test_importing_the_model_does_not_import_sympy():
    code = "import sys, omnigen.kinematics, omnigen.tables; print('sympy' in sys.modules)"
    out = subprocess.run([".venv/bin/python", "-c", code], cwd=REPO, capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"
    assert kinematics.SERVO_INNER.free_symbols >= {kinematics.r, kinematics.L}   # still there on demand


# ---- radius_min ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("path", [REPO / "robots" / "zheng2013.toml", OTHER])
def test_radius_min_scan_finds_the_bracket_of_the_scalar_scan(path):
    """The vectorised grid evaluation against the scan it replaced, point by point."""
    from scipy.optimize import brentq
    robot = load(path)
    g, limit = robot.geometry, robot.servo.max_deg
    prev = 0.0
    for kappa in np.geomspace(1e-6, 1.0 / (g.pivot_distance_mm * 0.05), 4000):
        if kinematics._max_abs_servo(g, kappa) >= limit:
            k = brentq(lambda q: kinematics._max_abs_servo(g, q) - limit, prev, kappa,
                       xtol=1e-16, rtol=4 * np.finfo(float).eps)
            break
        prev = kappa
    kinematics._radius_min_cached.cache_clear()
    assert kinematics.radius_min_mm(robot) == 1.0 / k


# ---- the screened node search -------------------------------------------------------------------------
@pytest.mark.parametrize("path, bound", [(REPO / "robots" / "zheng2013.toml", 0.6),
                                         (REPO / "robots" / "zheng2013.toml", 0.52), (OTHER, 0.6)])
def test_screened_node_search_chooses_what_full_measurement_chooses(path, bound, monkeypatch):
    robot = load(path)
    fast = tables.tables_for(robot, max_error_ticks=bound)
    # Without screening: the subset bound can never reject.
    monkeypatch.setattr(tables._Evaluator, "lower_bound", lambda self, *a: -1.0)
    full = tables.tables_for(robot, max_error_ticks=bound)
    assert fast.report() == full.report()
    assert (fast.uniform_any_nodes, fast.free_nodes_estimate) == (full.uniform_any_nodes, full.free_nodes_estimate)
    assert np.array_equal(fast.servo_q8, full.servo_q8) and np.array_equal(fast.ratio_q14, full.ratio_q14)


def test_screen_is_a_lower_bound_of_the_full_measurement():
    robot = load(REPO / "robots" / "zheng2013.toml")
    ev = tables._Evaluator(robot, 2**32 // 330)
    for spacing_log2 in range(17, 23):
        lay = tables.shift_layout(spacing_log2, ev.sweep.max())
        cols = tables._columns(robot, lay)
        assert ev.lower_bound(lay, *cols) <= ev.measure(lay, *cols)["max"]


def test_no_table_meets_the_bound_names_the_best_full_measurement():
    robot = load(REPO / "robots" / "zheng2013.toml")
    from omnigen.errors import UserError
    with pytest.raises(UserError, match=r"best 0\.5\d\d ticks with \d+ nodes"):
        tables.tables_for(robot, max_error_ticks=0.5001)


# ---- the schedule's segment cache and lead position (core/sched.c) ------------------------------------
# One driver for the host and the AVR: a byte-coded command list runs against cursors over one
# image, and every result is printed for the Python twin to reproduce.
OP_PREFETCH, OP_ADVANCE, OP_LEAD, OP_COPY, OP_SELECT, OP_REWIND, OP_OPEN, OP_KAPPA, OP_TICKS = range(9)

SCHED_DRIVER_C = r"""
#include <stdint.h>
#include "sched.h"
#include "commands.h"

#ifdef __AVR__
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/pgmspace.h>
#include <avr/sleep.h>
#define DATA PROGMEM
#define BYTE(p) pgm_read_byte(p)
static void put(char c) { while (!(UCSR0A & (1 << UDRE0))) {} UDR0 = (uint8_t)c; }
#else
#include <stdio.h>
#define DATA
#define BYTE(p) (*(p))
static void put(char c) { putchar(c); }
#endif

static const uint8_t image[] DATA = {IMAGE_BYTES};
static const uint8_t commands[] DATA = {COMMAND_BYTES};
static uint8_t read_image(uint16_t offset) { return BYTE(&image[offset]); }

static void hex(uint32_t v) { for (int8_t s = 28; s >= 0; s -= 4) put("0123456789abcdef"[(v >> s) & 15u]); }
static uint32_t u32(const uint8_t *p)
{
    return (uint32_t)BYTE(p) | (uint32_t)BYTE(p + 1) << 8 | (uint32_t)BYTE(p + 2) << 16 | (uint32_t)BYTE(p + 3) << 24;
}

int main(void)
{
#ifdef __AVR__
    UBRR0H = 0; UBRR0L = 0; UCSR0A = 1 << U2X0; UCSR0B = 1 << TXEN0;
#endif
    static sched_t cur[4];
    uint8_t k = 0;
    put((char)('0' + sched_open(&cur[0], read_image, sizeof image)));
    put('\n');
    sched_rewind(&cur[0]);
    for (uint16_t i = 0; i < sizeof commands;) {
        const uint8_t op = BYTE(&commands[i++]);
        if (op == 0) {
            for (uint8_t n = BYTE(&commands[i++]); n; n--) (void)sched_prefetch();
        } else if (op == 1) {
            const uint8_t on = sched_advance(&cur[k], u32(&commands[i]));
            i += 4;
            put((char)('0' + on)); put(' '); hex((uint32_t)sched_kappa_q32(&cur[k])); put(' ');
            hex(sched_step_q16(&cur[k])); put(' '); hex(sched_position_q16(&cur[k])); put('\n');
        } else if (op == 2) {
            hex((uint32_t)sched_kappa_lead_q32(&cur[k], u32(&commands[i])));
            i += 4;
            put('\n');
        } else if (op == 3) {
            cur[BYTE(&commands[i++])] = cur[k];
        } else if (op == 4) {
            k = BYTE(&commands[i++]);
        } else if (op == 5) {
            sched_rewind(&cur[k]);
        } else if (op == 6) {
            put((char)('0' + sched_open(&cur[k], read_image, sizeof image)));
            put('\n');
        } else if (op == 7) {
            hex((uint32_t)sched_kappa_q32(&cur[k]));
            put('\n');
        } else {
            /* the control tick's own sequence until the run ends: read ahead, the curvature at
             * the lead position (mid-step plus pre-steer), the planned step; a running hash of
             * curvature and position, printed every 64 ticks */
            const uint8_t reads = BYTE(&commands[i]), lead_q8 = BYTE(&commands[i + 1]);
            i += 2;
            uint32_t h = 0;
            uint16_t t = 0;
            uint8_t on;
            do {
                for (uint8_t n = reads; n; n--) (void)sched_prefetch();
                const uint32_t step = sched_step_q16(&cur[k]);
                const uint32_t ahead = (uint32_t)(((uint64_t)(step << 8) * lead_q8) >> 16);
                h = h * 31u + (uint32_t)sched_kappa_lead_q32(&cur[k], ahead);
                on = sched_advance(&cur[k], step);
                h = h * 31u + sched_position_q16(&cur[k]);
                if ((++t & 63u) == 0 || !on) {
                    hex(h); put('\n');
                }
            } while (on);
        }
    }
    put('e'); put('\n');
#ifdef __AVR__
    cli(); sleep_enable(); sleep_cpu();
#endif
    return 0;
}
"""


def _dense_segments(rng, n):
    """Segments from a fraction of a tick's travel to a few hundred, fine and coarse."""
    segs = []
    for _ in range(n):
        coarse = rng.random() < 0.2
        length_u = rng.choice([rng.randint(1, 64), rng.randint(64, 2048), rng.randint(2048, S.MAX_SEGMENT_U)])
        k0 = rng.randint(-2**26, 2**26)
        span = (S.KAPPA_LIMIT_Q32 // 2) * 65536 // length_u
        slope = max(-2**31, min(2**31 - 1, rng.randint(-span, span)))
        segs.append(S.Segment(length_u, k0, slope, rng.randint(1, S.STEP_Q12_MAX), coarse))
    return segs


def _tick_commands(reads, lead_q8=192):
    """What the control tick does over a whole run, `reads` read-aheads between ticks."""
    return [(OP_TICKS, (reads, lead_q8))]


def _random_commands(rng, image, n):
    total = sum(s.length_q16 for s in S.decode(image))
    cmds = []
    for _ in range(n):
        r = rng.random()
        if r < 0.2:
            cmds.append((OP_PREFETCH, rng.choice([0, 1, 2, 5, 12])))
        elif r < 0.5:
            cmds.append((OP_ADVANCE, rng.choice([rng.randint(0, 1 << 18), rng.randint(0, total // 8), 0])))
        elif r < 0.7:
            cmds.append((OP_LEAD, rng.choice([rng.randint(0, 1 << 18), rng.randint(0, total // 4), 2**32 - 1])))
        elif r < 0.78:
            cmds.append((OP_COPY, rng.randrange(4)))
        elif r < 0.86:
            cmds.append((OP_SELECT, rng.randrange(4)))
        elif r < 0.92:
            cmds.append((OP_KAPPA, 0))
        elif r < 0.97:
            cmds.append((OP_REWIND, 0))
        else:
            cmds.append((OP_OPEN, 0))
    cmds.append((OP_ADVANCE, 2**32 - 1))
    cmds.append((OP_LEAD, 2**32 - 1))
    return cmds


def _encode_commands(cmds) -> bytes:
    out = bytearray()
    for op, arg in cmds:
        out.append(op)
        if op in (OP_ADVANCE, OP_LEAD):
            out += int(arg).to_bytes(4, "little")
        elif op in (OP_PREFETCH, OP_COPY, OP_SELECT):
            out.append(arg)
        elif op == OP_TICKS:
            out += bytes(arg)
    return bytes(out) + bytes(6)   # three no-ops: the list is never shorter than one argument


def _twin_output(image, cmds) -> list[str]:
    """The driver's output, from the Python twin (read-ahead is invisible to it)."""
    h = lambda v: f"{v & 0xFFFFFFFF:08x}"  # noqa: E731
    cur = [S.Cursor(image)] + [None] * 3
    k, out = 0, ["0"]
    for op, arg in cmds:
        if op == OP_ADVANCE:
            on = cur[k].advance(arg)
            out.append(f"{on} {h(cur[k].kappa_q32())} {h(cur[k].step_q16)} {h(cur[k].position_q16())}")
        elif op == OP_LEAD:
            out.append(h(cur[k].kappa_lead_q32(arg)))
        elif op == OP_COPY:
            cur[arg] = cur[k].copy()
        elif op == OP_SELECT:
            k = arg
        elif op == OP_REWIND:
            cur[k].rewind()
        elif op == OP_OPEN:
            cur[k] = S.Cursor(image)
            out.append("0")
        elif op == OP_KAPPA:
            out.append(h(cur[k].kappa_q32()))
        elif op == OP_TICKS:
            acc, t, lead_q8 = 0, 0, arg[1]
            while True:
                step = cur[k].step_q16
                acc = (acc * 31 + (cur[k].kappa_lead_q32((step << 8) * lead_q8 >> 16) & 0xFFFFFFFF)) & 0xFFFFFFFF
                on = cur[k].advance(step)
                acc = (acc * 31 + cur[k].position_q16()) & 0xFFFFFFFF
                t += 1
                if t % 64 == 0 or not on:
                    out.append(h(acc))
                if not on:
                    break
    return out + ["e"]


def _valid_commands(cmds):
    """Copies and selections only of cursors that exist (the twin needs them defined)."""
    have, k, out = {0}, 0, []
    for op, arg in cmds:
        if op == OP_SELECT and arg not in have:
            continue
        if op == OP_COPY:
            have.add(arg)
        if op == OP_SELECT:
            k = arg
        out.append((op, arg))
    return out


def _driver_sources(tmp_path, image, cmds):
    (tmp_path / "commands.h").write_text(
        f"#define IMAGE_BYTES {', '.join(str(b) for b in image)}\n"
        f"#define COMMAND_BYTES {', '.join(str(b) for b in _encode_commands(cmds))}\n")
    (tmp_path / "driver.c").write_text(SCHED_DRIVER_C)


def _cases(seed, count):
    rng = random.Random(seed)
    cases = []
    for _ in range(count):
        image = S.encode(_dense_segments(rng, rng.randint(1, 40)))
        cases.append((image, _valid_commands(_random_commands(rng, image, 300))))
    return cases


@pytest.fixture(scope="module")
def spiral_image():
    robot = load(REPO / "robots" / "zheng2013.toml")
    return S.default_files(robot)["schedule.bin"]


def test_host_cursors_equal_the_twin_with_read_ahead(tmp_path, spiral_image):
    """Random schedules, mostly short segments, and random commands (read-ahead of every amount,
    advances within and across segments and past the end, lead positions near and far, copies,
    rewinds, re-opens), and the tick's own sequence over the spiral: the C core on the host
    prints what the twin computes."""
    cases = _cases(11, 25) + [(spiral_image, _tick_commands(reads)) for reads in (0, 1, 3)]
    for n, (image, cmds) in enumerate(cases):
        d = tmp_path / f"c{n}"
        d.mkdir()
        _driver_sources(d, image, cmds)
        exe = d / "driver"
        subprocess.run(["gcc", *HOST_CFLAGS, f"-I{CORE}", f"-I{d}", str(d / "driver.c"), str(CORE / "sched.c"),
                        "-o", str(exe)], check=True, capture_output=True, text=True)
        got = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split("\n")[:-1]
        assert got == _twin_output(image, cmds), n


@pytest.mark.simavr
def test_avr_cursors_equal_the_twin_with_read_ahead(tmp_path, spiral_image):
    """The same on the AVR build under simavr: its assembly paths (crossing through the cache,
    the lead position's segment from it, the curvature) against the twin."""
    cases = _cases(12, 6) + [(spiral_image, _tick_commands(reads)) for reads in (0, 2)]
    for n, (image, cmds) in enumerate(cases):
        d = tmp_path / f"a{n}"
        d.mkdir()
        _driver_sources(d, image, cmds)
        elf = d / "driver.elf"
        subprocess.run(["avr-gcc", *AVR_CFLAGS, f"-I{CORE}", f"-I{d}", str(d / "driver.c"), str(CORE / "sched.c"),
                        "-o", str(elf)], check=True, capture_output=True, text=True)
        proc = subprocess.run(["simavr", "-m", "atmega128", "-f", "16000000", str(elf)],
                              capture_output=True, text=True, timeout=300)
        text = re.sub(r"\x1b\[[0-9;]*m", "", proc.stdout + proc.stderr)
        got = re.findall(r"^([0-9a-fe][0-9a-f ]*)\.?$", text, re.M)
        assert got == _twin_output(image, cmds), n
