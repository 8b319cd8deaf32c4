/* The schedule image format and the cursor's layout (included by core/sched.h).
 * Format: docs/schedule.md. The Python twin is omnigen.schedule (Cursor, encode). */
#ifndef CORE_SCHED_IMPL_H
#define CORE_SCHED_IMPL_H

#include <stdint.h>

#define SCHED_FORMAT_VERSION 1
#define SCHED_MAGIC0 'O'
#define SCHED_MAGIC1 'S'

/* Header (little-endian): magic[2], version u8, segment bytes u8, count u16, image bytes u16,
 * length_q16 u32. Then `count` segments, then CRC-16/CCITT-FALSE of everything before it. */
#define SCHED_HEADER_BYTES 12u
#define SCHED_SEGMENT_BYTES 12u
#define SCHED_CRC_BYTES 2u

/* Segment: length_u u16, kappa0_q32 i32, slope i32, speed u16. Bit 15 of speed picks the
 * segment's length unit: set = coarse (2^SCHED_COARSE_SHIFT in s_q16: 1/16 mm, <= 4096 mm),
 * clear = fine (2^SCHED_FINE_SHIFT: 1/256 mm, <= 256 mm); bits 0-14 are step_q12. kappa at
 * u units into the segment: kappa0_q32 + floor(slope * u / 2^16). */
#define SCHED_FINE_SHIFT 8u
#define SCHED_COARSE_SHIFT 12u
#define SCHED_COARSE_FLAG 0x8000u

struct sched {
    sched_read_fn read;
    uint16_t count;          /* segments */
    uint16_t index;          /* current segment; == count once past the end */
    uint16_t offset;         /* byte offset of the current segment's record */
    uint32_t length_q16;     /* whole schedule */
    uint32_t pos_q16;        /* position from the start */
    uint32_t seg_start_q16;  /* current segment: where it starts and ends */
    uint32_t seg_end_q16;
    int32_t kappa0_q32;      /* current segment: cached fields */
    int16_t slope_hi;        /* slope = slope_hi * 2^16 + slope_lo */
    uint16_t slope_lo;
    uint8_t coarse;          /* the segment's unit: 1 = 1/16 mm, 0 = 1/256 mm */
    uint32_t step_q16;       /* 0 once past the end */
};

#endif
