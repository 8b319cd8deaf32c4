/* Upload decoder: the `load` and `data` commands of a schedule upload -> bytes to write into an
 * EEPROM slot, strictly in order, the image's header checked byte by byte as it arrives and the
 * whole-image CRC at the end. Hardware-free: tested and fuzzed on the host (tests/fuzz/);
 * firmware/store.c does the writing, verifying and the pointer switch (docs/link.md). */
#ifndef CORE_UPLOAD_H
#define CORE_UPLOAD_H

#include <stdint.h>

#include "line.h"

typedef enum {
    UPLOAD_IDLE = 0,  /* no upload since reset */
    UPLOAD_RECEIVING, /* `load` accepted, chunks arriving */
    UPLOAD_COMPLETE,  /* every byte received and the whole-image CRC matched */
    UPLOAD_FAILED     /* abandoned: image header or CRC wrong (or the caller gave up) */
} upload_state_t;

typedef struct {
    uint16_t size;        /* `load`: image bytes */
    uint16_t crc;         /* `load`: CRC-16 of the whole image */
    uint16_t count;       /* segments the image must hold, from its size */
    uint16_t next;        /* bytes accepted so far = the offset the next chunk must have */
    uint16_t crc_run;     /* CRC-16 of the bytes accepted so far */
    uint16_t last_offset; /* the last accepted chunk: its repeat (a lost reply) is acknowledged */
    uint16_t last_crc;
    uint8_t last_len;
    uint8_t state;        /* upload_state_t */
} upload_t;

/* Smallest image: header, one segment, CRC. */
enum { UPLOAD_MIN_BYTES = 26 };

void upload_init(upload_t *u);
/* `load`: LINE_OK (receiving from offset 0; a reception in progress is dropped), or
 * LINE_ERR_SCHED_VERSION (not this firmware's format) / LINE_ERR_SCHED_SIZE (not a whole
 * number of segments, or more than `capacity` bytes) and nothing changes. */
uint8_t upload_begin(upload_t *u, const line_cmd_t *cmd, uint16_t capacity);
/* `data`: LINE_OK with *write = 1 when cmd->data[0..data_len) is to be written at cmd->offset
 * (offsets strictly in order), *write = 0 for a repeat of the last accepted chunk. Refusals:
 * LINE_ERR_UPLOAD_SEQUENCE (no reception, not the next offset, past the end: nothing
 * changes); LINE_ERR_SCHED_VERSION / LINE_ERR_SCHED_SIZE (the image's own header disagrees)
 * and LINE_ERR_SCHED_CRC (the whole image's CRC, at its last byte): the upload is abandoned
 * (UPLOAD_FAILED) and nothing of this chunk is to be written. */
uint8_t upload_chunk(upload_t *u, const line_cmd_t *cmd, uint8_t *write);
/* Abandon a reception (a timeout, a failed write-back check). */
void upload_fail(upload_t *u);

#endif
