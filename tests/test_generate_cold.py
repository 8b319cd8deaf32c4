"""A cold `omnigen generate` (no cache entry): what it loads, and the faster forms of its
computations against the plain ones they replaced, to the bit."""
from __future__ import annotations

import math
import subprocess
import sys
from types import SimpleNamespace
from unittest import mock

import numpy as np
from conftest import REPO
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from omnigen.plan import fit


# ---- n_min -------------------------------------------------------------------------------------------
def _n_min_plain(plan, kappa_tol, breaks, samples: int = 33) -> int:
    """fit.n_min as first written: every start value on its own, over the whole stretch."""
    s, k = plan.s_mm, plan.kappa_per_mm
    tol = np.broadcast_to(np.asarray(kappa_tol, dtype=float), s.shape)
    jumps = set(int(b) for b in plan.jumps)
    stops = sorted(set(int(b) for b in breaks) | {len(s) - 1})
    count, i = 0, 0
    for stop in stops:
        while i < stop:
            u = s[i + 1:stop + 1] - s[i]
            kt = k[i + 1:stop + 1]
            if stop in jumps:
                kt = kt.copy()
                kt[-1] = k[stop - 1]
            tl = tol[i + 1:stop + 1]
            best = 1
            for a in k[i] + tol[i] * np.linspace(-1.0, 1.0, samples):
                lo = np.maximum.accumulate((kt - tl - a) / u)
                hi = np.minimum.accumulate((kt + tl - a) / u)
                ok = lo <= hi
                best = max(best, len(ok) if ok.all() else int(np.argmin(ok)))
                if best == len(ok):
                    break
            i += best
            count += 1
    return count


@st.composite
def _curvature_plans(draw):
    """A plan's nodes and curvature (a smooth part, a ramp, noise, steps), a tolerance (one
    value or one per node), breaks and curvature steps among them."""
    n = draw(st.integers(2, 500))
    spacing = draw(st.sampled_from([0.5, 1.0, 5.0, 12.5]))
    s = np.arange(n) * spacing
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    bend = draw(st.floats(0.0, 1e-7))
    k = (draw(st.floats(-3e-3, 3e-3)) + draw(st.floats(-1e-6, 1e-6)) * s + bend * (s - s.mean()) ** 2
         + draw(st.sampled_from([0.0, 1e-7, 1e-5])) * rng.standard_normal(n))
    if draw(st.booleans()):
        k = np.where(s > s[n // 2], k + draw(st.floats(-2e-3, 2e-3)), k)
    tol = draw(st.floats(1e-8, 1e-4))
    kappa_tol = tol * (1 + rng.random(n)) if draw(st.booleans()) else tol
    breaks = sorted(set(draw(st.lists(st.integers(1, n - 1), max_size=4))))
    jumps = np.array([b for b in breaks if draw(st.booleans())], dtype=np.int64)
    return SimpleNamespace(s_mm=s, kappa_per_mm=k, jumps=jumps), kappa_tol, breaks


@given(case=_curvature_plans(), window=st.sampled_from([1, 3, 256]), cells=st.sampled_from([1, 50, 1 << 18]))
@example(case=(SimpleNamespace(s_mm=np.arange(600.0), kappa_per_mm=np.full(600, 1e-3),
                               jumps=np.zeros(0, dtype=np.int64)), 1e-6, []), window=4, cells=1 << 18)
@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_n_min_counts_what_the_plain_search_counts(case, window, cells):
    """The windowed search, all start values at once in bounded chunks, finds exactly the
    lines the plain one (each start value over the whole stretch) finds, whatever the window
    it starts with and however few start values go in one array."""
    plan, kappa_tol, breaks = case
    with mock.patch.object(fit, "N_MIN_WINDOW", window), mock.patch.object(fit, "N_MIN_CELLS", cells):
        assert fit.n_min(plan, kappa_tol, breaks) == _n_min_plain(plan, kappa_tol, breaks)


# ---- the speed envelope ----------------------------------------------------------------------------
def _envelope_plain(s_mm, cap_mm_s, end_mm_s, accel_mm_s2):
    """schedule.envelope_mm_s as first written: the backward pass over numpy scalars."""
    env = np.minimum(np.asarray(cap_mm_s, dtype=float).copy(), np.inf)
    env[-1] = min(env[-1], end_mm_s)
    ds = np.diff(np.asarray(s_mm, dtype=float))
    for n in range(len(env) - 2, -1, -1):
        env[n] = min(env[n], math.sqrt(env[n + 1] ** 2 + 2 * accel_mm_s2 * ds[n]))
    return env


@st.composite
def _envelopes(draw):
    """Node positions, a cap per node (some infinite), the end speed, the deceleration."""
    n = draw(st.integers(1, 400))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    s = np.concatenate([[0.0], np.cumsum(rng.random(n - 1) * draw(st.floats(1e-6, 100.0)))])
    cap = rng.random(n) * draw(st.floats(0.0, 1e4))
    cap[rng.random(n) < draw(st.floats(0.0, 0.2))] = math.inf
    return s, cap, draw(st.floats(0.0, 500.0)), draw(st.floats(0.0, 1e5))


@given(case=_envelopes())
@example(case=(np.array([0.0, 1.0, 2.0]), np.full(3, math.inf), 0.0, 0.0))
@settings(max_examples=150, deadline=None)
def test_the_envelope_is_the_plain_backward_pass(case):
    from omnigen.plan import schedule
    got = schedule.envelope_mm_s(*case)
    want = _envelope_plain(*case)
    assert got.dtype == want.dtype and np.array_equal(got, want)


# ---- what a cold generation loads --------------------------------------------------------------------
def test_a_cold_generate_loads_no_plotting_geometry_or_algebra_library(tmp_path):
    """The default run plans, fits and renders: matplotlib (plots), shapely (rooms) and sympy
    (path expressions, the model's derivation) stay out of it. A fresh interpreter, an empty
    cache, so the run computes everything."""
    code = ("import contextlib, io, os, sys\n"
            f"os.environ['OMNIGEN_CACHE_DIR'] = {str(tmp_path / 'cache')!r}\n"
            "from omnigen import cli\n"
            "with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):\n"
            f"    status = cli.main(['generate', '--out', {str(tmp_path / 'gen')!r}])\n"
            "print(status, sorted({m.split('.')[0] for m in sys.modules} & {'matplotlib', 'shapely', 'sympy'}))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "0 []"
    assert (tmp_path / "gen" / "schedule.bin").stat().st_size > 0
    assert len(list((tmp_path / "cache").glob("*.json"))) == 1        # computed, then stored


_CHURN = """
import resource, sys
import numpy as np
if sys.argv[1] == "keep":
    from omnigen.allocator import keep_freed_memory
    assert keep_freed_memory()
def churn():
    for _ in range(20):
        a = np.ones(2 << 20)          # 16 MiB, every page written
        b = a * 2.0
        del a, b
churn()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
churn()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def test_kept_memory_is_reused_without_faulting_its_pages_in_again():
    """Arrays of megabytes made and dropped again and again, as planning does: with glibc's
    defaults their pages go back to the system and fault in anew; with keep_freed_memory
    (what `omnigen generate` sets before it computes) the same blocks come back from the heap."""
    faults = {}
    for mode in ("default", "keep"):
        proc = subprocess.run([sys.executable, "-c", _CHURN, mode], capture_output=True, text=True, cwd=REPO,
                              timeout=60)
        assert proc.returncode == 0, proc.stderr
        faults[mode] = int(proc.stdout)
    pages = 20 * 2 * (16 << 20) // 4096            # the second round's pages, each of them new
    assert faults["default"] > pages / 20          # glibc keeps some of them by itself
    assert faults["keep"] < pages / 1000
