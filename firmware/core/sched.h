/* Schedule stepping: advance the position s along a fixed-point curvature schedule and
 * interpolate kappa(s) and the planned speed. Hardware-free; bytes come through a read
 * function (PROGMEM now, an EEPROM slot later). Encoding: docs/schedule.md. The Python twin
 * (omnigen.schedule) is bit-exact with this code. */
#ifndef CORE_SCHED_H
#define CORE_SCHED_H

#include <stdint.h>

/* One byte of the schedule image at `offset`. */
typedef uint8_t (*sched_read_fn)(uint16_t offset);

typedef enum {
    SCHED_OK = 0,
    SCHED_ERR_VERSION, /* format version differs from SCHED_FORMAT_VERSION */
    SCHED_ERR_SIZE,    /* header length disagrees with the image size */
    SCHED_ERR_CRC      /* image CRC mismatch */
} sched_status_t;

typedef struct sched sched_t; /* defined in sched_impl below */

/* Validate the image (version, size, CRC: once, not per tick) and rewind to s = 0. */
sched_status_t sched_open(sched_t *s, sched_read_fn read, uint16_t size_bytes);
/* Back to s = 0 of the same image. */
void sched_rewind(sched_t *s);
/* Advance by ds (mm * 2^16). Returns 1 while on the schedule, 0 once past its end. A copy of
 * a sched_t is an independent cursor (the pre-steer lead cursor is one). */
uint8_t sched_advance(sched_t *s, uint32_t ds_q16);
/* Read the next segment ahead of the run (the cursors of the image last rewound) into a small
 * cache they share, decoded, so a tick that enters segments copies them rather than reads 12
 * bytes each through the reader. For the idle time between ticks (~400 cycles a call); returns
 * 1 if it read one, 0 once it is as far ahead as it goes. Results never depend on it, only the
 * time a tick takes. */
uint8_t sched_prefetch(void);
/* Curvature (1/mm * 2^32) and planned speed (mm per tick * 2^16) at the current position. */
int32_t sched_kappa_q32(const sched_t *s);
/* Curvature at a lead position ahead of s: at s + ahead_q16, or at the furthest lead position
 * asked for before if that is further (a lead never moves back; sched_open and sched_rewind
 * start it at 0), and at the schedule's end beyond it. What a second cursor advanced to that
 * position would read, without one. */
int32_t sched_kappa_lead_q32(sched_t *s, uint32_t ahead_q16);
static inline uint32_t sched_step_q16(const sched_t *s);
/* Position from the start (mm * 2^16), and the whole length. */
static inline uint32_t sched_position_q16(const sched_t *s);
static inline uint32_t sched_length_q16(const sched_t *s);

#include "sched_impl.h" /* struct sched: the schedule module's own layout */

/* The plain accessors are inline: a tick reads them several times. */
static inline uint32_t sched_step_q16(const sched_t *s)
{
    return s->seg.step_q16;
}

static inline uint32_t sched_position_q16(const sched_t *s)
{
    return s->pos_q16;
}

static inline uint32_t sched_length_q16(const sched_t *s)
{
    return s->length_q16;
}

#endif
