/* The cross-track estimate of the path-following law (docs/control.md#cross-track): the offset
 * the heading hold's past errors have driven the robot off its plan, integrated from the
 * encoders' distance, and the approach angle it asks the arc law for. Header-only and
 * hardware-free: control.c includes it with OMNIGEN_IMU and OMNIGEN_ENCODERS only (a build without
 * both compiles none of it) and the host tests compile it against its twin, omnigen/twin/track.py,
 * bit for bit.
 *
 * Units: a heading error is the gyro's (core/gyro.h: LSB·tick/256), the error heading_step
 * corrected; a distance mm·2^16, signed (reverse < 0); the offset y mm·2^16, left of the plan's
 * heading > 0 (the chassis' frame, so reverse keeps the sign). Every product is int64 and every
 * shift floors (avr-gcc, gcc and Python alike); it runs between ticks. */
#ifndef CORE_TRACK_H
#define CORE_TRACK_H

#include <stdint.h>

#define TRACK_DS_MAX_Q16 (1L << 20) /* a step's distance taken at most 16 mm (no tick drives so far) */
enum {
    TRACK_E_SHIFT = 8,         /* e in rad·2^32 = (e >> 8)·track_mul */
    TRACK_Y_SHIFT = 8,         /* approach = ((y >> 8)·approach_mul) >> 8 */
};

/* The caller keeps ((e_max + 255) >> 8)·track_mul < 2^31 (e_max under half a radian) and
 * ((y_max_q16 + 255) >> 8)·approach_mul < 2^31, so the products fit int32 (control.c asserts
 * config.h's): the shift floors, so −e_max >> 8 is −((e_max + 255) >> 8), one more than e_max >> 8
 * in size. Only the distance's product is int64, its high word the result. */
typedef struct {
    int32_t track_mul;    /* radians per 2^8 gyro units · 2^32 (= per unit · 2^40); 0 = no estimate */
    int32_t e_max;        /* |heading error| taken at most this (small angles: sin e ~ e) */
    int32_t approach_mul; /* gyro units of approach angle per mm of offset (1/D rad per mm) */
    int32_t y_max_q16;    /* the offset the approach counts, at most this: its bound */
} track_params_t;

typedef struct {
    int32_t y_q16; /* the offset from the plan, mm·2^16 */
} track_t;

static inline void track_reset(track_t *t)
{
    t->y_q16 = 0;
}

static inline int32_t track_clamp(int32_t v, int32_t max)
{
    return v > max ? max : v < -max ? -max : v;
}

/* After heading_step: the heading error e it corrected (measured − reference), the steering the
 * tick planned, and the distance the encoders measured over the frame that heading was read in.
 * An arc tick moves the offset by ds·sin e (~ ds·e, floored); a crab goes sideways to the arc's frame and
 * holds its own direction (heading.h), so it starts the offset again from 0. */
static inline void track_step(track_t *t, const track_params_t *p, uint8_t crab, int32_t e, int32_t ds_q16)
{
    if (crab) {
        t->y_q16 = 0;
        return;
    }
    const int32_t ds = track_clamp(ds_q16, TRACK_DS_MAX_Q16);
    const int32_t e_q32 = (track_clamp(e, p->e_max) >> TRACK_E_SHIFT) * p->track_mul;
    const int32_t dy = (int32_t)(((int64_t)ds * e_q32) >> 32); /* |.| <= 2^19 */
    /* y + dy, saturated (a symmetric range) */
    t->y_q16 = dy > 0 && t->y_q16 > INT32_MAX - dy ? INT32_MAX
             : dy < 0 && t->y_q16 < -INT32_MAX - dy ? -INT32_MAX
             : t->y_q16 + dy;
}

/* The approach angle for the next arc tick: y / D in gyro units, y bounded; heading_step adds it
 * to its error (the sign of the motion's direction applied there). */
static inline int32_t track_approach(const track_t *t, const track_params_t *p)
{
    return ((track_clamp(t->y_q16, p->y_max_q16) >> TRACK_Y_SHIFT) * p->approach_mul) >> TRACK_Y_SHIFT;
}

#endif
