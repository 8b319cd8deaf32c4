/* libFuzzer target: the upload decoder (firmware/core/upload.c) behind the line parser, writing
 * into a model EEPROM area, checking each image as it arrives against the firmware's limits
 * (core/sched.c). The input is a program: each op is a text line fed through line_feed/line_parse
 * as it is, or a generated `load`/`data` line whose CRCs are computed here (so the fuzzer gets
 * past the CRC gate) of an image with a valid header and segments built from input bytes,
 * optionally corrupted. Checks: bytes only ever written in order, inside the announced size and
 * the area; a completed upload holds exactly the announced CRC and passes the image check; the
 * decoder's own counters stay sane. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "bytes.h"
#include "line.h"
#include "sched.h"
#include "tables.h"
#include "upload.h"

enum { SLOT_BYTES = 3840 };

static const sched_limits_t lim = {
    .plan_hash = {1, 2, 3, 4, 5, 6, 7, 8},
    .max_step_q16 = 157286,
    .max_wheel_step_q16 = 262144,
    .kappa_max_q32 = KIN_KAPPA_MAX_Q32,
    .crab_max_cdeg = KIN_CRAB_MAX_CDEG,
    .accel_max_q16 = 5243,
};

typedef struct {
    const uint8_t *p;
    size_t n;
} input_t;

static uint8_t take(input_t *in)
{
    if (in->n == 0)
        return 0;
    in->n--;
    return *in->p++;
}

static uint16_t crc_of(const uint8_t *d, size_t n, uint16_t crc)
{
    for (size_t i = 0; i < n; i++)
        crc = crc16_update(crc, d[i]);
    return crc;
}

static uint8_t slot[SLOT_BYTES];
static uint16_t written; /* bytes written so far, in order */

static void feed_line(line_buf_t *b, upload_t *u, const char *text, size_t len)
{
    for (size_t i = 0; i < len; i++) {
        if (!line_feed(b, (uint8_t)text[i]))
            continue;
        line_cmd_t c;
        uint8_t code = line_parse(b, &c), write = 0;
        if (code != LINE_OK)
            continue;
        if (c.kind == LINE_CMD_LOAD) {
            const uint8_t state = u->state;
            code = upload_begin(u, &c, SLOT_BYTES);
            if (code == LINE_OK) {
                if (u->size > SLOT_BYTES || u->size < SCHED_MIN_BYTES || u->next != 0)
                    abort();
                written = 0;
            } else if (u->state != state || (code != LINE_ERR_SCHED_VERSION && code != LINE_ERR_SCHED_SIZE)) {
                abort();
            }
        } else if (c.kind == LINE_CMD_DATA) {
            const uint16_t before = u->next;
            code = upload_chunk(u, &c, &lim, &write);
            if (write) {
                if (code != LINE_OK || c.offset != written || c.offset != before
                    || (uint32_t)c.offset + c.data_len > u->size || u->size > SLOT_BYTES)
                    abort();
                memcpy(&slot[c.offset], c.data, c.data_len);
                written = (uint16_t)(written + c.data_len);
                if (u->next != written)
                    abort();
            } else if (u->next != before) { /* a repeat or a refusal moves nothing */
                abort();
            }
            if (code != LINE_OK && code != LINE_ERR_UPLOAD_SEQUENCE && code != LINE_ERR_SCHED_VERSION
                && code != LINE_ERR_SCHED_SIZE && code != LINE_ERR_SCHED_CRC && code != LINE_ERR_SCHED_FOREIGN
                && code != LINE_ERR_SCHED_LIMITS)
                abort();
            if (u->state == UPLOAD_COMPLETE) {
                if (written != u->size || crc_of(slot, written, 0xFFFFu) != u->crc)
                    abort();
                /* what was taken passes the check a stored image gets after every reset */
                sched_check_t check;
                sched_check_begin(&check, written);
                for (uint16_t i = 0; i < written; i++)
                    (void)sched_check_feed(&check, &lim, slot[i]);
                if (check.status != SCHED_OK)
                    abort();
            }
        }
        if (u->next > u->size || u->state > UPLOAD_FAILED)
            abort();
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    input_t in = {data, size};
    line_buf_t b;
    upload_t u;
    char text[160];
    line_init(&b);
    upload_init(&u);
    written = 0;
    /* An image to build on: a valid header for `lim`; the fuzzer picks the segment count (so the
     * size) and each segment's fields, so valid, refused and oddly sequenced images all occur. */
    static uint8_t image[SCHED_HEADER_BYTES + 200 * SCHED_SEGMENT_BYTES + SCHED_CRC_BYTES + LINE_DATA_MAX];
    const uint16_t count = (uint16_t)(1u + take(&in) % 200u);
    const uint16_t n = (uint16_t)(SCHED_HEADER_BYTES + count * SCHED_SEGMENT_BYTES + SCHED_CRC_BYTES);
    memset(image, 0, sizeof image);
    image[0] = (uint8_t)SCHED_MAGIC0;
    image[1] = (uint8_t)SCHED_MAGIC1;
    image[SCHED_AT_VERSION] = SCHED_FORMAT_VERSION;
    image[SCHED_AT_HEADER_BYTES] = SCHED_HEADER_BYTES;
    image[SCHED_AT_SEGMENT_BYTES] = SCHED_SEGMENT_BYTES;
    wr16(&image[SCHED_AT_COUNT], count);
    wr16(&image[SCHED_AT_IMAGE_BYTES], n);
    wr16(&image[SCHED_AT_ACCEL], (uint16_t)(1u + take(&in) % lim.accel_max_q16));
    memcpy(&image[SCHED_AT_PLAN_HASH], lim.plan_hash, SCHED_PLAN_HASH_BYTES);
    for (uint16_t k = 0; k < count; k++) {
        uint8_t *g = &image[SCHED_HEADER_BYTES + k * SCHED_SEGMENT_BYTES];
        g[SCHED_AT_SEG_FLAGS] = (uint8_t)(take(&in) & 0x1fu);
        g[SCHED_AT_SEG_SETTLE] = take(&in);
        wr16(&g[SCHED_AT_SEG_LENGTH], (uint16_t)(1u + take(&in)));
        wr16(&g[SCHED_AT_SEG_STEP], (uint16_t)(1u + take(&in) * 37u));
        const int32_t a = (int32_t)(int8_t)take(&in) * 20000;
        g[SCHED_AT_SEG_A] = (uint8_t)a;
        g[SCHED_AT_SEG_A + 1] = (uint8_t)(a >> 8);
        g[SCHED_AT_SEG_A + 2] = (uint8_t)(a >> 16);
        g[SCHED_AT_SEG_A + 3] = (uint8_t)(a >> 24);
    }
    wr16(&image[n - SCHED_CRC_BYTES], crc_of(image, (size_t)n - SCHED_CRC_BYTES, 0xFFFFu));
    const uint16_t image_crc = crc_of(image, n, 0xFFFFu);
    uint16_t next = 0;
    while (in.n) {
        const uint8_t op = take(&in);
        int len = 0;
        switch (op & 7u) {
        case 0: { /* raw text line from the input */
            const uint8_t k = take(&in);
            size_t m = k < in.n ? k : in.n;
            feed_line(&b, &u, (const char *)in.p, m);
            in.p += m;
            in.n -= m;
            continue;
        }
        case 1: /* load: right or with a fuzzed field */
            len = snprintf(text, sizeof text, "load %u %u %04X\n",
                           (op & 8u) ? take(&in) : SCHED_FORMAT_VERSION,
                           (op & 16u) ? (unsigned)(take(&in) | take(&in) << 8) : (unsigned)n,
                           (op & 32u) ? (unsigned)(take(&in) | take(&in) << 8) : (unsigned)image_crc);
            next = 0;
            break;
        default: { /* data: the next chunk, or a fuzzed offset / length / byte / CRC */
            uint16_t off = (op & 8u) ? (uint16_t)(take(&in) | take(&in) << 8) : next;
            uint8_t m = (uint8_t)(1u + ((op & 16u) ? take(&in) % LINE_DATA_MAX : LINE_DATA_MAX - 1u));
            if (off >= sizeof image - LINE_DATA_MAX)
                off = (uint16_t)(off % (sizeof image - LINE_DATA_MAX));
            if (!(op & 8u) && off + m > n)
                m = (uint8_t)(n > off ? n - off : 1u);
            uint8_t chunk[LINE_DATA_MAX];
            memcpy(chunk, &image[off], m);
            if (op & 32u)
                chunk[take(&in) % m] ^= (uint8_t)(1u | take(&in));
            uint8_t le[2] = {(uint8_t)off, (uint8_t)(off >> 8)};
            uint16_t crc = crc_of(chunk, m, crc_of(le, 2, 0xFFFFu));
            if (op & 64u)
                crc ^= (uint16_t)(1u | take(&in));
            len = snprintf(text, sizeof text, "data %u ", off);
            for (uint8_t i = 0; i < m; i++)
                len += snprintf(text + len, sizeof text - (size_t)len, "%02X", chunk[i]);
            len += snprintf(text + len, sizeof text - (size_t)len, " %04X\n", crc);
            if (!(op & 8u))
                next = (uint16_t)(off + m);
            break;
        }
        }
        feed_line(&b, &u, text, (size_t)len);
    }
    return 0;
}
