"""Where the shipped data (templates, firmware sources, harness, robots) lives.

In a wheel it is omnigen/_data/; in a clone (editable install) it is the repository root.
"""
from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def package_dir() -> Path:
    """omnigen's own package directory (its sources), wherever the module asking lives."""
    return _PACKAGE


def data_root() -> Path:
    bundled = _PACKAGE / "_data"
    if (bundled / "templates").is_dir():
        return bundled
    return _PACKAGE.parent


def templates_dir() -> Path:
    return data_root() / "templates"


def firmware_dir() -> Path:
    return data_root() / "firmware"


def harness_dir() -> Path:
    return data_root() / "harness"


def robots_dir() -> Path:
    return data_root() / "robots"


def default_robot() -> Path:
    return robots_dir() / "zheng2013.toml"
