/* Curvature -> servo OCRs and wheel speed ratios by linear interpolation in the generated
 * tables (tables.h/.c from `omnigen tables`). Integer only, no division, no 32x32 multiply;
 * omnigen/tables.py holds the bit-exact Python model, and the tests compare the two on every
 * input (host) and on a sweep under simavr (the AVR multiply). Format: docs/tables.md. */
#include "kin.h"

#include <stddef.h>

#include "progmem.h"
#include "tables.h"

#if !defined(KIN_TABLES_FORMAT) || KIN_TABLES_FORMAT != 1
#error Regenerate tables.h/tables.c with this omnigen (`omnigen tables`): kin.c reads table format 1
#endif

_Static_assert(KIN_NODES >= 2 && KIN_NODES <= 256, "the node index is one byte");
/* The rounding relies on >> of a negative int32 being arithmetic: implementation-defined, and
 * so documented by gcc and avr-gcc. */
_Static_assert((-3 >> 1) == -2, "arithmetic right shift");

/* Inlined: called four times, and as calls they cost more than they save here. */
#define KIN_INLINE __attribute__((always_inline)) static inline

/* (d * f + 2^15) >> 16: a signed 16 x unsigned 16 product, rounded to its high half. */
KIN_INLINE int16_t mul_round16(int16_t d, uint16_t f)
{
#if defined(__AVR_HAVE_MUL__)
    /* Four 8x8 hardware multiplies, ~20 cycles; libgcc's __usmulhisi3 plus the call and the
     * rounding cost about twice that. Bytes 1..3 of the 32-bit sum are accumulated in t:r; bit
     * 15 (the top of t) is the rounding carry. Equals the C below for every input (simavr test). */
    int16_t r;
    uint8_t t, z;
    __asm__(
        "clr   %[z]"         "\n\t"
        "mul   %A[d], %A[f]" "\n\t" /* dl*fl: only its high byte reaches bit 8 */
        "mov   %[t], r1"     "\n\t"
        "mulsu %B[d], %B[f]" "\n\t" /* dh*fh (signed) << 16 */
        "movw  %A[r], r0"    "\n\t"
        "mul   %A[d], %B[f]" "\n\t" /* dl*fh << 8 */
        "add   %[t], r0"     "\n\t"
        "adc   %A[r], r1"    "\n\t"
        "adc   %B[r], %[z]"  "\n\t"
        "mulsu %B[d], %A[f]" "\n\t" /* dh*fl (signed) << 8: C = its sign */
        "sbc   %B[r], %[z]"  "\n\t" /* sign-extend into the top byte */
        "add   %[t], r0"     "\n\t"
        "adc   %A[r], r1"    "\n\t"
        "adc   %B[r], %[z]"  "\n\t"
        "lsl   %[t]"         "\n\t" /* + 2^15: carry out of bit 15 */
        "adc   %A[r], %[z]"  "\n\t"
        "adc   %B[r], %[z]"  "\n\t"
        "clr   r1"                  /* avr-gcc's zero register */
        : [r] "=&r"(r), [t] "=&r"(t), [z] "=&r"(z)
        : [d] "a"(d), [f] "a"(f)
        : "r0");
    return r;
#else
    return (int16_t)(((int32_t)d * (int32_t)f + INT32_C(0x8000)) >> 16);
#endif
}

/* Column entry at `p` (a node's field) interpolated towards the same field of the next node;
 * neighbouring entries differ by less than 2^15 (omnigen checks). */
KIN_INLINE int32_t servo_at(const uint8_t *p, uint16_t frac)
{
    const int32_t a = (int32_t)CORE_READ_U32(p);
    const int16_t d = (int16_t)((int32_t)CORE_READ_U32(p + sizeof(kin_node_t)) - a);
    return a + mul_round16(d, frac);
}

KIN_INLINE uint16_t ratio_at(const uint8_t *p, uint16_t frac)
{
    const uint16_t a = CORE_READ_U16(p);
    const int16_t d = (int16_t)(CORE_READ_U16(p + sizeof(kin_node_t)) - a);
    return (uint16_t)(a + (uint16_t)mul_round16(d, frac));
}

/* BASE + SIGN*x is the module's OCR in 1/256 tick, the rounding half folded into BASE and kept
 * within [0, 2^24) by omnigen, so bits 8..23 are the rounded OCR. The clamp is the last step:
 * whatever the input, the pulse (OCR + 1 ticks) stays within the configured limits. */
KIN_INLINE uint16_t servo_ocr(int32_t q8)
{
    const uint16_t ocr = (uint16_t)((uint32_t)q8 >> 8);
    if (ocr < KIN_OCR_MIN)
        return KIN_OCR_MIN;
    if (ocr > KIN_OCR_MAX)
        return KIN_OCR_MAX;
    return ocr;
}

#define KIN_SERVO(m, x) servo_ocr(KIN_BASE_Q8_##m + KIN_SIGN_##m * (x))

void kin_lookup(int32_t kappa_q32, kin_cmd_t *out)
{
    /* Byte offsets in a node: servo_q8[0] inner, [1] outer; ratio_q14[0] inner, [1] outer. The
     * left wheels are the inner ones when kappa > 0 (turning left). */
    uint32_t u = (uint32_t)kappa_q32;
    uint8_t swap = 0;
    if (kappa_q32 < 0) {
        u = 0u - u; /* also right for INT32_MIN */
        swap = 1;
    }
    if (u > KIN_KAPPA_MAX_Q32)
        u = KIN_KAPPA_MAX_Q32; /* saturate at radius_min */
#if KIN_POS_SHIFT >= 0
    const uint32_t pos = u >> KIN_POS_SHIFT;
#else
    const uint32_t pos = u << -(KIN_POS_SHIFT);
#endif
    const uint8_t *row = (const uint8_t *)&kin_nodes[(uint8_t)(pos >> 16)]; /* <= KIN_NODES - 2 */
    const uint16_t frac = (uint16_t)pos;
    const uint8_t *servo_left = row + offsetof(kin_node_t, servo_q8);
    const uint8_t *servo_right = servo_left + sizeof(int32_t);
    const uint8_t *ratio_left = row + offsetof(kin_node_t, ratio_q14);
    const uint8_t *ratio_right = ratio_left + sizeof(uint16_t);
    if (swap) {
        const uint8_t *t = servo_left;
        servo_left = servo_right;
        servo_right = t;
        t = ratio_left;
        ratio_left = ratio_right;
        ratio_right = t;
    }

    int32_t x = servo_at(servo_left, frac);
    out->servo_ocr[KIN_FL] = KIN_SERVO(FL, x);
    out->servo_ocr[KIN_RL] = KIN_SERVO(RL, x);
    x = servo_at(servo_right, frac);
    out->servo_ocr[KIN_FR] = KIN_SERVO(FR, x);
    out->servo_ocr[KIN_RR] = KIN_SERVO(RR, x);
    out->ratio_q14[KIN_LEFT] = ratio_at(ratio_left, frac);
    out->ratio_q14[KIN_RIGHT] = ratio_at(ratio_right, frac);
}
