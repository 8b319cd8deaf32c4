"""The generator's defaults that the command line states in its help: here, in a module that
imports nothing heavy, so that building the parser (and `omnigen --help`) loads no numpy.
omnigen.plan.schedule and omnigen.plan.tables use them from here."""
from __future__ import annotations

DEFAULT_TOLERANCE_MM = 0.05         # replay: distance from the planned path
DEFAULT_MAX_ERROR_TICKS = 0.6       # tables: largest error against the float model, PWM ticks

# calibrate motors: a circle's turn, degrees. Shorter circles measure little; a full circle
# (360) is measured at the gap, one between the bounds at its chord.
TURN_MIN_DEG, TURN_MAX_DEG, FULL_TURN_DEG = 20.0, 135.0, 360.0

# omnigen bench: timed runs of omnigen generate (the median is reported)
GENERATE_RUNS = 5
