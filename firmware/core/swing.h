/* The servos' swing: how long the motors stay off after the servo targets change, so no wheel
 * is driven while its servo still turns it (a wheel swinging as it rolls slips and scrubs).
 * One rule, hardware-free so the host checks it bit for bit against its Python twin
 * (omnigen.twin.control.swing_ticks):
 *   - a switch between arc and crab steering (or a reset: the servos' start is unknown): the
 *     whole range, the ticks a `run` settles at its start (dead time + 2·max_deg / slew);
 *   - a crab angle change beyond what the servos turn in one tick: the dead time plus the
 *     change over the slew rate, rounded up to whole ticks (at most the whole range);
 *   - anything else (arc to arc, a small crab change): none, the servos follow as they go.
 * The control tick (control.c) keeps the larger of what is left and what a new change needs,
 * and counts it down every tick whatever the mode: a stop, a pause or a new command never cuts
 * it short. */
#ifndef CORE_SWING_H
#define CORE_SWING_H

#include <stdint.h>

typedef struct {
    uint8_t full_ticks;     /* the whole range */
    uint16_t free_cdeg;     /* a crab change up to this turns within one tick */
    uint32_t dead_q16;      /* dead time, ticks·2^16 */
    uint16_t q16_per_cdeg;  /* slew: ticks·2^16 per 0.01 deg, rounded up */
} swing_params_t;

enum { SWING_ARC = 0, SWING_CRAB = 1 }; /* = CONTROL_STEER_* */

/* The rule's cheap answer: the change needs no swing (arc to arc, or a crab change the servos
 * turn within one tick, as the heading hold's every tick is). Inline, so the tick pays no call
 * for it; swing_ticks gives 0 for exactly these. */
static inline uint8_t swing_free(const swing_params_t *p, uint8_t steer_from, int32_t value_from, uint8_t steer_to,
                                 int32_t value_to)
{
    if (steer_from != steer_to)
        return 0;
    if (steer_to != SWING_CRAB)
        return 1;
    /* |to - from| without overflow */
    const uint32_t d = value_to > value_from ? (uint32_t)value_to - (uint32_t)value_from
                                             : (uint32_t)value_from - (uint32_t)value_to;
    return d <= p->free_cdeg;
}

/* Ticks the motors stay off after the servo target (steer, value: kappa_q32 or phi_cdeg)
 * changes from `from` to `to`. */
uint8_t swing_ticks(const swing_params_t *p, uint8_t steer_from, int32_t value_from, uint8_t steer_to,
                    int32_t value_to);

#endif
