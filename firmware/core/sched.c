/* Schedule stepping (core/sched.h): integer only, no division, no floating point.
 *
 * Per tick the firmware advances one cursor (sched_advance: a 32-bit compare and add while it
 * stays in its segment) and asks it for the curvature at the lead position ahead of it
 * (sched_kappa_lead_q32: kappa0 + floor(slope * u / 2^16), eight 8x8 multiplies in assembly on
 * the AVR). Segments are read ahead between ticks (sched_prefetch) and decoded into a small
 * cache, so entering a segment, or looking at the one the lead position is in, is a copy or a
 * look-up; a cursor the cache cannot serve reads the records itself, as it always could. */
#include "sched.h"

#include <stddef.h>

/* The segment cache: segments lo .. hi-1 of the image behind `read` (segment i in slot
 * i mod SCHED_CACHE_SEGMENTS), hi_start being where segment hi starts. sched_prefetch reads on up to SCHED_CACHE_AHEAD beyond
 * `front`, the furthest segment a cursor or lead position has reached. Cursors of another reader
 * pass it by. sched_rewind (a run's start) claims it; sched_open of its reader drops it (the
 * bytes behind a reader may have changed, e.g. an EEPROM slot written anew), so it only ever
 * holds what the reader returns. */
static struct {
    sched_read_fn read; /* NULL: none */
    uint16_t count;
    uint16_t lo, hi, front;
    uint32_t hi_start;
    struct sched_seg seg[SCHED_CACHE_SEGMENTS];
} cache;

_Static_assert((SCHED_CACHE_SEGMENTS & (SCHED_CACHE_SEGMENTS - 1u)) == 0u, "a power of two");
_Static_assert(SCHED_CACHE_AHEAD + 3u <= SCHED_CACHE_SEGMENTS,
               "room for the cursor's segment and two more between it and the lead position");

#define CACHED(i) (&cache.seg[(uint8_t)(i) & (SCHED_CACHE_SEGMENTS - 1u)])

static uint16_t rd16(sched_read_fn read, uint16_t at)
{
    return (uint16_t)(read(at) | (uint16_t)((uint16_t)read((uint16_t)(at + 1u)) << 8));
}

static uint32_t rd32(sched_read_fn read, uint16_t at)
{
    return (uint32_t)rd16(read, at) | ((uint32_t)rd16(read, (uint16_t)(at + 2u)) << 16);
}

/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF (Python: binascii.crc_hqx(data, 0xFFFF)). */
static uint16_t crc16_update(uint16_t crc, uint8_t byte)
{
    crc ^= (uint16_t)((uint16_t)byte << 8);
    for (uint8_t bit = 0; bit < 8u; bit++) {
        crc = (crc & 0x8000u) ? (uint16_t)((uint16_t)(crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
    return crc;
}

static uint16_t get16(const uint8_t *b)
{
    return (uint16_t)(b[0] | (uint16_t)((uint16_t)b[1] << 8));
}

static uint32_t get32(const uint8_t *b)
{
    return (uint32_t)get16(b) | ((uint32_t)get16(b + 2) << 16);
}

/* A record's fields, for a segment starting at start_q16. */
static void decode(struct sched_seg *g, const uint8_t *b, uint32_t start_q16)
{
    const uint16_t length_u = get16(b);
    const uint16_t speed = get16(b + 10);
    g->coarse = (uint8_t)(speed >> 15);
    g->end_q16 = start_q16 + (g->coarse ? (uint32_t)length_u << SCHED_COARSE_SHIFT
                                        : (uint32_t)length_u << SCHED_FINE_SHIFT);
    g->kappa0_q32 = (int32_t)get32(b + 2);
    g->slope = (int32_t)get32(b + 6);
    g->step_q16 = (uint32_t)(speed & ~SCHED_COARSE_FLAG & 0xFFFFu) << 4;
}

/* Segment i, starting at start_q16, read through the reader and decoded. */
static void read_segment(sched_read_fn read, uint16_t i, uint32_t start_q16, struct sched_seg *g)
    __attribute__((noinline));

static void read_segment(sched_read_fn read, uint16_t i, uint32_t start_q16, struct sched_seg *g)
{
    uint8_t b[SCHED_SEGMENT_BYTES];
    const uint16_t at = (uint16_t)(SCHED_HEADER_BYTES + i * SCHED_SEGMENT_BYTES);
    for (uint8_t k = 0; k < SCHED_SEGMENT_BYTES; k++)
        b[k] = read((uint16_t)(at + k));
    decode(g, b, start_q16);
}

uint8_t sched_prefetch(void)
{
    if (!cache.read)
        return 0;
    const uint16_t hi = cache.hi;
    if (hi >= cache.count || hi > (uint16_t)(cache.front + SCHED_CACHE_AHEAD))
        return 0; /* read as far ahead as it goes */
    /* segment hi into its slot, whose old segment leaves */
    if ((uint16_t)(hi - cache.lo) >= SCHED_CACHE_SEGMENTS)
        cache.lo++;
    struct sched_seg *g = CACHED(hi);
    read_segment(cache.read, hi, cache.hi_start, g);
    cache.hi_start = g->end_q16;
    cache.hi = (uint16_t)(hi + 1u);
    return 1;
}

/* Keeping the cache with a cursor that read segment i itself (it was not in the cache): the
 * read-ahead follows it, starting over after it if the cursor got ahead of what was read. */
static void keep_up(const sched_t *s)
{
    if (cache.read != s->read)
        return;
    if (s->index > cache.front)
        cache.front = s->index;
    if (s->index >= cache.hi) {
        cache.lo = cache.hi = (uint16_t)(s->index + 1u);
        cache.hi_start = s->seg.end_q16;
    }
}

static void rewind_cursor(sched_t *s)
{
    s->index = 0;
    s->pos_q16 = 0;
    s->seg_start_q16 = 0;
    s->lead_q16 = 0;
    read_segment(s->read, 0, 0, &s->seg);
}

sched_status_t sched_open(sched_t *s, sched_read_fn read, uint16_t size_bytes)
{
    if (cache.read == read)
        cache.read = NULL; /* whatever is behind this reader may have changed */
    if (size_bytes < SCHED_HEADER_BYTES + SCHED_CRC_BYTES) {
        return SCHED_ERR_SIZE;
    }
    if (read(0) != (uint8_t)SCHED_MAGIC0 || read(1) != (uint8_t)SCHED_MAGIC1
        || read(2) != SCHED_FORMAT_VERSION || read(3) != SCHED_SEGMENT_BYTES) {
        return SCHED_ERR_VERSION;
    }
    const uint16_t count = rd16(read, 4);
    if (count == 0u || rd16(read, 6) != size_bytes
        || SCHED_HEADER_BYTES + (uint32_t)count * SCHED_SEGMENT_BYTES + SCHED_CRC_BYTES != size_bytes) {
        return SCHED_ERR_SIZE;
    }
    const uint16_t body = (uint16_t)(size_bytes - SCHED_CRC_BYTES);
    uint16_t crc = 0xFFFFu;
    for (uint16_t i = 0; i < body; i++) {
        crc = crc16_update(crc, read(i));
    }
    if (crc != rd16(read, body)) {
        return SCHED_ERR_CRC;
    }
    s->read = read;
    s->count = count;
    s->length_q16 = rd32(read, 8);
    rewind_cursor(s); /* leaves the cache to whoever has it: a run goes on undisturbed */
    return SCHED_OK;
}

void sched_rewind(sched_t *s)
{
    rewind_cursor(s);
    /* A run starts here: the cache is for its image from now on, from segment 1. */
    cache.read = s->read;
    cache.count = s->count;
    cache.lo = cache.hi = 1;
    cache.front = 0;
    cache.hi_start = s->seg.end_q16;
}

/* Crossing into the next segment(s), or past the end, reading each record: the Python twin's
 * loop. For what the cache cannot serve. */
static uint8_t advance_read(sched_t *s, uint32_t ds_q16) __attribute__((noinline));

static uint8_t advance_read(sched_t *s, uint32_t ds_q16)
{
    if (s->index >= s->count) {
        return 0;
    }
    /* Compare against the room left rather than adding first: no wrap near 65.5 m. */
    while (ds_q16 >= s->seg.end_q16 - s->pos_q16) {
        ds_q16 -= s->seg.end_q16 - s->pos_q16;
        s->pos_q16 = s->seg.end_q16;
        if ((uint16_t)(s->index + 1u) >= s->count) {
            s->index = s->count;
            s->seg.step_q16 = 0;
            return 0;
        }
        s->index++;
        s->seg_start_q16 = s->seg.end_q16;
        read_segment(s->read, s->index, s->seg_start_q16, &s->seg);
        keep_up(s);
    }
    s->pos_q16 += ds_q16;
    return 1;
}

/* kappa0 + floor(slope * u / 2^16), u = d >> 8 (fine) or >> 12 (coarse) with d the distance into
 * segment g: < 2^16 units by construction (length_u is a u16). The product is exact in 48 bits
 * (the Python twin writes it as slope_hi*u + ((slope_lo*u) >> 16), the same number). */
#if defined(__AVR_HAVE_MUL__)
/* The assembly of it, as a function with its own convention (called from the assembly below
 * and from kappa_in): Z = g, d in r21:r18; the curvature in r25:r22; r0, r18..r21, r26, r27
 * clobbered, r1 left 0. About 60 cycles. */
#define SCHED_STR2(x) #x
#define SCHED_STR(x) SCHED_STR2(x)
#define SCHED_SEG_COARSE 8
#define SCHED_SEG_K0 9
#define SCHED_SEG_SLOPE 13
_Static_assert(offsetof(struct sched_seg, coarse) == SCHED_SEG_COARSE
                   && offsetof(struct sched_seg, kappa0_q32) == SCHED_SEG_K0
                   && offsetof(struct sched_seg, slope) == SCHED_SEG_SLOPE, "sched_kappa_kernel's offsets");
#define SEG_(field, k) "Z+" SCHED_STR(field) "+" #k
__asm__(".section .text.sched_kappa_kernel,\"ax\",@progbits\n"
        "sched_kappa_kernel:\n\t"
        /* u in r20:r19: bits 8..23 of d, or for a coarse segment bits 12..27 */
        "ldd  r18, " SEG_(SCHED_SEG_COARSE, 0) "\n\t"
        "tst  r18\n\t"
        "breq 1f\n\t"
        "swap r19\n\t"
        "andi r19, 0x0f\n\t"  /* d1 >> 4 */
        "swap r20\n\t"
        "mov  r18, r20\n\t"
        "andi r18, 0xf0\n\t"  /* d2 << 4 (low nibble of d2, to the top) */
        "or   r19, r18\n\t"
        "andi r20, 0x0f\n\t"  /* d2 >> 4 */
        "swap r21\n\t"
        "andi r21, 0xf0\n\t"  /* d3 << 4 */
        "or   r20, r21\n\t"
        "1:\n\t"
        /* slope (s3..s0, s3 signed) * u (u1 = r20, u0 = r19): bytes 2..5 of the 48-bit product in
         * r25:r22, byte 1 in r26 for its carries, r27 = 0 */
        "ldd  r18, " SEG_(SCHED_SEG_SLOPE, 1) "\n\t"
        "ldd  r21, " SEG_(SCHED_SEG_SLOPE, 3) "\n\t"
        "mul  r18, r20\n\t"     /* s1*u1: bytes 2-3 */
        "movw r22, r0\n\t"
        "mulsu r21, r20\n\t"    /* s3*u1 (signed): bytes 4-5 */
        "movw r24, r0\n\t"
        "clr  r27\n\t"
        "mul  r18, r19\n\t"     /* s1*u0: bytes 1-2 */
        "mov  r26, r0\n\t"
        "add  r22, r1\n\t"
        "adc  r23, r27\n\t"
        "adc  r24, r27\n\t"
        "adc  r25, r27\n\t"
        "ldd  r18, " SEG_(SCHED_SEG_SLOPE, 0) "\n\t"
        "mul  r18, r19\n\t"     /* s0*u0: only its high byte reaches byte 1 */
        "add  r26, r1\n\t"
        "adc  r22, r27\n\t"
        "adc  r23, r27\n\t"
        "adc  r24, r27\n\t"
        "adc  r25, r27\n\t"
        "mul  r18, r20\n\t"     /* s0*u1: bytes 1-2 */
        "add  r26, r0\n\t"
        "adc  r22, r1\n\t"
        "adc  r23, r27\n\t"
        "adc  r24, r27\n\t"
        "adc  r25, r27\n\t"
        "ldd  r18, " SEG_(SCHED_SEG_SLOPE, 2) "\n\t"
        "mul  r18, r19\n\t"     /* s2*u0: bytes 2-3 */
        "add  r22, r0\n\t"
        "adc  r23, r1\n\t"
        "adc  r24, r27\n\t"
        "adc  r25, r27\n\t"
        "mul  r18, r20\n\t"     /* s2*u1: bytes 3-4 */
        "add  r23, r0\n\t"
        "adc  r24, r1\n\t"
        "adc  r25, r27\n\t"
        "mulsu r21, r19\n\t"    /* s3*u0 (signed): bytes 3-4; C = its sign */
        "sbc  r25, r27\n\t"     /* sign-extend into byte 5 */
        "add  r23, r0\n\t"
        "adc  r24, r1\n\t"
        "adc  r25, r27\n\t"
        /* + kappa0 (ldd leaves the carry alone) */
        "ldd  r0, " SEG_(SCHED_SEG_K0, 0) "\n\t"
        "add  r22, r0\n\t"
        "ldd  r0, " SEG_(SCHED_SEG_K0, 1) "\n\t"
        "adc  r23, r0\n\t"
        "ldd  r0, " SEG_(SCHED_SEG_K0, 2) "\n\t"
        "adc  r24, r0\n\t"
        "ldd  r0, " SEG_(SCHED_SEG_K0, 3) "\n\t"
        "adc  r25, r0\n\t"
        "clr  r1\n\t"
        "ret\n\t"
        ".text");

#define SCHED_KAPPA_KERNEL "call sched_kappa_kernel\n\t"

#define SCHED_SEG_OFFSETS                                                                        \
    [coarse] "i"(offsetof(struct sched_seg, coarse)), [slope] "i"(offsetof(struct sched_seg, slope)), \
        [k0] "i"(offsetof(struct sched_seg, kappa0_q32))
#endif

#if defined(__AVR_HAVE_MUL__)
/* Scanning the cache for segment i in r25:r24 (which the loop increments first): branch to
 * `miss` unless lo <= i < hi, else Z = its slot. Needs the operands [lo], [hi], [segs]. */
#define SCHED_CACHE_SLOT(miss)                                                                   \
    "adiw r24, 1\n\t"                                                                            \
    "lds  r0, %[lo]\n\t"                                                                         \
    "cp   r24, r0\n\t"                                                                           \
    "lds  r0, %[lo]+1\n\t"                                                                       \
    "cpc  r25, r0\n\t"                                                                           \
    "brlo " miss "\n\t"                                                                          \
    "lds  r0, %[hi]\n\t"                                                                         \
    "cp   r24, r0\n\t"                                                                           \
    "lds  r0, %[hi]+1\n\t"                                                                       \
    "cpc  r25, r0\n\t"                                                                           \
    "brsh " miss "\n\t"                                                                          \
    "mov  r30, r24\n\t"                                                                          \
    "andi r30, %[mask]\n\t"                                                                      \
    "ldi  r31, %[size]\n\t"                                                                      \
    "mul  r30, r31\n\t"                                                                          \
    "movw r30, r0\n\t"                                                                           \
    "clr  r1\n\t"                                                                                \
    "subi r30, lo8(-(%[segs]))\n\t"                                                                \
    "sbci r31, hi8(-(%[segs]))\n\t"

/* front = max(front, i in r25:r24); r18, r19 clobbered. */
#define SCHED_CACHE_FRONT                                                                        \
    "lds  r18, %[front]\n\t"                                                                     \
    "lds  r19, %[front]+1\n\t"                                                                   \
    "cp   r18, r24\n\t"                                                                          \
    "cpc  r19, r25\n\t"                                                                          \
    "brsh 6f\n\t"                                                                                \
    "sts  %[front], r24\n\t"                                                                     \
    "sts  %[front]+1, r25\n\t"                                                                   \
    "6:\n\t"

#define SCHED_CACHE_OPERANDS                                                                     \
    [lo] "i"(&cache.lo), [hi] "i"(&cache.hi), [front] "i"(&cache.front), [segs] "i"(cache.seg),  \
        [mask] "i"(SCHED_CACHE_SEGMENTS - 1u), [size] "i"(sizeof(struct sched_seg))

_Static_assert(SCHED_CACHE_SEGMENTS * sizeof(struct sched_seg) < 256, "slot offsets fit a byte product");
#endif

/* Crossing into the next segment(s) through the cache: the segment pos + ds falls in found by
 * the ends of those on the way and copied; else (a segment not in the cache, the end of the
 * schedule) advance_read. Out of line, so the common path needs few registers. */
static uint8_t advance_across(sched_t *s, uint32_t ds_q16) __attribute__((noinline));

static uint8_t advance_across(sched_t *s, uint32_t ds_q16)
{
    if (cache.read != s->read || s->index >= s->count)
        return advance_read(s, ds_q16);
#if defined(__AVR_HAVE_MUL__)
    {
        /* The segments on the way from the cache: target = pos + ds in r23:r20, X = where the
         * candidate starts (the end before it), Z = the candidate; the one the target is in
         * copied (~150 cycles for one entered, ~35 per one passed over). Anything else (a
         * segment not in the cache, the end of the schedule) the C below does. */
        register uint32_t t __asm__("r20") = ds_q16;
        uint8_t hit;
        __asm__ volatile(
            "movw r28, %[s]\n\t"
            "ldd  r0, Y+%[pos]\n\t"
            "add  r20, r0\n\t"
            "ldd  r0, Y+%[pos]+1\n\t"
            "adc  r21, r0\n\t"
            "ldd  r0, Y+%[pos]+2\n\t"
            "adc  r22, r0\n\t"
            "ldd  r0, Y+%[pos]+3\n\t"
            "adc  r23, r0\n\t"
            "ldi  %[hit], 0\n\t"
            "brcs 8f\n\t"                    /* beyond 65.5 m: the C */
            "ldd  r24, Y+%[idx]\n\t"
            "ldd  r25, Y+%[idx]+1\n\t"
            "movw r26, r28\n\t"
            "adiw r26, %[end]\n\t"
            "1:\n\t"
            "movw r18, r24\n\t"              /* no segment after it: past the end, the C */
            "subi r18, 0xff\n\t"
            "sbci r19, 0xff\n\t"
            "ldd  r0, Y+%[count]\n\t"
            "cp   r18, r0\n\t"
            "ldd  r0, Y+%[count]+1\n\t"
            "cpc  r19, r0\n\t"
            "brsh 8f\n\t"
            SCHED_CACHE_SLOT("8f")
            "ld   r0, Z\n\t"                 /* target < its end: the step ends in it */
            "cp   r20, r0\n\t"
            "ldd  r0, Z+1\n\t"
            "cpc  r21, r0\n\t"
            "ldd  r0, Z+2\n\t"
            "cpc  r22, r0\n\t"
            "ldd  r0, Z+3\n\t"
            "cpc  r23, r0\n\t"
            "brlo 2f\n\t"
            "movw r26, r30\n\t"              /* passed over: the next starts at its end */
            "rjmp 1b\n\t"
            "8:\n\t"
            "rjmp 9f\n\t"                    /* (out of a branch's reach) */
            "2:\n\t"
            ".irp k, 0, 1, 2, 3\n\t"          /* seg_start first: X may be the cursor's own end */
            "ld   r0, X+\n\t"
            "std  Y+%[start]+\\k, r0\n\t"
            ".endr\n\t"
            ".irp k, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16\n\t"
            "ldd  r0, Z+\\k\n\t"
            "std  Y+%[end]+\\k, r0\n\t"
            ".endr\n\t"
            "std  Y+%[idx], r24\n\t"
            "std  Y+%[idx]+1, r25\n\t"
            "std  Y+%[pos], r20\n\t"
            "std  Y+%[pos]+1, r21\n\t"
            "std  Y+%[pos]+2, r22\n\t"
            "std  Y+%[pos]+3, r23\n\t"
            SCHED_CACHE_FRONT
            "ldi  %[hit], 1\n\t"
            "9:\n\t"
            : "+r"(t), [hit] "=&d"(hit)
            : [s] "r"(s), [pos] "i"(offsetof(sched_t, pos_q16)), [idx] "i"(offsetof(sched_t, index)),
              [count] "i"(offsetof(sched_t, count)), [start] "i"(offsetof(sched_t, seg_start_q16)),
              [end] "i"(offsetof(sched_t, seg.end_q16)), SCHED_CACHE_OPERANDS
            : "r0", "r18", "r19", "r24", "r25", "r26", "r27", "r28", "r29", "r30", "r31", "memory");
        if (hit)
            return 1;
    }
#else
    {
        /* the same, in C (the reference the host tests run) */
        const uint32_t target = s->pos_q16 + ds_q16;
        const uint32_t *start = &s->seg.end_q16;
        uint16_t i = s->index;
        while (target >= ds_q16 && (uint16_t)(i + 1u) < s->count) {
            i++;
            if ((uint16_t)(i - cache.lo) >= (uint16_t)(cache.hi - cache.lo))
                break;
            const struct sched_seg *g = CACHED(i);
            if (target < g->end_q16) {
                s->seg_start_q16 = *start; /* before the copy: start may be the cursor's own end */
                s->seg = *g;
                s->index = i;
                s->pos_q16 = target;
                if (i > cache.front)
                    cache.front = i;
                return 1;
            }
            start = &g->end_q16; /* passed over: the next starts at its end */
        }
    }
#endif
    return advance_read(s, ds_q16);
}

uint8_t sched_advance(sched_t *s, uint32_t ds_q16)
{
    /* Past the end pos == seg.end (room 0), so that case takes the other path too. */
    if (ds_q16 < s->seg.end_q16 - s->pos_q16) {
        s->pos_q16 += ds_q16;
        return 1;
    }
    return advance_across(s, ds_q16);
}

static int32_t kappa_in(const struct sched_seg *g, uint32_t d)
{
#if defined(__AVR_HAVE_MUL__)
    register int32_t kappa __asm__("r22");
    register uint32_t dd __asm__("r18") = d;
    __asm__(SCHED_KAPPA_KERNEL
            : "=r"(kappa), "+r"(dd)
            : "z"(g), SCHED_SEG_OFFSETS
            : "r0", "r26", "r27", "memory");
    return kappa;
#else
    const uint16_t mid = (uint16_t)(d >> SCHED_FINE_SHIFT);
    const uint16_t u = g->coarse ? (uint16_t)((uint16_t)(mid >> 4) | (uint16_t)((uint16_t)(d >> 24) << 12)) : mid;
    const int32_t hi = (int32_t)(g->slope >> 16) * (int32_t)u;
    const int32_t lo = (int32_t)(((uint32_t)g->slope & 0xFFFFu) * u >> 16);
    return g->kappa0_q32 + hi + lo;
#endif
}

int32_t sched_kappa_q32(const sched_t *s)
{
    return kappa_in(&s->seg, s->pos_q16 - s->seg_start_q16);
}

/* The lead position beyond the cursor's segment: its segment looked up in the cache by the ends
 * of those on the way, without moving the cursor; or else a copy of the cursor advanced there
 * (what the Python twin does). */
static int32_t kappa_probe(const sched_t *s, uint32_t at_q16) __attribute__((noinline));

static int32_t kappa_probe(const sched_t *s, uint32_t at_q16)
{
    sched_t probe = *s;
    (void)advance_read(&probe, at_q16 - probe.pos_q16);
    return sched_kappa_q32(&probe);
}

static int32_t kappa_ahead(const sched_t *s, uint32_t at_q16) __attribute__((noinline));

static int32_t kappa_ahead(const sched_t *s, uint32_t at_q16)
{
    if (cache.read == s->read && (uint16_t)(s->index + 1u) < s->count) {
#if defined(__AVR_HAVE_MUL__)
        int32_t kappa;
        const uint32_t at = at_q16;
        /* The lead position's segment from the cache: X = where the candidate starts, Z = the
         * candidate; then the curvature there (~70 cycles plus ~35 per segment passed). */
        register uint32_t a __asm__("r18") = at;
        register int32_t kappa_r __asm__("r22");
        uint8_t hit;
        __asm__ volatile(
            "movw r28, %[s]\n\t"
            "ldd  r24, Y+%[idx]\n\t"
            "ldd  r25, Y+%[idx]+1\n\t"
            "movw r26, r28\n\t"
            "adiw r26, %[end]\n\t"
            "ldi  %[hit], 0\n\t"
            "1:\n\t"
            SCHED_CACHE_SLOT("8f")
            "ld   r0, Z\n\t"                 /* at < its end */
            "cp   r18, r0\n\t"
            "ldd  r0, Z+1\n\t"
            "cpc  r19, r0\n\t"
            "ldd  r0, Z+2\n\t"
            "cpc  r20, r0\n\t"
            "ldd  r0, Z+3\n\t"
            "cpc  r21, r0\n\t"
            "brlo 2f\n\t"
            "movw r22, r24\n\t"              /* or the last segment: at its end */
            "subi r22, 0xff\n\t"
            "sbci r23, 0xff\n\t"
            "ldd  r0, Y+%[count]\n\t"
            "cp   r22, r0\n\t"
            "ldd  r0, Y+%[count]+1\n\t"
            "cpc  r23, r0\n\t"
            "brsh 2f\n\t"
            "movw r26, r30\n\t"
            "rjmp 1b\n\t"
            "2:\n\t"
            "movw r22, r18\n\t"              /* keep at (r18, r19 go to the front update) */
            SCHED_CACHE_FRONT
            "movw r18, r22\n\t"
            "ld   r0, X+\n\t"               /* d = at - start */
            "sub  r18, r0\n\t"
            "ld   r0, X+\n\t"
            "sbc  r19, r0\n\t"
            "ld   r0, X+\n\t"
            "sbc  r20, r0\n\t"
            "ld   r0, X+\n\t"
            "sbc  r21, r0\n\t"
            SCHED_KAPPA_KERNEL
            "ldi  %[hit], 1\n\t"
            "8:\n\t"
            : "+r"(a), "=&r"(kappa_r), [hit] "=&d"(hit)
            : [s] "r"(s), [idx] "i"(offsetof(sched_t, index)), [count] "i"(offsetof(sched_t, count)),
              [end] "i"(offsetof(sched_t, seg.end_q16)), SCHED_CACHE_OPERANDS, SCHED_SEG_OFFSETS
            : "r0", "r26", "r27", "r28", "r29", "r30", "r31", "memory");
        kappa = kappa_r;
        if (hit)
            return kappa;
#else
        /* the same, in C */
        uint32_t start = s->seg.end_q16;
        uint16_t i = s->index;
        for (;;) {
            i++;
            if ((uint16_t)(i - cache.lo) >= (uint16_t)(cache.hi - cache.lo))
                break;
            const struct sched_seg *g = CACHED(i);
            if (at_q16 < g->end_q16 || (uint16_t)(i + 1u) >= s->count) { /* (the end: at its end) */
                if (i > cache.front)
                    cache.front = i;
                return kappa_in(g, at_q16 - start);
            }
            start = g->end_q16;
        }
#endif
    }
    return kappa_probe(s, at_q16);
}

int32_t sched_kappa_lead_q32(sched_t *s, uint32_t ahead_q16)
{
    uint32_t at = s->pos_q16 + ahead_q16;
    if (at < ahead_q16 || at > s->length_q16)
        at = s->length_q16; /* beyond the end (or 65.5 m): held at it */
    if (at < s->lead_q16)
        at = s->lead_q16;
    s->lead_q16 = at;
    /* In the cursor's segment, or at the end of the last one. */
    if (at < s->seg.end_q16 || (uint16_t)(s->index + 1u) >= s->count)
        return kappa_in(&s->seg, at - s->seg_start_q16);
    return kappa_ahead(s, at);
}
