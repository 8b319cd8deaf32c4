"""omnigen: a four-wheel-steering robot's float model, proven fixed-point tables and schedules,
and the AVR firmware that runs them."""

__version__ = "0.1.0"
