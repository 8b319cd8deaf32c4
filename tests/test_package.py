"""The wheel: built from the tracked sources alone, installed outside the repository, it ships
every subpackage of omnigen/ and the data it reads (templates, robots), and a command runs."""
from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from conftest import REPO


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(site directory, wheel): the wheel built from a copy of the tracked files (the
    repository's own build/ is left alone) and installed there with pip --target."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    tracked = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, check=True, capture_output=True).stdout
    for name in filter(None, tracked.decode().split("\0")):
        if (REPO / name).is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            (src / name).write_bytes((REPO / name).read_bytes())
    pip = [sys.executable, "-m", "pip", "-q", "--disable-pip-version-check", "--no-input"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp / "dist"), str(src)],
                   check=True, capture_output=True, timeout=300)
    wheel, = (tmp / "dist").glob("omnigen-*.whl")
    site = tmp / "site"
    subprocess.run([*pip, "install", "--no-deps", "--no-index", "--target", str(site), str(wheel)],
                   check=True, capture_output=True, timeout=300)
    return site, wheel


def _source_packages() -> set[str]:
    return {str(p.parent.relative_to(REPO)) for p in (REPO / "omnigen").rglob("__init__.py")
            if "_data" not in p.parts}


def test_the_wheel_ships_every_subpackage_and_the_data(installed):
    _, wheel = installed
    names = zipfile.ZipFile(wheel).namelist()
    shipped = {n.rsplit("/", 1)[0] for n in names if n.endswith("/__init__.py")}
    assert len(_source_packages()) >= 8
    assert _source_packages() <= shipped, _source_packages() - shipped
    for data in ("omnigen/_data/templates/tables.c.j2", "omnigen/_data/robots/zheng2013.toml",
                 "omnigen/_data/firmware/control.c", "omnigen/_data/harness/omnigen_sim.c"):
        assert data in names


def test_an_installed_omnigen_generates_from_outside_the_repository(installed, tmp_path):
    site, _ = installed
    env = {k: v for k, v in os.environ.items() if not k.startswith("OMNIGEN_")}
    env |= {"PYTHONPATH": str(site), "OMNIGEN_CACHE_DIR": str(tmp_path / "cache")}
    where = subprocess.run([sys.executable, "-c", "import omnigen.plan.schedule as m; print(m.__file__)"],
                           cwd=tmp_path, env=env, check=True, capture_output=True, text=True).stdout
    assert Path(where.strip()).is_relative_to(site)
    proc = subprocess.run([sys.executable, "-m", "omnigen.cli", "generate", "--out", "gen"], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert {"tables.c", "schedule.c", "settings_table.h", "board.h"} <= {p.name for p in (tmp_path / "gen").iterdir()}
    assert "zheng2013" in (tmp_path / "gen" / "config.h").read_text(encoding="utf-8")
