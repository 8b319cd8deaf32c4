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

/* A segment as a cursor uses it: its record decoded, its end as a position. */
struct sched_seg {
    uint32_t end_q16;   /* where it ends (mm * 2^16 from the start) */
    uint32_t step_q16;  /* 0 once past the end */
    uint8_t coarse;     /* its unit: 1 = 1/16 mm, 0 = 1/256 mm */
    int32_t kappa0_q32;
    int32_t slope;      /* curvature per unit * 2^16 */
};

struct sched {
    sched_read_fn read;
    uint16_t count;          /* segments */
    uint16_t index;          /* current segment; == count once past the end */
    uint32_t length_q16;     /* whole schedule */
    uint32_t pos_q16;        /* position from the start */
    uint32_t seg_start_q16;  /* where the current segment starts */
    uint32_t lead_q16;       /* sched_kappa_lead_q32: the furthest lead position so far */
    struct sched_seg seg;    /* the current segment */
};

/* Records are read ahead and decoded into a cache that all cursors of the image share
 * (sched.c): sched_prefetch fills it between ticks, so a tick that enters a segment copies it
 * from there instead of reading 12 bytes through the reader, and the curvature at a lead
 * position a segment or two ahead (sched_kappa_lead_q32) is found there too. SCHED_CACHE_SEGMENTS (a power of two) are held,
 * up to SCHED_CACHE_AHEAD beyond the furthest one entered. A cache of the image only: a cursor
 * that misses reads the record itself, with the same result. */
#define SCHED_CACHE_SEGMENTS 8u
#define SCHED_CACHE_AHEAD 3u

#endif
