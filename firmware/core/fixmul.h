/* The fixed-point multiply of the tick: floor(x · r / 2^16) for a 32-bit x and a 16-bit r.
 *
 * On the AVR as eight hardware MULs (about 45 cycles, no call): avr-gcc 5.4 compiles the C
 * form below into two __umulhisi3 calls at best, or a full 32x32 __mulsi3 once inlined (it
 * loses track of the 16-bit operands), three to four times slower. tests/test_firmware.py
 * checks the assembly against Python on edge and random operands in simavr. */
#ifndef FIXMUL_H
#define FIXMUL_H

#include <stdint.h>

__attribute__((always_inline)) static inline uint32_t fixmul_u32_u16_shr16(uint32_t x, uint16_t r)
{
#if defined(__AVR__)
    /* Partial products x_i·r_j land at byte i + j of the 48-bit product; the result is bytes
     * 2..5. Byte 1 (t) only feeds carries into byte 2; byte 0 cannot carry at all. */
    uint32_t res;
    uint8_t t, z;
    __asm__("clr %[z]\n\t"
            "mul %A[x], %A[r]\n\t" /* x0·r0: bytes 0-1, keep the high byte */
            "mov %[t], r1\n\t"
            "mul %D[x], %B[r]\n\t" /* x3·r1: bytes 4-5 */
            "movw %C[res], r0\n\t"
            "mul %B[x], %B[r]\n\t" /* x1·r1: bytes 2-3 */
            "movw %A[res], r0\n\t"
            "mul %A[x], %B[r]\n\t" /* x0·r1: bytes 1-2 */
            "add %[t], r0\n\t"
            "adc %A[res], r1\n\t"
            "adc %B[res], %[z]\n\t"
            "adc %C[res], %[z]\n\t"
            "adc %D[res], %[z]\n\t"
            "mul %B[x], %A[r]\n\t" /* x1·r0: bytes 1-2 */
            "add %[t], r0\n\t"
            "adc %A[res], r1\n\t"
            "adc %B[res], %[z]\n\t"
            "adc %C[res], %[z]\n\t"
            "adc %D[res], %[z]\n\t"
            "mul %C[x], %A[r]\n\t" /* x2·r0: bytes 2-3 */
            "add %A[res], r0\n\t"
            "adc %B[res], r1\n\t"
            "adc %C[res], %[z]\n\t"
            "adc %D[res], %[z]\n\t"
            "mul %C[x], %B[r]\n\t" /* x2·r1: bytes 3-4 */
            "add %B[res], r0\n\t"
            "adc %C[res], r1\n\t"
            "adc %D[res], %[z]\n\t"
            "mul %D[x], %A[r]\n\t" /* x3·r0: bytes 3-4 */
            "add %B[res], r0\n\t"
            "adc %C[res], r1\n\t"
            "adc %D[res], %[z]\n\t"
            "clr __zero_reg__"
            : [res] "=&r"(res), [t] "=&r"(t), [z] "=&r"(z)
            : [x] "r"(x), [r] "r"(r));
    return res;
#else
    /* (hi·2^16 + lo)·r / 2^16 = hi·r + lo·r / 2^16, and hi·r is whole. */
    return (uint32_t)(x >> 16) * r + (((x & 0xffffu) * r) >> 16);
#endif
}

#endif
