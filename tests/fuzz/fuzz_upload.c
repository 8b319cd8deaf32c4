/* libFuzzer target: the upload decoder (firmware/core/upload.c) behind the line parser, writing
 * into a model EEPROM slot. The input is a program: each op is a text line fed through
 * line_feed/line_parse as it is, or a generated `load`/`data` line whose CRCs are computed
 * here (so the fuzzer gets past the CRC gate) from input bytes, optionally corrupted.
 * Checks: bytes only ever written in order, inside the announced size and the slot; a
 * completed upload holds exactly the announced CRC; the decoder's own counters stay sane. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "line.h"
#include "sched.h"
#include "upload.h"

enum { SLOT_BYTES = 2016 };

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
        crc = line_crc16_update(crc, d[i]);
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
                if (u->size > SLOT_BYTES || u->size < UPLOAD_MIN_BYTES || u->next != 0)
                    abort();
                written = 0;
            } else if (u->state != state || (code != LINE_ERR_SCHED_VERSION && code != LINE_ERR_SCHED_SIZE)) {
                abort();
            }
        } else if (c.kind == LINE_CMD_DATA) {
            const uint16_t before = u->next;
            code = upload_chunk(u, &c, &write);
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
                && code != LINE_ERR_SCHED_SIZE && code != LINE_ERR_SCHED_CRC)
                abort();
            if (u->state == UPLOAD_COMPLETE && (written != u->size || crc_of(slot, written, 0xFFFFu) != u->crc))
                abort();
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
    /* A valid image header to build on: magic, version, segment size; the fuzzer picks the
     * segment count (so the size) and everything after the first four bytes. */
    static uint8_t image[SCHED_HEADER_BYTES + 200 * SCHED_SEGMENT_BYTES + SCHED_CRC_BYTES + LINE_DATA_MAX];
    const uint16_t count = (uint16_t)(1u + take(&in) % 200u);
    const uint16_t n = (uint16_t)(SCHED_HEADER_BYTES + count * SCHED_SEGMENT_BYTES + SCHED_CRC_BYTES);
    if (image[8] == 0) /* once: any fixed pattern will do for the body */
        for (size_t i = 8; i < sizeof image; i++)
            image[i] = (uint8_t)(i * 37u + 11u) | 1u;
    image[0] = (uint8_t)SCHED_MAGIC0;
    image[1] = (uint8_t)SCHED_MAGIC1;
    image[2] = SCHED_FORMAT_VERSION;
    image[3] = SCHED_SEGMENT_BYTES;
    image[4] = (uint8_t)count;
    image[5] = (uint8_t)(count >> 8);
    image[6] = (uint8_t)n;
    image[7] = (uint8_t)(n >> 8);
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
