"""`omnigen generate`'s cache (omnigen.gen.gencache): a second run with the same inputs writes the
same bytes and prints the same lines as the run that computed them; any changed input (the
robot file's content, a path option, a CSV's content, the generator's own sources) is another
entry; a broken entry is recomputed. The path sampler's own Simpson rule equals scipy's."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import DEFAULT_ROBOT, run_omnigen

from omnigen.gen import gencache, generate
from omnigen.plan import paths


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv(gencache.CACHE_ENV, str(d))
    return d


def _files(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def _entries(cache):
    return sorted(cache.glob("*.json"))


def test_a_warm_run_equals_the_cold_one(tmp_path, cache):
    cold = run_omnigen("generate", "--out", tmp_path / "a", check=True)
    assert len(_entries(cache)) == 1
    warm = run_omnigen("generate", "--out", tmp_path / "b", check=True)
    assert _files(tmp_path / "a") == _files(tmp_path / "b")
    assert warm.stdout == cold.stdout.replace(str(tmp_path / "a"), str(tmp_path / "b"))
    assert warm.stderr == cold.stderr and "warning: --spiral" in cold.stderr
    assert len(_entries(cache)) == 1


def test_changed_inputs_are_other_entries(tmp_path, cache):
    run_omnigen("generate", "--line-mm", "300", "--out", tmp_path / "a", check=True)
    run_omnigen("generate", "--line-mm", "400", "--out", tmp_path / "b", check=True)
    robot = tmp_path / "robot.toml"
    robot.write_text(DEFAULT_ROBOT.read_text() + "\n# another file, the same robot\n")
    run_omnigen("generate", "--robot", robot, "--line-mm", "300", "--out", tmp_path / "c", check=True)
    assert len(_entries(cache)) == 3
    assert _files(tmp_path / "a")["schedule.bin"] != _files(tmp_path / "b")["schedule.bin"]
    csv = tmp_path / "w.csv"
    csv.write_text("0,0\n300,0\n600,100\n900,100\n")
    run_omnigen("generate", "--csv", csv, "--out", tmp_path / "d", check=True)
    csv.write_text("0,0\n300,0\n600,-100\n900,-100\n")
    run_omnigen("generate", "--csv", csv, "--out", tmp_path / "e", check=True)
    assert len(_entries(cache)) == 5
    assert _files(tmp_path / "d")["schedule.bin"] != _files(tmp_path / "e")["schedule.bin"]


def test_the_key_holds_the_generators_sources(monkeypatch):
    inputs = generate.inputs_record(_robot(), "robots/zheng2013.toml")
    key = gencache.key_for(inputs, {})
    assert gencache.key_for(inputs, {"csv": None}) == key
    changed = {**inputs, "generator_sha256": "0" * 64}
    assert gencache.key_for(changed, {}) != key


def test_a_broken_entry_is_recomputed(tmp_path, cache):
    first = run_omnigen("generate", "--line-mm", "300", "--out", tmp_path / "a", check=True)
    (entry,) = _entries(cache)
    entry.write_text("{ not json")
    again = run_omnigen("generate", "--line-mm", "300", "--out", tmp_path / "b", check=True)
    assert _files(tmp_path / "a") == _files(tmp_path / "b")
    assert again.stdout.splitlines()[1:] == first.stdout.splitlines()[1:]
    assert json.loads(entry.read_text())["format"] == gencache.FORMAT


def test_an_unwritable_cache_is_no_cache(tmp_path, monkeypatch):
    monkeypatch.setenv(gencache.CACHE_ENV, "/proc/omnigen-cache")
    run_omnigen("generate", "--line-mm", "300", "--out", tmp_path / "a", check=True)
    assert (tmp_path / "a" / "schedule.bin").is_file()


def test_simpson_equals_scipys():
    from scipy.integrate import cumulative_simpson
    rng = np.random.default_rng(7)
    for n in (3, 4, 5, 6, 101, 40_001):
        t = np.sort(rng.uniform(0, 10, n))
        f = rng.uniform(-1, 1, n)
        assert np.array_equal(paths.cumulative_simpson(f, t), cumulative_simpson(f, x=t, initial=0.0)), n
        t = np.linspace(0, 31.4, n)
        f = np.hypot(np.cos(t), t)
        assert np.array_equal(paths.cumulative_simpson(f, t), cumulative_simpson(f, x=t, initial=0.0)), n


def _robot():
    from omnigen.model.robot import load
    return load(DEFAULT_ROBOT)
