"""Draw docs/figures/kinematics.png (omnigen.gen.plotting.kinematics_png). Run by `make figures`."""
from __future__ import annotations

import sys
from pathlib import Path

from omnigen.gen.plotting import kinematics_png
from omnigen.model.robot import load

if __name__ == "__main__":
    Path(sys.argv[2]).write_bytes(kinematics_png(load(sys.argv[1])))
