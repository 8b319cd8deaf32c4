/* The wheel-speed loop (docs/control.md#wheel-speed-loop): the encoders' counts against the travel
 * the staged steps asked, per side, trim the motors' duty factor (motor.c) within ±10 %. Compiled
 * only with OMNIGEN_ENCODERS; the arithmetic is core/speedloop.h's. */
#ifndef SPEED_H
#define SPEED_H

#include <stdint.h>

/* Once a tick, after it (pose_update): the counts of the frame the pose's step took (two ticks
 * older than the staged step). */
void speed_update(int32_t dl, int32_t dr);
/* The setting encoders.speed_loop: 0 = off, the trims back to 1 (the plan's duty exactly). */
void speed_set_enabled(uint8_t on);

#endif
