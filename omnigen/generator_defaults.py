"""The generator's defaults that the command line states in its help: here, in a module that
imports nothing heavy, so that building the parser (and `omnigen --help`) loads no numpy.
omnigen.schedule and omnigen.tables use them from here."""
from __future__ import annotations

DEFAULT_TOLERANCE_MM = 0.05         # replay: distance from the planned path
DEFAULT_MAX_ERROR_TICKS = 0.6       # tables: largest error against the float model, PWM ticks
