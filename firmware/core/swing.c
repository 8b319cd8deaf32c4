/* The servos' swing; see swing.h. */
#include "swing.h"

uint8_t swing_ticks(const swing_params_t *p, uint8_t steer_from, int32_t value_from, uint8_t steer_to,
                    int32_t value_to)
{
    if (steer_from != steer_to)
        return p->full_ticks;
    if (swing_free(p, steer_from, value_from, steer_to, value_to))
        return 0;
    /* a crab change: beyond 327 deg (no crab range is that wide) the whole range, so
     * d·q16_per_cdeg + dead_q16 fits 32 bits (dead_q16 < 2^24) */
    const uint32_t d = value_to > value_from ? (uint32_t)value_to - (uint32_t)value_from
                                             : (uint32_t)value_from - (uint32_t)value_to;
    if (d > 0x7fffu)
        return p->full_ticks;
    const uint32_t n = (p->dead_q16 + d * p->q16_per_cdeg + 0xffffu) >> 16;
    return n < p->full_ticks ? (uint8_t)n : p->full_ticks;
}
