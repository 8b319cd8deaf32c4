/* Upload decoder: the `load` and `data` commands of a schedule upload -> bytes to write into the
 * EEPROM, strictly in order, the image checked as it arrives exactly as a stored one is (format,
 * sizes, plan hash, every segment against this firmware's limits, CRC) and against the `load`
 * CRC at the end. Hardware-free: tested and fuzzed on the host (tests/fuzz/); firmware/store.c
 * places, writes, reads back and switches the pointer (docs/link.md). */
#ifndef CORE_UPLOAD_H
#define CORE_UPLOAD_H

#include <stdint.h>

#include "line.h"
#include "sched.h"

typedef enum {
    UPLOAD_IDLE = 0,  /* no upload since reset */
    UPLOAD_RECEIVING, /* `load` accepted, chunks arriving */
    UPLOAD_COMPLETE,  /* every byte received, the image checked, the `load` CRC matched */
    UPLOAD_FAILED     /* abandoned: the image failed its check (or the caller gave up) */
} upload_state_t;

typedef struct {
    uint16_t size;        /* `load`: image bytes */
    uint16_t crc;         /* `load`: CRC-16 of the whole image */
    uint16_t next;        /* bytes accepted so far = the offset the next chunk must have */
    uint16_t crc_run;     /* CRC-16 of the bytes accepted so far */
    uint16_t last_offset; /* the last accepted chunk: its repeat (a lost reply) is acknowledged */
    uint16_t last_crc;
    uint8_t last_len;
    uint8_t state;        /* upload_state_t */
    sched_check_t check;  /* the image as it arrives */
} upload_t;

void upload_init(upload_t *u);
/* `load`: LINE_OK (receiving from offset 0; a reception in progress is dropped), or
 * LINE_ERR_SCHED_VERSION (not this firmware's format) / LINE_ERR_SCHED_SIZE (no image has this
 * size, or more than `capacity` bytes) and nothing changes. */
uint8_t upload_begin(upload_t *u, const line_cmd_t *cmd, uint16_t capacity);
/* `data`: LINE_OK with *write = 1 when cmd->data[0..data_len) is to be written at cmd->offset
 * (offsets strictly in order), *write = 0 for a repeat of the last accepted chunk. Refusals:
 * LINE_ERR_UPLOAD_SEQUENCE (no reception, not the next offset, past the end: nothing changes);
 * the image's own check (LINE_ERR_SCHED_VERSION, _SIZE, _FOREIGN, _LIMITS, _CRC) and the `load`
 * CRC (LINE_ERR_SCHED_CRC): the upload is abandoned and nothing of this chunk is written. */
uint8_t upload_chunk(upload_t *u, const line_cmd_t *cmd, const sched_limits_t *lim, uint8_t *write);
/* Abandon a reception (a timeout, a failed write-back check). */
void upload_fail(upload_t *u);
/* The reply code of a failed image check (sched_status_t -> line_reply_t). */
uint8_t upload_code(uint8_t sched_status);

#endif
