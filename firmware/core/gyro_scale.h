/* The gyro's scale correction (the setting imu.gyro_scale_ppm, docs/sensors.md): the heading is
 * read as heading × (1 + ppm / 10^6), in fixed point. Header-only and hardware-free: firmware/imu.c
 * includes it and the host tests compile it against its twin, omnigen/twin/gyro_scale.py.
 *
 * The factor is kept as k = ppm · 2^20 / 10^6 rounded half away from zero (|k| <= 31,457 for the
 * ±30,000 ppm the setting accepts, 0.95 ppm a step); a read adds floor(heading · k / 2^20). The
 * product needs 64 bits (a 31-bit heading times a 15-bit k), which only the read pays: never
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
 * read as int32. The arithmetic right shift of a negative product is floor (avr-gcc and gcc). */
static inline int32_t gyro_scaled(uint32_t heading, int32_t k)
{
    const int64_t corr = ((int64_t)(int32_t)heading * k) >> 20;
    return (int32_t)(heading + (uint32_t)corr);
}

#endif
