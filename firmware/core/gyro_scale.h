/* The gyro's scale correction (the setting imu.gyro_scale_ppm, docs/sensors.md): the heading is
 * read as heading × (1 + ppm / 10^6), in fixed point. Header-only and hardware-free: firmware/imu.c
 * includes it and the host tests compile it against its twin, omnigen/twin/gyro_scale.py.
 *
 * The factor is kept as k = ppm · 2^20 / 10^6 rounded half away from zero (|k| <= 31,457 for the
 * ±30,000 ppm the setting accepts, 0.95 ppm a step); a read adds floor(heading · k / 2^20). The
 * product needs 64 bits (the unwrapped heading times a 15-bit k), which only the read pays: never
 * the tick. */
#ifndef GYRO_SCALE_H
#define GYRO_SCALE_H

#include <stdint.h>

/* 2^20 / 10^6 = 16384 / 15625: ppm · 16384 stays within int32 for any int16 ppm. */
static inline int32_t gyro_scale_q20(int16_t ppm)
{
    const int32_t p = (int32_t)ppm * 16384;
    return (p + (p < 0 ? -7812 : 7812)) / 15625; /* C's division truncates: half away from zero */
}

/* The heading (LSB·tick/256, modulo 2^32 as core/gyro.h keeps it) with the correction k applied,
 * read as int32. The correction is of the heading unwrapped (the reads' differences summed, each
 * read within ±2^31 of the last), so the scaled heading wraps where the raw one does and never
 * jumps at the raw heading's wrap (±1,280° at 131 LSB per °/s). The arithmetic right shift of a
 * negative product is floor (avr-gcc and gcc). */
typedef struct {
    uint32_t last;      /* the raw heading at the last read */
    int64_t unwrapped;  /* the raw heading's total since boot */
} gyro_unwrap_t;

static inline int32_t gyro_scaled(gyro_unwrap_t *u, uint32_t heading, int32_t k)
{
    u->unwrapped += (int32_t)(heading - u->last);
    u->last = heading;
    const int64_t corr = (u->unwrapped * k) >> 20;
    return (int32_t)(heading + (uint32_t)corr);
}

#endif
