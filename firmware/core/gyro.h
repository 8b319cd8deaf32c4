/* The gyro's bias at rest and the heading it integrates, in fixed point (docs/sensors.md).
 * Header-only and hardware-free: firmware/imu.c includes it (so a build without OMNIGEN_IMU
 * compiles none of it) and the host tests compile it against its twin, omnigen/twin/gyro.py.
 *
 * Units: a sample is the gyro register's raw LSB; the bias is in LSB/256 (Q8); the heading is the
 * sum over ticks of (sample·256 − bias)·yaw_sign, in LSB·tick/256: divide by 256, the tick rate
 * and the LSB per °/s for degrees. It is kept modulo 2^32 (unsigned arithmetic, no overflow
 * to undefined behaviour) and read as int32: ±2^31 is ±2,561° at ±500 °/s and 50 Hz.
 *
 * At stops (the caller decides: motors off, no servo swinging, a settle of
 * GYRO_REST_SETTLE_TICKS), gyro_est_rest refines the bias with every sample: an exponential mean
 * whose weight halves each time the count of samples in the bias doubles (2^-10 from the 512th
 * sample, 2^-11 from the 1024th, ...), down to a floor of 2^-GYRO_REST_LOG2_MAX, so the estimate
 * only gets better with rest (nearly as a mean of all the samples would) and still follows a
 * slow drift once the floor is reached. Its fraction below the Q8 bias is kept apart. */
#ifndef GYRO_H
#define GYRO_H

#include <stdint.h>

enum {
    GYRO_BIAS_SAMPLES_LOG2 = 9, /* 512 samples at rest, at least the 500 the estimate needs */
    GYRO_BIAS_SAMPLES = 1 << GYRO_BIAS_SAMPLES_LOG2,
};
/* The mean in Q8 is sum · 256 / 512 = sum / 2: a shift, since 512 >= 256. */
_Static_assert(GYRO_BIAS_SAMPLES_LOG2 >= 8, "the bias's Q8 mean is a right shift of the sum");

enum {
    GYRO_REST_LOG2_MAX = 14,     /* the weight's floor 2^-14: a time constant of 16,384 samples (328 s) */
    GYRO_REST_N_MAX = 1 << (GYRO_REST_LOG2_MAX - 1), /* the count the floor is reached at (8,192) */
    GYRO_REST_SETTLE_TICKS = 10, /* still this long before a sample counts (imu.c) */
};
/* The fraction is below 2^GYRO_REST_LOG2_MAX, in a uint16_t; frac + off (|off| <= 2^24, below)
 * fits int32 for any weight. */
_Static_assert(GYRO_REST_LOG2_MAX <= 16 && GYRO_REST_LOG2_MAX > GYRO_BIAS_SAMPLES_LOG2 + 1,
               "the fraction fits uint16_t and the floor comes after the first halving");

typedef struct {
    int32_t sum;      /* the samples so far while n < GYRO_BIAS_SAMPLES: |sum| < 2^24 */
    uint16_t n;       /* samples in the bias: the boot's 512, then each one at a stop, to GYRO_REST_N_MAX */
    int32_t bias_q8;  /* the mean in LSB/256, rounded down: |bias_q8| <= 2^23 (a mean of int16 samples) */
    uint32_t heading; /* LSB·tick/256, modulo 2^32 */
    uint16_t frac;    /* the mean's part below bias_q8, in 2^-gyro_rest_log2(n) of an LSB/256 */
} gyro_est_t;

static inline void gyro_est_reset(gyro_est_t *g)
{
    g->sum = 0;
    g->n = 0;
    g->bias_q8 = 0;
    g->heading = 0;
    g->frac = 0;
}

static inline uint8_t gyro_est_ready(const gyro_est_t *g) { return g->n >= GYRO_BIAS_SAMPLES; }

/* The weight's log2 for a stop sample once n samples are in the bias: their bit length (n in
 * [2^(k-1), 2^k) gives 2^-k, so the weight is below 1/n, a mean of n+1 samples' 1/(n+1) at most
 * halved), at most GYRO_REST_LOG2_MAX. n >= GYRO_BIAS_SAMPLES here: at least 10. */
static inline uint8_t gyro_rest_log2(uint16_t n)
{
    uint8_t k = GYRO_BIAS_SAMPLES_LOG2 + 1;
    while (k < GYRO_REST_LOG2_MAX && (n >> k) != 0)
        k++;
    return k;
}

/* One good sample a tick: into the bias until it is known, into the heading from then on.
 * yaw_sign is +1 or -1 (the robot file's imu.yaw_sign). The arithmetic right shift of a negative
 * sum is what avr-gcc and gcc do (and Python's >>): floor. */
static inline void gyro_est_step(gyro_est_t *g, int16_t raw, int8_t yaw_sign)
{
    if (g->n < GYRO_BIAS_SAMPLES) {
        g->sum += raw;
        if (++g->n == GYRO_BIAS_SAMPLES) {
            g->bias_q8 = g->sum >> (GYRO_BIAS_SAMPLES_LOG2 - 8);
            /* the bits the shift dropped, in the 2^-(LOG2 + 1) the first stop sample's weight is in:
             * bias_q8 + frac/2^(LOG2 + 1) is the boot mean exactly */
            g->frac = (uint16_t)(((uint32_t)g->sum & ((1u << (GYRO_BIAS_SAMPLES_LOG2 - 8)) - 1u))
                                 << (GYRO_BIAS_SAMPLES_LOG2 + 1 - (GYRO_BIAS_SAMPLES_LOG2 - 8)));
        }
        return;
    }
    /* |raw·256 − bias| < 2^24: no overflow; the sum wraps as uint32 */
    int32_t d = (int32_t)raw * 256 - g->bias_q8;
    g->heading += (uint32_t)(yaw_sign < 0 ? -d : d);
}

/* A sample taken at a stop, after gyro_est_step took it into the heading: with k =
 * gyro_rest_log2(n) and the mean M = bias_q8 + frac/2^k, M·2^k += raw·256 − bias_q8, i.e. the
 * mean moves 2^-k of the way to the sample (from its floor, bias_q8): frac takes the step and
 * bias_q8 its whole units (floored). When the count reaches the next power of two, frac doubles
 * into the next k's units (M unchanged), to the floor at GYRO_REST_N_MAX. For a constant sample
 * the mean approaches raw·256 monotonically, never past it, and ends on it exactly (the
 * fraction leaves no rounding offset); samples within [lo, hi] keep it within [lo, hi]·256.
 * Nothing before the boot bias is known. Only a sample within band_q8 (LSB/256) of the bias
 * counts: a robot at rest reads its bias and the noise, while one turned by hand at a stop (a
 * bring-up check, a bump) turns, and a bias drifts far slower than anyone turns a robot. */
static inline void gyro_est_rest(gyro_est_t *g, int16_t raw, int32_t band_q8)
{
    if (g->n < GYRO_BIAS_SAMPLES)
        return;
    /* |raw·256| <= 2^23 and |bias_q8| <= 2^23 (within the samples' range): |off| <= 2^24 */
    const int32_t off = (int32_t)raw * 256 - g->bias_q8;
    if (off > band_q8 || off < -band_q8)
        return;
    const uint8_t k = gyro_rest_log2(g->n);
    const int32_t t = (int32_t)g->frac + off; /* |t| < 2^16 + 2^24 */
    g->bias_q8 += t >> k;                     /* floor: what avr-gcc, gcc and Python's >> do */
    g->frac = (uint16_t)((uint32_t)t & ((1ul << k) - 1u));
    if (g->n < GYRO_REST_N_MAX && gyro_rest_log2(++g->n) != k)
        g->frac <<= 1; /* below 2^(k+1) <= 2^GYRO_REST_LOG2_MAX */
}

#endif
