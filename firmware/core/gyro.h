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
 * GYRO_REST_SETTLE_TICKS), gyro_est_rest refines the bias as an exponential mean of the samples
 * with weight 2^-GYRO_REST_LOG2, kept with GYRO_REST_LOG2 more fraction bits than the bias. */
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
    GYRO_REST_LOG2 = 6,          /* the mean at stops: time constant 64 samples (1.28 s at 50 Hz) */
    GYRO_REST_SETTLE_TICKS = 10, /* still this long before a sample counts (imu.c) */
};
/* |bias_q8| <= 2^23 (a mean of int16 samples in Q8), so the accumulator's |bias·2^LOG2| < 2^30. */
_Static_assert(GYRO_REST_LOG2 <= 7, "the rest mean's accumulator fits int32");

typedef struct {
    int32_t sum;      /* the samples so far while n < GYRO_BIAS_SAMPLES: |sum| < 2^24 */
    uint16_t n;       /* samples taken into the bias, GYRO_BIAS_SAMPLES once it is known */
    int32_t bias_q8;  /* floor(sum / 2^(LOG2 - 8)): the mean in LSB/256, rounded down */
    uint32_t heading; /* LSB·tick/256, modulo 2^32 */
    int32_t rest_acc; /* bias_q8 · 2^GYRO_REST_LOG2 and its fraction: the mean at stops */
} gyro_est_t;

static inline void gyro_est_reset(gyro_est_t *g)
{
    g->sum = 0;
    g->n = 0;
    g->bias_q8 = 0;
    g->heading = 0;
    g->rest_acc = 0;
}

static inline uint8_t gyro_est_ready(const gyro_est_t *g) { return g->n == GYRO_BIAS_SAMPLES; }

/* One good sample a tick: into the bias until it is known, into the heading from then on.
 * yaw_sign is +1 or -1 (the robot file's imu.yaw_sign). The arithmetic right shift of a negative
 * sum is what avr-gcc and gcc do (and Python's >>): floor. */
static inline void gyro_est_step(gyro_est_t *g, int16_t raw, int8_t yaw_sign)
{
    if (g->n < GYRO_BIAS_SAMPLES) {
        g->sum += raw;
        if (++g->n == GYRO_BIAS_SAMPLES) {
            g->bias_q8 = g->sum >> (GYRO_BIAS_SAMPLES_LOG2 - 8);
            g->rest_acc = g->bias_q8 * ((int32_t)1 << GYRO_REST_LOG2); /* a multiply: << of a negative is UB */
        }
        return;
    }
    /* |raw·256 − bias| < 2^24: no overflow; the sum wraps as uint32 */
    int32_t d = (int32_t)raw * 256 - g->bias_q8;
    g->heading += (uint32_t)(yaw_sign < 0 ? -d : d);
}

/* A sample taken at a stop, after gyro_est_step took it into the heading: the bias moves
 * 2^-GYRO_REST_LOG2 of the way to it (acc += raw·256 − acc/2^LOG2, floored). For a constant
 * sample the accumulator approaches raw·256·2^LOG2 monotonically, never past it, and the bias
 * becomes raw·256 exactly: no rounding offset is left. Nothing before the boot bias is known.
 * Only a sample within band_q8 (LSB/256) of the bias counts: a robot at rest reads its bias and
 * the noise, while one turned by hand at a stop (a bring-up check, a bump) turns, and a bias
 * drifts far slower than anyone turns a robot. */
static inline void gyro_est_rest(gyro_est_t *g, int16_t raw, int32_t band_q8)
{
    if (g->n < GYRO_BIAS_SAMPLES)
        return;
    const int32_t off = (int32_t)raw * 256 - g->bias_q8;
    if (off > band_q8 || off < -band_q8)
        return;
    /* |raw·256| < 2^23, |acc >> LOG2| <= 2^23: the sum stays between acc and raw·256·2^LOG2 */
    g->rest_acc += (int32_t)raw * 256 - (g->rest_acc >> GYRO_REST_LOG2);
    g->bias_q8 = g->rest_acc >> GYRO_REST_LOG2;
}

#endif
