/* libFuzzer target: the receive path, interrupt ring to parser (tests/c/rxline.h: core/rx.c and
 * core/line.c with the ring overflowing at input-chosen paces, hardware overruns and realtime
 * stop bytes), and every parsed command's fields consistent with its kind (the `data` CRC
 * really checked). Build: tests/fuzz/fuzz.mk (clang -fsanitize=fuzzer,address,undefined). */
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>

#include "bytes.h"
#include "rxline.h"

static int known_code(uint8_t c)
{
    return c == LINE_OK || (c >= LINE_ERR_TOO_LONG && c <= LINE_ERR_BAD_HEX) || c == LINE_ERR_RADIUS
           || c == LINE_ERR_PERIOD;
}

static void check_reply(uint8_t code, const line_cmd_t *c, int lost)
{
    (void)lost;
    if (!known_code(code) || (code != LINE_OK && c->kind != LINE_CMD_EMPTY) || c->kind > LINE_CMD_COMMIT)
        abort();
    if (c->kind == LINE_CMD_DRIVE && !c->straight && (c->radius_mm >= -2 && c->radius_mm <= 2))
        abort();
    if (c->kind == LINE_CMD_DRIVE && !c->straight && c->kappa_q32 != line_kappa_q32(c->radius_mm))
        abort();
    if (c->kind == LINE_CMD_TELEMETRY && c->period_ms > 60000u)
        abort();
    if (c->kind == LINE_CMD_DATA) {
        if (c->data_len == 0 || c->data_len > LINE_DATA_MAX)
            abort();
        uint16_t crc = crc16_update(crc16_update(CRC16_INIT, (uint8_t)c->offset), (uint8_t)(c->offset >> 8));
        for (uint8_t k = 0; k < c->data_len; k++)
            crc = crc16_update(crc, c->data[k]);
        if (crc != c->crc)
            abort();
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static rxline_t s;
    rxline_run(&s, data, size, check_reply);
    return 0;
}
