"""Ship the top-level templates/, firmware/, harness/ and robots/ inside the wheel.

The repository keeps them at its root; at build time they are copied to
omnigen/_data/ so an installed omnigen can render, build and simulate without a clone.
"""
import pathlib
import shutil

from setuptools import setup
from setuptools.command.build_py import build_py

DATA_DIRS = ("templates", "firmware", "harness", "robots")


class BuildPyWithData(build_py):
    def run(self):
        super().run()
        target = pathlib.Path(self.build_lib) / "omnigen" / "_data"
        for name in DATA_DIRS:
            if pathlib.Path(name).is_dir():
                shutil.copytree(name, target / name, dirs_exist_ok=True,
                                ignore=shutil.ignore_patterns("__pycache__", "*.o", "*.elf"))


setup(cmdclass={"build_py": BuildPyWithData})
