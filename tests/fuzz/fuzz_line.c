/* libFuzzer target: the core line parser (firmware/core/line.c) on arbitrary bytes, with
 * overruns marked at input-chosen places. Checks what the protocol promises: one reply per
 * newline, only documented codes, a parsed command's fields consistent with its kind, the
 * `data` CRC really checked. Build: tests/fuzz/fuzz.mk (clang -fsanitize=fuzzer,address,undefined). */
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>

#include "line.h"

static int known_code(uint8_t c)
{
    return c == LINE_OK || (c >= LINE_ERR_TOO_LONG && c <= LINE_ERR_BAD_HEX) || c == LINE_ERR_RADIUS
           || c == LINE_ERR_PERIOD;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    line_buf_t b;
    line_init(&b);
    /* First byte: overrun pattern (a lost byte before every input byte whose index has these
     * low bits set, 0 = never), so line_mark_overrun is exercised mid-line. */
    const uint8_t lose = size ? data[0] : 0;
    size_t newlines = 0, replies = 0;
    for (size_t i = 1; i < size; i++) {
        if (lose && (i & 0x3fu) == (lose & 0x3fu) && (lose & 0x40u))
            line_mark_overrun(&b);
        if (data[i] == '\n')
            newlines++;
        if (!line_feed(&b, data[i]))
            continue;
        line_cmd_t c;
        const uint8_t code = line_parse(&b, &c);
        replies++;
        if (!known_code(code))
            abort();
        if (code != LINE_OK && c.kind != LINE_CMD_EMPTY)
            abort();
        if (c.kind > LINE_CMD_DATA || b.len != 0 || b.error != LINE_OK)
            abort();
        if (c.kind == LINE_CMD_DRIVE && !c.straight && (c.radius_mm >= -2 && c.radius_mm <= 2))
            abort();
        if (c.kind == LINE_CMD_DRIVE && !c.straight && c.kappa_q32 != line_kappa_q32(c.radius_mm))
            abort();
        if (c.kind == LINE_CMD_TELEMETRY && c.period_ms > 60000u)
            abort();
        if (c.kind == LINE_CMD_DATA) {
            if (c.data_len == 0 || c.data_len > LINE_DATA_MAX)
                abort();
            uint16_t crc = line_crc16_update(line_crc16_update(0xFFFFu, (uint8_t)c.offset), (uint8_t)(c.offset >> 8));
            for (uint8_t k = 0; k < c.data_len; k++)
                crc = line_crc16_update(crc, c.data[k]);
            if (crc != c.crc)
                abort();
        }
    }
    if (replies != newlines)
        abort();
    return 0;
}
