/* The fixed-point multiply of the tick, as 16x16->32 hardware multiplies. avr-gcc 5.4 turns
 * (uint32_t)(uint16_t)(x >> 16) * r into a full 32x32 __mulsi3 (about three times slower):
 * the empty asm hides where the 16-bit operands came from, so __umulhisi3 stays. */
#ifndef FIXMUL_H
#define FIXMUL_H

#include <stdint.h>

static inline uint32_t fixmul_u16x16(uint16_t a, uint16_t b)
{
    __asm__("" : "+r"(a));
    __asm__("" : "+r"(b));
    return (uint32_t)a * b;
}

/* floor(x · r / 2^16) exactly (x·r needs up to 48 bits; the result must fit 32 bits):
 * (hi·2^16 + lo)·r / 2^16 = hi·r + lo·r / 2^16, and hi·r is whole. */
static inline uint32_t fixmul_u32_u16_shr16(uint32_t x, uint16_t r)
{
    return fixmul_u16x16((uint16_t)(x >> 16), r) + (fixmul_u16x16((uint16_t)x, r) >> 16);
}

#endif
