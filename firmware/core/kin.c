/* Curvature -> servo OCRs and wheel speed ratios by linear interpolation in the generated
 * tables (tables.h/.c from `omnigen tables`). Integer only, no division, no 32x32 multiply;
 * omnigen/plan/tables.py holds the bit-exact Python model, and the tests compare it with the C below
 * on every input (host) and with the AVR assembly on a sweep under simavr. Format: docs/tables.md.
 *
 * The arithmetic, per column c of the node row i = u >> (16 + KIN_POS_SHIFT) (value a, step d):
 *     X = a + ((d * f + 2^15) >> 16)            f = (u >> KIN_POS_SHIFT) & 0xFFFF
 *     OCR_m = clamp((BASE_m + SIGN_m * X) >> 8)  for the two modules that read column c
 * BASE_m comes from RAM (kin_modules: the settings' trim), SIGN_m = KIN_MIRROR_m times the
 * reversal. On the AVR, with the robot file's reversals, the whole lookup is one block of
 * assembly with those signs built in (about 290 cycles against the ~500 of what avr-gcc 5.4
 * makes of the C: it widens the 8x8 products, keeps 24-bit values in 32 bits and saves a dozen
 * registers); the portable C below serves the host tests and a reversal changed at run time. */
#include "kin.h"

#include "progmem.h"
#include "tables.h"

#if !defined(KIN_TABLES_FORMAT) || KIN_TABLES_FORMAT != 2
#error Regenerate tables.h/tables.c with this omnigen (`omnigen tables`): kin.c reads table format 2
#endif

_Static_assert(KIN_NODES >= 2 && KIN_NODES <= 256, "the node index is one byte");
_Static_assert(KIN_NODE_BYTES == 18 && KIN_AT_RATIO_OUTER + 4 == KIN_NODE_BYTES, "row layout");
_Static_assert(sizeof(kin_cmd_t) == 12, "kin_cmd_t: servo_ocr at 0, 2, 4, 6; ratio_q14 at 8, 10");
/* The rounding relies on >> of a negative int32 being arithmetic: implementation-defined, and
 * so documented by gcc and avr-gcc. */
_Static_assert((-3 >> 1) == -2, "arithmetic right shift");

/* Crab, the same on every target: x = phi * KIN_CRAB_MUL >> KIN_CRAB_SHIFT in 1/256 tick (a
 * 16 x 16 product), each module's straight-ahead base plus its reversal sign times x, clamped. */
_Static_assert(KIN_CRAB_MAX_CDEG < 32768 && KIN_CRAB_MUL < 32768
                   && (int32_t)KIN_CRAB_MAX_CDEG * KIN_CRAB_MUL < INT32_C(0x40000000),
               "crab product fits 32 bits");

#define KIN_REVERSED_BITS (KIN_REVERSED_FL << KIN_FL | KIN_REVERSED_FR << KIN_FR | KIN_REVERSED_RL << KIN_RL \
                           | KIN_REVERSED_RR << KIN_RR)

kin_modules_t kin_modules = {
    .base_q8 = {(int32_t)KIN_BASE_Q8_FL, (int32_t)KIN_BASE_Q8_FR, (int32_t)KIN_BASE_Q8_RL, (int32_t)KIN_BASE_Q8_RR},
    .reversed = KIN_REVERSED_BITS,
    .flipped = 0,
};

static const int32_t straight_q8[KIN_MODULES] = {(int32_t)KIN_STRAIGHT_Q8_FL, (int32_t)KIN_STRAIGHT_Q8_FR,
                                                 (int32_t)KIN_STRAIGHT_Q8_RL, (int32_t)KIN_STRAIGHT_Q8_RR};
_Static_assert(KIN_BASE_Q8_FL == KIN_CENTER_Q8 + KIN_TRIM_Q8_FL + (KIN_REVERSED_FL ? -1 : 1) * KIN_STRAIGHT_Q8_FL
                   && KIN_BASE_Q8_RR == KIN_CENTER_Q8 + KIN_TRIM_Q8_RR + (KIN_REVERSED_RR ? -1 : 1) * KIN_STRAIGHT_Q8_RR,
               "the default BASE is kin_set_module's for the robot file's trim and reversal");

void kin_init(void)
{
    const int16_t trims[KIN_MODULES] = {KIN_TRIM_Q8_FL, KIN_TRIM_Q8_FR, KIN_TRIM_Q8_RL, KIN_TRIM_Q8_RR};
    for (uint8_t m = 0; m < KIN_MODULES; m++)
        kin_set_module(m, trims[m], (uint8_t)((KIN_REVERSED_BITS >> m) & 1));
}

void kin_set_module(uint8_t m, int16_t trim_q8, uint8_t reversed)
{
    const uint8_t bit = (uint8_t)(1u << m);
    const int32_t base = (int32_t)KIN_CENTER_Q8 + trim_q8 + (reversed ? -straight_q8[m] : straight_q8[m]);
    kin_modules.base_q8[m] = base;
    kin_modules.reversed = (uint8_t)(reversed ? kin_modules.reversed | bit : kin_modules.reversed & ~bit);
    kin_modules.flipped = (uint8_t)(kin_modules.reversed ^ KIN_REVERSED_BITS);
}

static uint16_t clamp_ocr(int32_t q8)
{
    const uint16_t ocr = (uint16_t)((uint32_t)q8 >> 8);
    return ocr < KIN_OCR_MIN ? KIN_OCR_MIN : ocr > KIN_OCR_MAX ? KIN_OCR_MAX : ocr;
}

void kin_crab(int32_t phi_cdeg, kin_cmd_t *out)
{
    if (phi_cdeg > KIN_CRAB_MAX_CDEG)
        phi_cdeg = KIN_CRAB_MAX_CDEG;
    else if (phi_cdeg < -KIN_CRAB_MAX_CDEG)
        phi_cdeg = -KIN_CRAB_MAX_CDEG;
    const int32_t x = ((int32_t)(int16_t)phi_cdeg * (int32_t)KIN_CRAB_MUL) >> KIN_CRAB_SHIFT;
    for (uint8_t m = 0; m < KIN_MODULES; m++)
        out->servo_ocr[m] = clamp_ocr(kin_modules.base_q8[m] + ((kin_modules.reversed >> m) & 1 ? -x : x));
    out->ratio_q14[KIN_LEFT] = out->ratio_q14[KIN_RIGHT] = (uint16_t)1u << 14;
}


#if defined(__AVR_HAVE_MUL__)

/* p = (d * f + 2^15) >> 16 for a signed 16-bit d (d1:d0) and unsigned f (f1:f0) into p1:p0: four
 * 8x8 multiplies. t collects byte 1 of the product (byte 0 never carries: only d0*f0 reaches
 * it), bit 7 of t is the rounding carry. z must be a register of r16..r31 and is left 0, d0 is
 * destroyed (it is z after its last product). mulsu takes r16..r23 only: d1, f0, f1 there. */
#define KIN_MUL_ROUND(d0, d1, f0, f1, t, p0, p1)                                                 \
    "mul  " d0 ", " f0 "\n\t"  /* d0*f0: only its high byte reaches byte 1 */                   \
    "mov  " t ", r1\n\t"                                                                         \
    "clr  " p1 "\n\t"                                                                            \
    "mul  " d0 ", " f1 "\n\t"  /* d0*f1 << 8 */                                                 \
    "add  " t ", r0\n\t"                                                                         \
    "mov  " p0 ", r1\n\t"                                                                        \
    "adc  " p0 ", " p1 "\n\t"  /* a high byte is <= 0xfe: no carry out */                       \
    "clr  " d0 "\n\t"          /* d0 is the zero from here on */                                \
    "mulsu " d1 ", " f0 "\n\t" /* d1*f0 (signed) << 8; C = its sign */                          \
    "sbc  " p1 ", " d0 "\n\t"  /* sign-extend into byte 3 */                                    \
    "add  " t ", r0\n\t"                                                                         \
    "adc  " p0 ", r1\n\t"                                                                        \
    "adc  " p1 ", " d0 "\n\t"                                                                    \
    "mulsu " d1 ", " f1 "\n\t" /* d1*f1 (signed) << 16 */                                       \
    "add  " p0 ", r0\n\t"                                                                        \
    "adc  " p1 ", r1\n\t"                                                                        \
    "lsl  " t "\n\t"           /* + 2^15: the carry out of bit 15 */                            \
    "adc  " p0 ", " d0 "\n\t"                                                                    \
    "adc  " p1 ", " d0 "\n\t"

/* Registers: f = r23:r22 (from the shifted |kappa|), Z walks the row, Y = out. A servo column
 * leaves X = a + p in r20:r19:r18; its two modules are staged in r26:r25:r24 from it. */
#define KIN_SERVO_COLUMN                                                                         \
    "lpm  r18, Z+\n\t"                                                                           \
    "lpm  r19, Z+\n\t"                                                                           \
    "lpm  r20, Z+\n\t"                                                                           \
    "lpm  r24, Z+\n\t"                                                                           \
    "lpm  r21, Z+\n\t"                                                                           \
    KIN_MUL_ROUND("r24", "r21", "r22", "r23", "r25", "r26", "r27")                               \
    "sbrc r27, 7\n\t"          /* r24 = 0, or 0xff when p < 0: the sign of p for byte 2 */      \
    "ldi  r24, 0xff\n\t"                                                                         \
    "add  r18, r26\n\t"                                                                          \
    "adc  r19, r27\n\t"                                                                          \
    "adc  r20, r24\n\t"

/* OCR of module m from X: BASE + X or BASE - X (24 bits; bits 8..23 are the OCR; BASE from
 * kin_modules), clamped where the table can reach beyond a limit, stored at out + at. */
#define KIN_MODULE(m, at)                                                                        \
    "lds  r24, %[base_" #m "]\n\t"                                                               \
    "lds  r25, %[base_" #m "]+1\n\t"                                                             \
    "lds  r26, %[base_" #m "]+2\n\t"                                                             \
    ".if %[sign_" #m "] > 0\n\t"                                                                 \
    "add  r24, r18\n\t"                                                                          \
    "adc  r25, r19\n\t"                                                                          \
    "adc  r26, r20\n\t"                                                                          \
    ".else\n\t"                                                                                  \
    "sub  r24, r18\n\t"                                                                          \
    "sbc  r25, r19\n\t"                                                                          \
    "sbc  r26, r20\n\t"                                                                          \
    ".endif\n\t"                                                                                 \
    ".if %[clo_" #m "]\n\t"                                                                      \
    "cpi  r25, lo8(%[ocr_min])\n\t"                                                              \
    "ldi  r24, hi8(%[ocr_min])\n\t"                                                              \
    "cpc  r26, r24\n\t"                                                                          \
    "brsh 1f\n\t"                                                                                \
    "ldi  r25, lo8(%[ocr_min])\n\t"                                                              \
    "ldi  r26, hi8(%[ocr_min])\n\t"                                                              \
    "1:\n\t"                                                                                     \
    ".endif\n\t"                                                                                 \
    ".if %[chi_" #m "]\n\t"                                                                      \
    "ldi  r24, lo8(%[ocr_max])\n\t"                                                              \
    "cp   r24, r25\n\t"                                                                          \
    "ldi  r24, hi8(%[ocr_max])\n\t"                                                              \
    "cpc  r24, r26\n\t"                                                                          \
    "brsh 1f\n\t"                                                                                \
    "ldi  r25, lo8(%[ocr_max])\n\t"                                                              \
    "ldi  r26, hi8(%[ocr_max])\n\t"                                                              \
    "1:\n\t"                                                                                     \
    ".endif\n\t"                                                                                 \
    "std  Y+" #at ", r25\n\t"                                                                    \
    "std  Y+" #at "+1, r26\n\t"

/* A speed ratio column: a + p, stored at out + at. */
#define KIN_RATIO_COLUMN(at)                                                                     \
    "lpm  r18, Z+\n\t"                                                                           \
    "lpm  r19, Z+\n\t"                                                                           \
    "lpm  r24, Z+\n\t"                                                                           \
    "lpm  r21, Z+\n\t"                                                                           \
    KIN_MUL_ROUND("r24", "r21", "r22", "r23", "r25", "r26", "r27")                               \
    "add  r18, r26\n\t"                                                                          \
    "adc  r19, r27\n\t"                                                                          \
    "std  Y+" #at ", r18\n\t"                                                                    \
    "std  Y+" #at "+1, r19\n\t"

void kin_lookup_fast(int32_t kappa_q32, kin_cmd_t *out)
{
    /* The arguments stay where the ABI put them (kappa in r25..r22, out in r21:r20); Y (the only
     * call-saved pair used, for the stores) is saved by the compiler. */
    register int32_t k __asm__("r22") = kappa_q32;
    register kin_cmd_t *o __asm__("r20") = out;
    __asm__ volatile(
        "movw r28, r20\n\t"
        /* u = |kappa| (right for INT32_MIN too: 2^31 as unsigned), T = kappa < 0 */
        "bst  r25, 7\n\t"
        "brtc 1f\n\t"
        "com  r25\n\t"
        "com  r24\n\t"
        "com  r23\n\t"
        "neg  r22\n\t"
        "sbci r23, 0xff\n\t"
        "sbci r24, 0xff\n\t"
        "sbci r25, 0xff\n\t"
        "1:\n\t"
        /* saturate at radius_min: u > KIN_KAPPA_MAX_Q32 -> KIN_KAPPA_MAX_Q32 */
        "cpi  r22, lo8(%[kmax1])\n\t"
        "ldi  r30, hi8(%[kmax1])\n\t"
        "cpc  r23, r30\n\t"
        "ldi  r30, hlo8(%[kmax1])\n\t"
        "cpc  r24, r30\n\t"
        "ldi  r30, hhi8(%[kmax1])\n\t"
        "cpc  r25, r30\n\t"
        "brlo 1f\n\t"
        "ldi  r22, lo8(%[kmax])\n\t"
        "ldi  r23, hi8(%[kmax])\n\t"
        "ldi  r24, hlo8(%[kmax])\n\t"
        "ldi  r25, hhi8(%[kmax])\n\t"
        "1:\n\t"
        /* pos = u >> KIN_POS_SHIFT (<< if negative): node index in r24, fraction f in r23:r22 */
        ".if %[shift] >= 8\n\t"
        "mov  r22, r23\n\t"
        "mov  r23, r24\n\t"
        "mov  r24, r25\n\t"
        "clr  r25\n\t"
        ".rept %[shift] - 8\n\t"
        "lsr  r24\n\t"
        "ror  r23\n\t"
        "ror  r22\n\t"
        ".endr\n\t"
        ".elseif %[shift] > 0\n\t"
        ".rept %[shift]\n\t"
        "lsr  r25\n\t"
        "ror  r24\n\t"
        "ror  r23\n\t"
        "ror  r22\n\t"
        ".endr\n\t"
        ".elseif %[shift] < 0\n\t"
        ".rept -(%[shift])\n\t"
        "lsl  r22\n\t"
        "rol  r23\n\t"
        "rol  r24\n\t"
        ".endr\n\t"
        ".endif\n\t"
        /* Z = the node's row (index <= KIN_NODES - 2 < 256 by construction) */
        "ldi  r30, %[row]\n\t"
        "mul  r24, r30\n\t"
        "movw r30, r0\n\t"
        "subi r30, lo8(-(%[nodes]))\n\t"
        "sbci r31, hi8(-(%[nodes]))\n\t"
        /* kappa >= 0: the left wheels (FL, RL) are the inner ones; kappa < 0 the right ones */
        "brtc 4f\n\t"
        "rjmp 2f\n\t" /* out of a branch's reach */
        "4:\n\t"
        KIN_SERVO_COLUMN
        KIN_MODULE(FL, 0)
        KIN_MODULE(RL, 4)
        KIN_SERVO_COLUMN
        KIN_MODULE(FR, 2)
        KIN_MODULE(RR, 6)
        KIN_RATIO_COLUMN(8)
        KIN_RATIO_COLUMN(10)
        "rjmp 3f\n\t"
        "2:\n\t"
        KIN_SERVO_COLUMN
        KIN_MODULE(FR, 2)
        KIN_MODULE(RR, 6)
        KIN_SERVO_COLUMN
        KIN_MODULE(FL, 0)
        KIN_MODULE(RL, 4)
        KIN_RATIO_COLUMN(10)
        KIN_RATIO_COLUMN(8)
        "3:\n\t"
        "clr  r1"
        : "+r"(k), "+r"(o)
        : [kmax] "i"(KIN_KAPPA_MAX_Q32), [kmax1] "i"(KIN_KAPPA_MAX_Q32 + 1), [shift] "i"(KIN_POS_SHIFT),
          [row] "i"(KIN_NODE_BYTES), [nodes] "i"(kin_nodes), [ocr_min] "i"(KIN_OCR_MIN),
          [ocr_max] "i"(KIN_OCR_MAX),
          [base_FL] "i"(&kin_modules.base_q8[KIN_FL]), [sign_FL] "i"(KIN_SIGN_FL),
          [clo_FL] "i"(KIN_CLAMP_LO_FL), [chi_FL] "i"(KIN_CLAMP_HI_FL),
          [base_FR] "i"(&kin_modules.base_q8[KIN_FR]), [sign_FR] "i"(KIN_SIGN_FR),
          [clo_FR] "i"(KIN_CLAMP_LO_FR), [chi_FR] "i"(KIN_CLAMP_HI_FR),
          [base_RL] "i"(&kin_modules.base_q8[KIN_RL]), [sign_RL] "i"(KIN_SIGN_RL),
          [clo_RL] "i"(KIN_CLAMP_LO_RL), [chi_RL] "i"(KIN_CLAMP_HI_RL),
          [base_RR] "i"(&kin_modules.base_q8[KIN_RR]), [sign_RR] "i"(KIN_SIGN_RR),
          [clo_RR] "i"(KIN_CLAMP_LO_RR), [chi_RR] "i"(KIN_CLAMP_HI_RR)
        : "r0", "r18", "r19", "r26", "r27", "r28", "r29", "r30", "r31", "memory");
}

#else /* the host: the portable C is the lookup (the tests run it on every input against omnigen.twin.kin) */

void kin_lookup_fast(int32_t kappa_q32, kin_cmd_t *out)
{
    kin_lookup_portable(kappa_q32, out);
}

#endif

#define KIN_INLINE __attribute__((always_inline)) static inline

/* (d * f + 2^15) >> 16: a signed 16 x unsigned 16 product, rounded to its high half. */
KIN_INLINE int32_t mul_round16(int32_t d, uint16_t f)
{
    return (d * (int32_t)f + INT32_C(0x8000)) >> 16;
}

KIN_INLINE int32_t rd_s16(const uint8_t *p)
{
    return (int16_t)(uint16_t)(CORE_READ_U8(p) | (uint16_t)(CORE_READ_U8(p + 1) << 8));
}

/* A servo column at p: int24 value, int16 step. */
KIN_INLINE int32_t servo_at(const uint8_t *p, uint16_t f)
{
    uint32_t a = (uint32_t)CORE_READ_U8(p) | (uint32_t)CORE_READ_U8(p + 1) << 8
                 | (uint32_t)CORE_READ_U8(p + 2) << 16;
    if (a & 0x800000u)
        a |= 0xFF000000u; /* sign-extend the int24 */
    return (int32_t)a + mul_round16(rd_s16(p + 3), f);
}

/* A ratio column at p: uint16 value, int16 step. */
KIN_INLINE uint16_t ratio_at(const uint8_t *p, uint16_t f)
{
    const int32_t a = (int32_t)(CORE_READ_U8(p) | (uint16_t)(CORE_READ_U8(p + 1) << 8));
    return (uint16_t)(a + mul_round16(rd_s16(p + 2), f));
}

/* BASE + SIGN*x lies within [0, 2^24) for every accepted trim and either mounting (omnigen
 * checks), so bits 8..23 are the rounded OCR. The clamp is the last step: whatever the input, the
 * pulse (OCR + 1 ticks) stays within the limits (a comparison the table cannot need for any trim
 * is constant-folded away, as the assembly leaves it out). */
KIN_INLINE uint16_t servo_ocr(int32_t q8, int clamp_lo, int clamp_hi)
{
    const uint16_t ocr = (uint16_t)((uint32_t)q8 >> 8);
    if (clamp_lo && ocr < KIN_OCR_MIN)
        return KIN_OCR_MIN;
    if (clamp_hi && ocr > KIN_OCR_MAX)
        return KIN_OCR_MAX;
    return ocr;
}

#define KIN_SERVO(m, x)                                                                                 \
    servo_ocr(kin_modules.base_q8[KIN_##m] + ((kin_modules.reversed >> KIN_##m) & 1 ? -KIN_MIRROR_##m : KIN_MIRROR_##m) * (x), \
              KIN_CLAMP_LO_##m, KIN_CLAMP_HI_##m)

void kin_lookup_portable(int32_t kappa_q32, kin_cmd_t *out)
{
    uint32_t u = (uint32_t)kappa_q32;
    const uint8_t neg = kappa_q32 < 0;
    if (neg)
        u = 0u - u; /* also right for INT32_MIN */
    if (u > KIN_KAPPA_MAX_Q32)
        u = KIN_KAPPA_MAX_Q32; /* saturate at radius_min */
#if KIN_POS_SHIFT >= 0
    const uint32_t pos = u >> KIN_POS_SHIFT;
#else
    const uint32_t pos = u << -(KIN_POS_SHIFT);
#endif
    const uint8_t *row = kin_nodes[(uint8_t)(pos >> 16)]; /* <= KIN_NODES - 2 */
    const uint16_t f = (uint16_t)pos;
    const int32_t inner = servo_at(row + KIN_AT_SERVO_INNER, f);
    const int32_t outer = servo_at(row + KIN_AT_SERVO_OUTER, f);
    const uint16_t r_inner = ratio_at(row + KIN_AT_RATIO_INNER, f);
    const uint16_t r_outer = ratio_at(row + KIN_AT_RATIO_OUTER, f);
    /* The left wheels (FL, RL) are the inner ones when kappa >= 0 (turning left). */
    const int32_t left = neg ? outer : inner;
    const int32_t right = neg ? inner : outer;
    out->servo_ocr[KIN_FL] = KIN_SERVO(FL, left);
    out->servo_ocr[KIN_FR] = KIN_SERVO(FR, right);
    out->servo_ocr[KIN_RL] = KIN_SERVO(RL, left);
    out->servo_ocr[KIN_RR] = KIN_SERVO(RR, right);
    out->ratio_q14[KIN_LEFT] = neg ? r_outer : r_inner;
    out->ratio_q14[KIN_RIGHT] = neg ? r_inner : r_outer;
}
