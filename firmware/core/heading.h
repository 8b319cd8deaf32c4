/* The heading hold (docs/control.md#closed-loop-heading-hold): the planned heading integrated
 * from what the tick commands, its error against the gyro's heading, and the bounded corrections
 * the next tick adds to its curvature (arc) or its crab angle. Header-only and hardware-free:
 * control.c includes it with OMNIGEN_IMU only (a build without a gyro compiles none of it) and
 * the host tests compile it against its twin, omnigen/twin/heading.py, bit for bit.
 *
 * Units: a heading is the gyro's (core/gyro.h): LSB·tick/256, modulo 2^32, counter-clockwise
 * positive; kappa_q32 and speed_q16 are the tick's (docs/fixedpoint.md), phi in 0.01 deg. Every
 * product is int64 and every shift floors (avr-gcc, gcc and Python alike). It runs once a tick,
 * after it (main loop, control_heading), so none of its 64-bit arithmetic is in the tick. */
#ifndef CORE_HEADING_H
#define CORE_HEADING_H

#include <stdint.h>

enum {
    HEADING_ARC = 0, HEADING_CRAB = 1, /* = CONTROL_STEER_* */
    /* The gyro's heading after tick k holds the reads up to tick k's; that read was started
     * after tick k - 1, at the start of frame k - 1, so it measures frame k - 2, which tick k - 3
     * staged: the planned yaw joins the reference as late. */
    HEADING_DELAY_TICKS = 3,
    /* A crab's direction counts once it has gone this many ticks at its angle: its swing yaws the
     * chassis as planned while the motors wait, the motors go as the swing ends, and the gyro
     * shows the swing's last ticks that late. */
    HEADING_SETTLE_TICKS = HEADING_DELAY_TICKS + 1,
    /* The curvature a tick commands leads the robot by the servos' pre-steer (the schedule looks
     * it up that far ahead, so the servos, that late, have it on time): its yaw is driven
     * kappa_lag ticks later, at most this many. */
    HEADING_KAPPA_LAG_MAX = 4,
    HEADING_YAW_SHIFT = 30,  /* yaw = ((kappa_q32·speed_q16 >> 16)·yaw_mul) >> 30 */
    HEADING_GAIN_SHIFT = 16, /* d_kappa = (e·gain_mul) >> 16 */
    HEADING_CDEG_SHIFT = 8,  /* planned heading = (cdeg·cdeg_mul) >> 8, gyro units */
};

typedef struct {
    int32_t yaw_mul;        /* gyro units per radian / 4 (= 2^30 / 2^32), rounded */
    int32_t gain_mul;       /* kappa_q32 per gyro unit of error · 2^16; 0 = no arc correction */
    int32_t dkappa_max_q32; /* |arc correction| at most this */
    int32_t phi_mul;        /* 0.01 deg per gyro unit · 2^32 */
    int16_t dphi_max_cdeg;  /* |crab correction| at most this */
    uint16_t dphi_step_cdeg;/* ... and it moves at most this a tick: no swing (core/swing.h) */
    int32_t cdeg_mul;       /* gyro units per 0.01 deg · 2^8: a schedule's planned heading */
    uint8_t kappa_lag;      /* the pre-steer in whole ticks, <= HEADING_KAPPA_LAG_MAX */
} heading_params_t;

typedef struct {
    uint32_t ref;                          /* the planned heading, mod 2^32 */
    int32_t due[HEADING_DELAY_TICKS];      /* planned yaw the gyro has not seen yet, newest first */
    int32_t kappa[HEADING_KAPPA_LAG_MAX];  /* the last ticks' planned curvature, newest first */
    uint32_t crab_ref;                     /* the measured heading the crab settled in */
    int32_t crab_phi;                      /* ... for this planned angle */
    uint8_t crab_moved;                    /* its ticks under way, up to HEADING_SETTLE_TICKS */
    int32_t dkappa_q32;                    /* what the next arc tick adds to its curvature */
    int16_t dphi_cdeg;                     /* ... and the next crab tick to its angle */
    uint32_t start;                        /* the measured heading the schedule started at */
    uint8_t anchored;                      /* ... known: the loop has run since then */
} heading_t;

/* Open loop (and the start of a loop): the reference is what the gyro measures now, and so is
 * the start a schedule's planned headings count from (the caller clears `anchored` where the
 * loop restarts mid-run: that start is not the schedule's). */
static inline void heading_reset(heading_t *h, uint32_t measured)
{
    h->start = measured;
    h->anchored = 1;
    h->ref = measured;
    for (uint8_t i = 0; i < HEADING_DELAY_TICKS; i++)
        h->due[i] = 0;
    for (uint8_t i = 0; i < HEADING_KAPPA_LAG_MAX; i++)
        h->kappa[i] = 0;
    h->crab_ref = measured;
    h->crab_phi = 0;
    h->crab_moved = 0;
    h->dkappa_q32 = 0;
    h->dphi_cdeg = 0;
}

/* The planned yaw of one tick of curvature kappa at the step speed (signed: reverse turns the
 * other way), in gyro units. */
static inline int32_t heading_yaw(const heading_params_t *p, int32_t kappa_q32, int32_t speed_q16)
{
    const int64_t rad_q32 = ((int64_t)kappa_q32 * speed_q16) >> 16;
    return (int32_t)((rad_q32 * p->yaw_mul) >> HEADING_YAW_SHIFT);
}

static inline int32_t heading_clamp(int64_t v, int32_t max)
{
    return v > max ? max : v < -max ? -max : (int32_t)v;
}

/* a + b, saturated at the ends of int32 */
static inline int32_t heading_add_sat(int32_t a, int32_t b)
{
    if (b > 0 && a > INT32_MAX - b)
        return INT32_MAX;
    if (b < 0 && a < INT32_MIN - b)
        return INT32_MIN;
    return a + b;
}

/* After a tick: its planned steering (steer, value: kappa_q32 or phi_cdeg, before any
 * correction) and staged speed, the gyro's heading now, and for a crab the plan's heading there
 * (0.01 deg from the schedule's start; has_plan 0: unknown); `approach` the angle (gyro units,
 * |approach| < 2^31) an arc aims off its reference to close a cross-track offset (core/track.h;
 * 0 without one).
 * Sets the corrections for the next. */
static inline void heading_step(heading_t *h, const heading_params_t *p, uint32_t measured, uint8_t steer,
                                int32_t value, int32_t speed_q16, uint8_t has_plan, int32_t plan_cdeg,
                                int32_t approach)
{
    h->ref += (uint32_t)h->due[HEADING_DELAY_TICKS - 1];
    for (uint8_t i = HEADING_DELAY_TICKS - 1; i > 0; i--)
        h->due[i] = h->due[i - 1];
    /* this tick's step at the curvature commanded kappa_lag ticks ago; a crab does not turn */
    const int32_t kappa_now = steer == HEADING_ARC ? value : 0;
    int32_t kappa = kappa_now;
    if (p->kappa_lag) {
        kappa = h->kappa[p->kappa_lag - 1];
        for (uint8_t i = HEADING_KAPPA_LAG_MAX - 1; i > 0; i--)
            h->kappa[i] = h->kappa[i - 1];
        h->kappa[0] = kappa_now;
    }
    h->due[0] = steer == HEADING_ARC ? heading_yaw(p, kappa, speed_q16) : 0;

    /* Arc: d_kappa = -(e + approach) / L (forward; reverse turns the other way, and its offset
     * the same way: the approach's sign follows the motion's), bounded. */
    const int32_t e = (int32_t)(measured - h->ref);
    const int32_t ea = heading_add_sat(e, speed_q16 > 0 ? approach : speed_q16 < 0 ? -approach : 0);
    const int32_t c = heading_clamp(((int64_t)ea * p->gain_mul) >> HEADING_GAIN_SHIFT, p->dkappa_max_q32);
    h->dkappa_q32 = speed_q16 > 0 ? -c : speed_q16 < 0 ? c : 0;

    /* Crab: the wheels stay parallel and cannot turn the chassis, so hold the direction of travel
     * instead: phi_plan - (heading change since this crab settled). Until it has moved
     * HEADING_SETTLE_TICKS since its angle was new the reference follows the gyro (a stop with
     * the same angle keeps it). */
    if (steer != HEADING_CRAB || value != h->crab_phi) {
        h->crab_moved = 0;
        h->crab_phi = steer == HEADING_CRAB ? value : 0;
    }
    if (h->crab_moved < HEADING_SETTLE_TICKS) {
        h->crab_ref = measured;
        h->dphi_cdeg = 0;
        if (steer == HEADING_CRAB && speed_q16 != 0)
            h->crab_moved++;
        return;
    }
    /* With the plan's heading the reference is the plan's, so the crab goes in the plan's world
     * direction whatever yaw its swing gave; without it, the heading the crab settled in. */
    uint32_t ref = h->crab_ref;
    if (has_plan && h->anchored)
        ref = h->start + (uint32_t)(((int64_t)plan_cdeg * p->cdeg_mul) >> HEADING_CDEG_SHIFT);
    const int32_t turned = (int32_t)(measured - ref);
    const int32_t want = heading_clamp(-(((int64_t)turned * p->phi_mul) >> 32), p->dphi_max_cdeg);
    const int32_t d = want - h->dphi_cdeg;
    const int32_t step = p->dphi_step_cdeg;
    h->dphi_cdeg = (int16_t)(h->dphi_cdeg + (d > step ? step : d < -step ? -step : d));
}

#endif
