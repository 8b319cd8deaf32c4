/* Upload decoder; see upload.h and docs/link.md. */
#include "upload.h"

#include "sched.h"

void upload_init(upload_t *u)
{
    u->size = 0;
    u->crc = 0;
    u->count = 0;
    u->next = 0;
    u->crc_run = 0xFFFFu;
    u->last_offset = 0;
    u->last_crc = 0;
    u->last_len = 0;
    u->state = UPLOAD_IDLE;
}

uint8_t upload_begin(upload_t *u, const line_cmd_t *cmd, uint16_t capacity)
{
    if (cmd->version != SCHED_FORMAT_VERSION)
        return LINE_ERR_SCHED_VERSION;
    const uint16_t n = cmd->size;
    /* header + k segments + CRC, k >= 1 (one division, per `load` only) */
    if (n < UPLOAD_MIN_BYTES || n > capacity || (n - SCHED_HEADER_BYTES - SCHED_CRC_BYTES) % SCHED_SEGMENT_BYTES != 0u)
        return LINE_ERR_SCHED_SIZE;
    upload_init(u);
    u->size = n;
    u->crc = cmd->crc;
    u->count = (uint16_t)((n - SCHED_HEADER_BYTES - SCHED_CRC_BYTES) / SCHED_SEGMENT_BYTES);
    u->state = UPLOAD_RECEIVING;
    return LINE_OK;
}

void upload_fail(upload_t *u)
{
    if (u->state == UPLOAD_RECEIVING)
        u->state = UPLOAD_FAILED;
}

/* The image's first 8 header bytes follow from the `load` line: check each as it arrives
 * (magic, version, segment size -> VERSION; segment count and image size -> SIZE). */
static uint8_t header_byte_ok(const upload_t *u, uint16_t at, uint8_t byte, uint8_t *code)
{
    uint8_t want = 0;
    *code = LINE_ERR_SCHED_VERSION;
    switch (at) {
    case 0: want = (uint8_t)SCHED_MAGIC0; break;
    case 1: want = (uint8_t)SCHED_MAGIC1; break;
    case 2: want = SCHED_FORMAT_VERSION; break;
    case 3: want = SCHED_SEGMENT_BYTES; break;
    case 4: want = (uint8_t)u->count; *code = LINE_ERR_SCHED_SIZE; break;
    case 5: want = (uint8_t)(u->count >> 8); *code = LINE_ERR_SCHED_SIZE; break;
    case 6: want = (uint8_t)u->size; *code = LINE_ERR_SCHED_SIZE; break;
    case 7: want = (uint8_t)(u->size >> 8); *code = LINE_ERR_SCHED_SIZE; break;
    default: return 1;
    }
    return byte == want;
}

uint8_t upload_chunk(upload_t *u, const line_cmd_t *cmd, uint8_t *write)
{
    const uint8_t n = cmd->data_len;
    *write = 0;
    if (u->last_len != 0 && cmd->offset == u->last_offset && n == u->last_len && cmd->crc == u->last_crc
        && (u->state == UPLOAD_RECEIVING || u->state == UPLOAD_COMPLETE))
        return LINE_OK; /* the host missed our reply and sent it again: already written */
    if (u->state != UPLOAD_RECEIVING || n == 0 || cmd->offset != u->next || n > u->size - u->next)
        return LINE_ERR_UPLOAD_SEQUENCE;
    uint16_t crc = u->crc_run;
    for (uint8_t i = 0; i < n; i++) {
        uint8_t code = LINE_OK;
        if (!header_byte_ok(u, (uint16_t)(cmd->offset + i), cmd->data[i], &code)) {
            u->state = UPLOAD_FAILED;
            return code;
        }
        crc = line_crc16_update(crc, cmd->data[i]);
    }
    if ((uint16_t)(u->next + n) == u->size && crc != u->crc) {
        u->state = UPLOAD_FAILED;
        return LINE_ERR_SCHED_CRC;
    }
    u->crc_run = crc;
    u->next = (uint16_t)(u->next + n);
    u->last_offset = cmd->offset;
    u->last_len = n;
    u->last_crc = cmd->crc;
    if (u->next == u->size)
        u->state = UPLOAD_COMPLETE;
    *write = 1;
    return LINE_OK;
}
