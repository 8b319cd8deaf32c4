/* The wheel-speed loop on the encoders (docs/control.md#wheel-speed-loop): per side, the encoder
 * counts of a window of steady frames against the travel the staged steps asked of the side's
 * wheel, and a bounded integral law on a third duty factor (the trim, beside the gain's and the
 * battery's in motor.c), so a motor gain the robot file does not state no longer makes every leg
 * short. Header-only and hardware-free: firmware/speed.c includes it with OMNIGEN_ENCODERS only
 * (a build without encoders compiles none of it) and the host tests compile it against its twin,
 * omnigen/twin/speed.py, bit for bit.
 *
 * Units: a chassis step mm/tick·2^16, signed (reverse < 0); a side's speed ratio Q14 (the wheel's
 * speed over the chassis'); counts as the encoders count them (+ forward); the trim Q2.14. Every
 * shift floors, every division truncates (avr-gcc, gcc and Python's twin alike); it runs between
 * ticks, once after each (pose_update), never in one. */
#ifndef CORE_SPEEDLOOP_H
#define CORE_SPEEDLOOP_H

#include <stdint.h>

#include "fixmul.h"

enum {
    SPEED_WINDOW_TICKS = 25,   /* the staged steps a window compares (0.5 s at 50 Hz) */
    SPEED_LAG_TICKS = 2,       /* a tick's frame is counted two ticks later (pose.c's LAG) */
    SPEED_SETTLE_TICKS = 5,    /* the same step this many ticks before a window opens */
    SPEED_GAIN_SHIFT = 2,      /* a window moves the trim by 1/4 of its relative error */
    SPEED_TRIM_ONE_Q14 = 1 << 14,
    SPEED_TRIM_MIN_Q14 = 14746, /* 0.9: the trim stays within ±10 % */
    SPEED_TRIM_MAX_Q14 = 18022, /* 1.1 */
    SPEED_TRUST_SHIFT = 3,     /* a window 1/8 off or more is no gain (a stall, a wheel in the air) */
    SPEED_MIN_COUNTS = 128,    /* the least travel a window takes, in counts (the count's step) */
    SPEED_DCOUNT_MAX = 1023,   /* a frame's counts taken at most this (a window's sum fits int16) */
};
#define SPEED_STEP_MAX_Q16 (1L << 20) /* a chassis step taken at most 16 mm (no tick drives so far) */

_Static_assert((long)(SPEED_WINDOW_TICKS + SPEED_LAG_TICKS) * SPEED_DCOUNT_MAX < 32768, "a window's counts fit int16");

typedef struct {
    uint32_t mm_q24_per_count; /* config.h ENC_MM_Q24_PER_COUNT: a count's wheel travel, mm·2^24 */
    uint32_t min_want_q16;     /* SPEED_MIN_COUNTS counts' travel, mm·2^16: less is not taken */
} speed_params_t;

/* The trims themselves (Q2.14, the duty's third factor per side) are the caller's: motor.c keeps
 * them beside the gain and the battery, and sets them back to 1 on a new gain. */
typedef struct {
    uint32_t want_q16[2];  /* the open window: the travel its steps asked each side, mm·2^16 */
    int16_t got[2];        /* ... and the counts of the same frames, + the way it drives */
    int32_t step_q16;      /* the last tick's signed chassis step (0: not driving) */
    uint8_t steady;        /* ticks that step has lasted, saturating */
    uint8_t n;             /* ticks into the open window; 0 = none open */
} speed_t;

/* The window closed (the trims are not touched: a property of the motors, kept across legs and
 * stops). */
static inline void speed_restart(speed_t *s)
{
    s->step_q16 = 0;
    s->steady = 0;
    s->n = 0;
}

static inline int32_t speed_clamp(int32_t v, int32_t lo, int32_t hi)
{
    return v < lo ? lo : v > hi ? hi : v;
}

/* One side's window closed: the trim moved by its relative error (want − got) / want, shifted,
 * within its bounds; 1 if it changed. A window with too little travel (the count's step would
 * dominate) or 1/8 off or more (no gain residual: a stalled wheel, one in the air, no encoder) is
 * not taken. */
static inline uint8_t speed_close(const speed_t *s, const speed_params_t *p, uint16_t trim_q14[2], uint8_t side)
{
    const uint32_t want = s->want_q16[side];
    if (want < p->min_want_q16 || want == 0)
        return 0;
    if (s->got[side] < 0)
        return 0;
    const int32_t want8 = (int32_t)(want >> 8); /* mm·2^8, < 2^19 */
    /* counts < 2^15 times a count's travel (< 2^32), >> 16: < 2^31 */
    const int32_t got8 = (int32_t)fixmul_u32_u16_shr16(p->mm_q24_per_count, (uint16_t)s->got[side]);
    const int32_t err8 = want8 - got8;
    if ((err8 < 0 ? -err8 : err8) >= want8 >> SPEED_TRUST_SHIFT)
        return 0;
    const int32_t rel_q14 = err8 * (int32_t)SPEED_TRIM_ONE_Q14 / want8; /* |err8| < 2^16: fits */
    const uint16_t was = trim_q14[side];
    trim_q14[side] = (uint16_t)speed_clamp((int32_t)was + (rel_q14 >> SPEED_GAIN_SHIFT), SPEED_TRIM_MIN_Q14,
                                           SPEED_TRIM_MAX_Q14);
    return trim_q14[side] != was;
}

/* After a tick, with the sides' trims (moved where a window closes): whether the robot drives with the loop on (a live drive or a run), the chassis
 * step the tick staged (st.speed_q16) and its sides' ratios, and the counts of the frame two
 * ticks older (pose_update's). A window is the same nonzero step for its whole length, opened
 * SPEED_SETTLE_TICKS after the step began: anything else (a stop, a start, a cusp, a swing, a
 * direction change, a new speed) closes it untaken. Its first SPEED_WINDOW_TICKS ticks add the
 * travel they stage; the counts of those frames arrive SPEED_LAG_TICKS later, and then it closes.
 * Returns bit s set where side s's trim changed. */
static inline uint8_t speed_step(speed_t *s, const speed_params_t *p, uint16_t trim_q14[2], uint8_t driving,
                                 int32_t step_q16, const uint16_t ratio_q14[2], int32_t dl, int32_t dr)
{
    if (!driving || step_q16 == 0 || step_q16 != s->step_q16) {
        speed_restart(s);
        s->step_q16 = driving ? step_q16 : 0;
        return 0;
    }
    if (s->steady < 0xff)
        s->steady++;
    if (s->n == 0) {
        if (s->steady < SPEED_SETTLE_TICKS)
            return 0;
        s->want_q16[0] = s->want_q16[1] = 0;
        s->got[0] = s->got[1] = 0;
    }
    const uint8_t i = s->n;
    const int32_t d[2] = {dl, dr};
    const uint32_t abs_step = step_q16 < 0 ? 0u - (uint32_t)step_q16 : (uint32_t)step_q16;
    const uint32_t step = abs_step > (uint32_t)SPEED_STEP_MAX_Q16 ? (uint32_t)SPEED_STEP_MAX_Q16 : abs_step;
    for (uint8_t side = 0; side < 2; side++) {
        if (i < SPEED_WINDOW_TICKS) /* < 2^22 a tick: the window's sum < 2^27 */
            s->want_q16[side] += fixmul_u32_u16_shr16(step << 2, ratio_q14[side]);
        if (i >= SPEED_LAG_TICKS) {
            const int32_t c = speed_clamp(d[side], -SPEED_DCOUNT_MAX, SPEED_DCOUNT_MAX);
            s->got[side] = (int16_t)(s->got[side] + (step_q16 < 0 ? -c : c));
        }
    }
    if (i + 1 < SPEED_WINDOW_TICKS + SPEED_LAG_TICKS) {
        s->n = (uint8_t)(i + 1);
        return 0;
    }
    s->n = 0; /* the next window opens at once: the step is still steady */
    return (uint8_t)(speed_close(s, p, trim_q14, 0) | (speed_close(s, p, trim_q14, 1) << 1));
}

#endif
