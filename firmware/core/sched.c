/* Schedule stepping (core/sched.h): integer only, no division, no floating point.
 * Per tick the firmware calls sched_advance + sched_kappa_q32 + sched_step_q16: a 32-bit
 * compare and add, and two 16x16->32 multiplies for the interpolation. A segment's 12 bytes
 * are read (through the read function) only when the cursor enters it. */
#include "sched.h"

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

/* Little-endian fields of the segment record at b (constant shifts: byte moves on the AVR). */
static uint16_t get16(const uint8_t *b)
{
    return (uint16_t)(b[0] | (uint16_t)((uint16_t)b[1] << 8));
}

static uint32_t get32(const uint8_t *b)
{
    return (uint32_t)get16(b) | ((uint32_t)get16(b + 2) << 16);
}

/* Entering a segment: its 12 bytes in one pass through the reader, the fields cached. */
static void load_segment(sched_t *s)
{
    uint8_t b[SCHED_SEGMENT_BYTES];
    for (uint8_t i = 0; i < SCHED_SEGMENT_BYTES; i++) {
        b[i] = s->read((uint16_t)(s->offset + i));
    }
    const uint16_t speed = get16(b + 10);
    const uint32_t slope = get32(b + 6);
    s->coarse = (speed & SCHED_COARSE_FLAG) != 0u;
    s->seg_end_q16 = s->seg_start_q16
                     + ((uint32_t)get16(b) << (s->coarse ? SCHED_COARSE_SHIFT : SCHED_FINE_SHIFT));
    s->kappa0_q32 = (int32_t)get32(b + 2);
    s->slope_hi = (int16_t)(slope >> 16);
    s->slope_lo = (uint16_t)slope;
    s->step_q16 = (uint32_t)(speed & ~SCHED_COARSE_FLAG & 0xFFFFu) << 4;
}

sched_status_t sched_open(sched_t *s, sched_read_fn read, uint16_t size_bytes)
{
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
    sched_rewind(s);
    return SCHED_OK;
}

void sched_rewind(sched_t *s)
{
    s->index = 0;
    s->offset = SCHED_HEADER_BYTES;
    s->pos_q16 = 0;
    s->seg_start_q16 = 0;
    load_segment(s);
}

/* Crossing into the next segment(s), or past the end: the rare path, kept out of line so the
 * common one (a step inside the segment) needs few registers. */
static uint8_t advance_across(sched_t *s, uint32_t ds_q16) __attribute__((noinline));

static uint8_t advance_across(sched_t *s, uint32_t ds_q16)
{
    if (s->index >= s->count) {
        return 0;
    }
    /* Compare against the room left rather than adding first: no wrap near 65.5 m. */
    while (ds_q16 >= s->seg_end_q16 - s->pos_q16) {
        ds_q16 -= s->seg_end_q16 - s->pos_q16;
        s->pos_q16 = s->seg_end_q16;
        if ((uint16_t)(s->index + 1u) >= s->count) {
            s->index = s->count;
            s->step_q16 = 0;
            return 0;
        }
        s->index++;
        s->offset = (uint16_t)(s->offset + SCHED_SEGMENT_BYTES);
        s->seg_start_q16 = s->seg_end_q16;
        load_segment(s);
    }
    s->pos_q16 += ds_q16;
    return 1;
}

uint8_t sched_advance(sched_t *s, uint32_t ds_q16)
{
    /* Past the end pos == seg_end (room 0), so that case takes the other path too. */
    if (ds_q16 < s->seg_end_q16 - s->pos_q16) {
        s->pos_q16 += ds_q16;
        return 1;
    }
    return advance_across(s, ds_q16);
}

int32_t sched_kappa_q32(const sched_t *s)
{
    /* u < 2^16 by construction (segment length_u is a u16); both shifts are constants.
     * floor(slope * u / 2^16) as slope_hi*u + ((slope_lo*u) >> 16): exact, and both are
     * 16x16->32 multiplies. */
    const uint32_t d = s->pos_q16 - s->seg_start_q16;
    const uint16_t mid = (uint16_t)(d >> SCHED_FINE_SHIFT);      /* bits 8..23: byte moves */
    /* coarse: bits 12..27 = bits 12..23 from mid, 24..27 from the top byte (a 32-bit shift by
     * 12 would be a loop of single-bit shifts) */
    const uint16_t u = s->coarse ? (uint16_t)((uint16_t)(mid >> 4) | (uint16_t)((uint16_t)(d >> 24) << 12)) : mid;
    const int32_t hi = (int32_t)s->slope_hi * (int32_t)u;
    const int32_t lo = (int32_t)(((uint32_t)s->slope_lo * u) >> 16);
    return s->kappa0_q32 + hi + lo;
}

uint32_t sched_step_q16(const sched_t *s)
{
    return s->step_q16;
}

uint32_t sched_position_q16(const sched_t *s)
{
    return s->pos_q16;
}

uint32_t sched_length_q16(const sched_t *s)
{
    return s->length_q16;
}
