/* Upload decoder; see upload.h and docs/link.md. */
#include "upload.h"

#include "bytes.h"

void upload_init(upload_t *u)
{
    u->size = 0;
    u->crc = 0;
    u->next = 0;
    u->crc_run = CRC16_INIT;
    u->last_offset = 0;
    u->last_crc = 0;
    u->last_len = 0;
    u->state = UPLOAD_IDLE;
}

uint8_t upload_code(uint8_t sched_status)
{
    switch (sched_status) {
    case SCHED_OK: return LINE_OK;
    case SCHED_ERR_VERSION: return LINE_ERR_SCHED_VERSION;
    case SCHED_ERR_SIZE: return LINE_ERR_SCHED_SIZE;
    case SCHED_ERR_FOREIGN: return LINE_ERR_SCHED_FOREIGN;
    case SCHED_ERR_LIMITS: return LINE_ERR_SCHED_LIMITS;
    case SCHED_PENDING: return LINE_ERR_SCHED_CHECKING;
    default: return LINE_ERR_SCHED_CRC;
    }
}

uint8_t upload_begin(upload_t *u, const line_cmd_t *cmd, uint16_t capacity)
{
    if (cmd->version != SCHED_FORMAT_VERSION && cmd->version != SCHED_FORMAT_PLAIN)
        return LINE_ERR_SCHED_VERSION;
    sched_check_t check;
    sched_check_begin(&check, cmd->size);
    if (check.status != SCHED_PENDING || cmd->size > capacity)
        return LINE_ERR_SCHED_SIZE;
    upload_init(u);
    u->size = cmd->size;
    u->crc = cmd->crc;
    u->check = check;
    u->state = UPLOAD_RECEIVING;
    return LINE_OK;
}

void upload_fail(upload_t *u)
{
    if (u->state == UPLOAD_RECEIVING)
        u->state = UPLOAD_FAILED;
}

uint8_t upload_chunk(upload_t *u, const line_cmd_t *cmd, const sched_limits_t *lim, uint8_t *write)
{
    const uint8_t n = cmd->data_len;
    *write = 0;
    if (u->last_len != 0 && cmd->offset == u->last_offset && n == u->last_len && cmd->crc == u->last_crc
        && (u->state == UPLOAD_RECEIVING || u->state == UPLOAD_COMPLETE))
        return LINE_OK; /* the host missed our reply and sent it again: already written */
    if (u->state != UPLOAD_RECEIVING || n == 0 || cmd->offset != u->next || n > u->size - u->next)
        return LINE_ERR_UPLOAD_SEQUENCE;
    /* The check sees these bytes only if they are taken: on a failure nothing of them counts. */
    sched_check_t check = u->check;
    uint16_t crc = u->crc_run;
    uint8_t verdict = SCHED_PENDING;
    for (uint8_t i = 0; i < n; i++) {
        verdict = sched_check_feed(&check, lim, cmd->data[i]);
        crc = crc16_update(crc, cmd->data[i]);
    }
    if (check.status != SCHED_PENDING && check.status != SCHED_OK) {
        u->state = UPLOAD_FAILED;
        return upload_code(check.status);
    }
    const uint8_t last = (uint16_t)(u->next + n) == u->size;
    if (last && (verdict != SCHED_OK || crc != u->crc)) {
        u->state = UPLOAD_FAILED;
        return verdict != SCHED_OK ? upload_code(verdict) : LINE_ERR_SCHED_CRC;
    }
    u->check = check;
    u->crc_run = crc;
    u->next = (uint16_t)(u->next + n);
    u->last_offset = cmd->offset;
    u->last_len = n;
    u->last_crc = cmd->crc;
    if (last)
        u->state = UPLOAD_COMPLETE;
    *write = 1;
    return LINE_OK;
}
