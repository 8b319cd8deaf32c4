"""Bit-exact Python twins of the firmware, one module per C unit and named after it."""
