"""The toolchain and the simulator: compile and fuse the firmware, run it in simavr."""
