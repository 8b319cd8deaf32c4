"""From a path or a room to what the firmware drives: planners, the fit, tables, schedules,
coverage."""
