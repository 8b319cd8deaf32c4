/* The line protocol; see protocol.h and docs/protocol.md (codes in omnigen/protocol.py). */
#include "protocol.h"

#include <avr/pgmspace.h>
#include <stdlib.h>
#include <string.h>

#include "control.h"
#include "hw.h"
#include "line.h"
#include "sched.h"
#include "schedule.h"
#include "store.h"
#include "tables.h"
#include "uart.h"

/* The longest line sent: a status line with every field at its widest is 186 characters. */
enum { PROTOCOL_LINE_CHARS = 192 };
/* A command is answered only when this much TX room is free: its line and the "ok\n". */
enum { PROTOCOL_MAX_REPLY = PROTOCOL_LINE_CHARS + 3 };
_Static_assert((int)PROTOCOL_MAX_REPLY < (int)UART_TX_SIZE, "one reply fits the TX ring");

static line_buf_t rx_line;
static uint8_t line_ready; /* a complete line waits for TX room */
static line_cmd_t rx_cmd;  /* parsed; static: a `data` chunk may wait here for EEPROM room */
static uint8_t cmd_waiting;
static uint8_t reset_cause;
static uint16_t bad_lines, refused;
static uint16_t telemetry_ticks, telemetry_count;

static const char MODE_NAMES[][6] PROGMEM = {"idle", "drive", "run", "pause", "done", "abort"};
static const char RESET_NAMES[][5] PROGMEM = {"por", "ext", "bor", "wdt", "jtag"};
static const char UPLOAD_NAMES[][5] PROGMEM = {"idle", "recv", "save", "done", "fail"};

void protocol_init(uint8_t cause)
{
    line_init(&rx_line);
    reset_cause = cause;
    store_init(); /* the stored schedule's pointer and CRC: a few ms per KiB */
}

/* A small appender over one reply line (never longer than PROTOCOL_MAX_REPLY). */
typedef struct {
    char buf[PROTOCOL_LINE_CHARS];
    uint8_t n;
} out_t;

static void put_P(out_t *o, const char *flash)
{
    char c;
    while ((c = (char)pgm_read_byte(flash++)) != '\0' && o->n < sizeof o->buf)
        o->buf[o->n++] = c;
}

static void put_s(out_t *o, const char *s)
{
    while (*s && o->n < sizeof o->buf)
        o->buf[o->n++] = *s++;
}

static void put_u32(out_t *o, uint32_t v)
{
    char digits[11];
    put_s(o, ultoa(v, digits, 10));
}

static void put_i32(out_t *o, int32_t v)
{
    char digits[12];
    put_s(o, ltoa(v, digits, 10));
}

static void put_hex16(out_t *o, uint16_t v)
{
    for (int8_t shift = 12; shift >= 0; shift -= 4) {
        const uint8_t d = (uint8_t)((v >> shift) & 0xfu);
        if (o->n < sizeof o->buf)
            o->buf[o->n++] = (char)(d < 10u ? (uint8_t)('0' + d) : (uint8_t)('A' - 10u + d));
    }
}

static void field_u32(out_t *o, const char *key_P, uint32_t v)
{
    put_P(o, key_P);
    put_u32(o, v);
}

static void send(out_t *o)
{
    uart_write(o->buf, o->n);
}

static void reply(uint8_t code)
{
    if (code == LINE_OK) {
        uart_write_P(PSTR("ok\n"));
        return;
    }
    out_t o = {.n = 0};
    put_P(&o, PSTR("error:"));
    put_u32(&o, code);
    put_P(&o, PSTR("\n"));
    send(&o);
}

/* `status ...` / `tlm ...`: the fields of omnigen.protocol.STATUS_FIELDS, in that order. */
static void status_line(out_t *o, const char *prefix_P)
{
    const control_state_t *c = control_state();
    put_P(o, prefix_P);
    field_u32(o, PSTR(" t="), c->ticks);
    put_P(o, PSTR(" mode="));
    put_P(o, MODE_NAMES[c->mode]);
    field_u32(o, PSTR(" s="), c->s_q16 >> 16);
    put_P(o, PSTR("."));
    put_u32(o, ((c->s_q16 & 0xffffu) * 10u) >> 16); /* one decimal, truncated */
    put_P(o, PSTR(" k="));
    put_i32(o, c->kappa_q32);
    /* mm/s = step·50 / 2^16, rounded toward zero like the decimal above */
    int32_t v = (int32_t)(((c->speed_q16 < 0 ? 0u - (uint32_t)c->speed_q16 : (uint32_t)c->speed_q16)
                           * CONFIG_TICK_HZ) >> 16);
    put_P(o, PSTR(" v="));
    put_i32(o, c->speed_q16 < 0 ? -v : v);
    put_P(o, PSTR(" ir="));
    for (uint8_t i = 0; i < 4; i++)
        put_s(o, (c->ir >> i) & 1u ? "1" : "0");
    field_u32(o, PSTR(" obst="), c->obstacle);
    field_u32(o, PSTR(" bad="), bad_lines);
    field_u32(o, PSTR(" ref="), refused);
    field_u32(o, PSTR(" ovr="), uart_rx_lost());
    field_u32(o, PSTR(" late="), c->late);
    put_P(o, PSTR(" rst="));
    uint8_t any = 0;
    for (uint8_t i = 0; i < 5; i++) {
        if (reset_cause & (1u << i)) {
            if (any)
                put_P(o, PSTR("+"));
            put_P(o, RESET_NAMES[i]);
            any = 1;
        }
    }
    if (!any)
        put_P(o, PSTR("none"));
    /* which schedule `run` starts, its image CRC, and the upload's progress (docs/link.md) */
    const uint8_t stored = store_schedule() != 0;
    put_P(o, stored ? PSTR(" src=stored scrc=") : PSTR(" src=builtin scrc="));
    put_hex16(o, stored ? store_image_crc() : (uint16_t)SCHEDULE_CRC16);
    put_P(o, PSTR(" up="));
    put_P(o, UPLOAD_NAMES[store_upload_state()]);
    field_u32(o, PSTR(" upn="), store_upload_bytes());
    put_P(o, PSTR("\n"));
}

static void version_line(out_t *o)
{
    put_P(o, PSTR("version fw=" CONFIG_OMNIGEN_VERSION));
    field_u32(o, PSTR(" tables="), KIN_TABLES_FORMAT);
    field_u32(o, PSTR(" sched="), SCHED_FORMAT_VERSION);
    field_u32(o, PSTR(" config="), CONFIG_FORMAT_VERSION);
    put_P(o, PSTR(" robot=" CONFIG_ROBOT_NAME " sha=" CONFIG_ROBOT_SHA256_PREFIX "\n"));
}

static uint8_t execute(const line_cmd_t *cmd)
{
    out_t o = {.n = 0};
    switch (cmd->kind) {
    case LINE_CMD_DRIVE:
        return control_drive(cmd->kappa_q32, cmd->speed_mm_s);
    case LINE_CMD_STOP:
        control_stop();
        return LINE_OK;
    case LINE_CMD_RUN:
        return control_run();
    case LINE_CMD_PAUSE:
        return control_pause();
    case LINE_CMD_RESUME:
        return control_resume();
    case LINE_CMD_STATUS:
        status_line(&o, PSTR("status"));
        send(&o);
        return LINE_OK;
    case LINE_CMD_VERSION:
        version_line(&o);
        send(&o);
        return LINE_OK;
    case LINE_CMD_LOAD: {
        /* The EEPROM is written while nothing reads it: no run of the stored schedule may be
         * in progress, paused or waiting to resume. */
        const uint8_t mode = control_state()->mode;
        if (mode == CONTROL_RUN || mode == CONTROL_PAUSE || mode == CONTROL_ABORT)
            return LINE_ERR_RUN_ACTIVE;
        return store_begin(cmd);
    }
    case LINE_CMD_DATA:
        return store_chunk(cmd);
    case LINE_CMD_TELEMETRY:
        /* ms -> whole ticks, rounded up; a period restarts from now */
        telemetry_ticks = (uint16_t)((cmd->period_ms + (1000u / CONFIG_TICK_HZ) - 1u) / (1000u / CONFIG_TICK_HZ));
        telemetry_count = 0;
        return LINE_OK;
    default: /* blank line */
        return LINE_OK;
    }
}

static void count(uint16_t *counter)
{
    if (*counter != 0xffffu)
        (*counter)++;
}

/* The next complete line parsed into rx_cmd, or 0 (none yet, or no TX room to answer). */
static uint8_t next_line(uint8_t *code)
{
    /* Drain RX into the line buffer up to the end of one line. */
    while (!line_ready) {
        uint8_t byte = 0;
        uint8_t got = uart_rx_pop(&byte);
        if (got == UART_RX_NONE)
            return 0;
        if (got == UART_RX_LOST)
            line_mark_overrun(&rx_line);
        else if (line_feed(&rx_line, byte))
            line_ready = 1;
    }
    /* Answer only when the longest reply fits: replies are never dropped or waited for inside
     * the loop; meanwhile the RX ring holds what the host sends next. */
    if (uart_tx_free() < PROTOCOL_MAX_REPLY)
        return 0;
    line_ready = 0;
#ifdef FW_TEST_HOOKS
    /* Test builds only (tests/test_firmware.py): `hang` stops the main loop, so the watchdog
     * path can be exercised in simavr. Never in a firmware built by make or omnigen build. */
    if (rx_line.len == 4 && memcmp(rx_line.text, "hang", 4) == 0)
        for (;;) {
        }
#endif
    *code = line_parse(&rx_line, &rx_cmd);
    return 1;
}

uint8_t protocol_poll(void)
{
    uint8_t code = LINE_OK;
    if (!cmd_waiting && !next_line(&code))
        return 0;
    if (code == LINE_OK) {
        /* A chunk is answered once its bytes are queued for the EEPROM: the reply is the
         * host's flow control (at most ~0.3 s; the lines behind it wait in the RX ring). */
        if (rx_cmd.kind == LINE_CMD_DATA && !store_can_take(rx_cmd.data_len)) {
            cmd_waiting = 1;
            return 0;
        }
        cmd_waiting = 0;
        code = execute(&rx_cmd);
    }
    if (code >= LINE_FIRST_REFUSAL)
        count(&refused);
    else if (code != LINE_OK)
        count(&bad_lines);
    reply(code);
    return 1; /* one line per call: the control tick is never held up for long */
}

uint8_t protocol_has_work(void)
{
    if (cmd_waiting) /* the EEPROM interrupt that makes room also wakes the loop */
        return store_can_take(rx_cmd.data_len);
    return line_ready ? uart_tx_free() >= PROTOCOL_MAX_REPLY : uart_rx_pending();
}

void protocol_tick(void)
{
    store_tick(); /* right after the control tick: the store's longer steps fit the frame */
    if (telemetry_ticks == 0 || ++telemetry_count < telemetry_ticks)
        return;
    telemetry_count = 0;
    /* Whole lines or none, and none while a command waits for room to answer: a period
     * shorter than the link can carry drops telemetry lines, never delays replies for long. */
    if (line_ready || cmd_waiting)
        return;
    out_t o = {.n = 0};
    status_line(&o, PSTR("tlm"));
    if (uart_tx_free() >= o.n)
        send(&o);
}
