/* The line protocol; see protocol.h and docs/protocol.md (codes in omnigen/link/protocol.py).
 *
 * Every line gets exactly one reply, in order. A parsed command is executed as soon as what it
 * needs is there (room in the TX ring for a command that prints a line, room in the EEPROM
 * queue for a `data` chunk); its reply waits in a short queue of owed replies, so `pause` acts
 * at once (even behind a command that waits), and only its reply waits. A `stop` line never
 * gets here: the receive interrupt acts on it as on the stop byte (core/rx.h), whatever is
 * queued before it, and its `ok` is owed after the replies of the lines already executed. */
#include "protocol.h"

#include <avr/pgmspace.h>
#include <stdlib.h>
#include <string.h>

#include "battery.h"
#include "control.h"
#include "hw.h"
#ifdef OMNIGEN_ENCODERS
#include "encoders.h"
#include "motor.h"
#include "pose.h"
#endif
#ifdef OMNIGEN_IMU
#include "imu.h"
#include "twi.h"
#endif
#include "line.h"
#include "sched.h"
#include "schedule.h"
#include "settings.h"
#include "status_names.h"
#include "store.h"
#include "tables.h"
#include "uart.h"

/* The longest line sent, its newline included: a status line with every field at its widest is
 * ~215 characters (~220 with a gyro's cl= field); a sensors build's version line can be longer
 * (a long robot name with large counters) and is cut at a field (end_line). A test build may
 * set a shorter one to reach the cut (FW_TEST_LINE_CHARS). */
#ifdef FW_TEST_LINE_CHARS
enum { PROTOCOL_LINE_CHARS = FW_TEST_LINE_CHARS };
#else
enum { PROTOCOL_LINE_CHARS = SENT_LINE_CHARS };
#endif
_Static_assert((int)PROTOCOL_LINE_CHARS >= 96 && (int)PROTOCOL_LINE_CHARS <= 255,
               "a line's length is a uint8_t, and the cut mark and a field fit");
/* A command that prints a line runs only when this much TX room is free: its line and "ok\n". */
enum { PROTOCOL_MAX_REPLY = PROTOCOL_LINE_CHARS + 3 };
enum { PROTOCOL_SHORT_REPLY = 10 }; /* "error:NN\n" */
_Static_assert((int)PROTOCOL_MAX_REPLY < (int)UART_TX_SIZE, "one reply fits the TX ring");
enum { OWED_MAX = 4, OWED_HELD = 0xff }; /* OWED_HELD: the place of the waiting command's reply */

static line_buf_t rx_line;
static uint8_t line_ready;  /* a complete line waits in rx_line */
static line_cmd_t held_cmd; /* parsed, waiting for what it needs; static: a `data` chunk may wait here */
static uint8_t held;
static uint8_t owed[OWED_MAX], owed_n;
static uint16_t stop_oks; /* `ok`s of `stop` lines the interrupt acted on, after owed[] */
static uint8_t reset_cause;
static uint16_t bad_lines, refused;
static uint16_t telemetry_ticks, telemetry_count;
#ifdef OMNIGEN_ENCODERS
/* The pose line goes out at the telemetry period too, as soon as the TX ring has room for it
 * after the tlm line (the two do not fit the ring at once). */
enum { POSE_LINE_CHARS = 96 }; /* "pose t= x= y= th= l= r= hs=" at their widest: 82 with the newline */
_Static_assert((int)POSE_LINE_CHARS <= (int)PROTOCOL_LINE_CHARS, "a pose line fits the line buffer");
static uint8_t pose_due;
#endif

/* The status line's names (status_names.h, generated from omnigen.link.protocol) */
static const char MODE_NAMES[][STATUS_MODE_CHARS] PROGMEM = STATUS_MODE_NAMES;
static const char SETTINGS_NAMES[][STATUS_SETTINGS_CHARS] PROGMEM = STATUS_SETTINGS_NAMES;
static const char RESET_NAMES[][STATUS_RESET_CHARS] PROGMEM = STATUS_RESET_NAMES;
static const char UPLOAD_NAMES[][STATUS_UPLOAD_CHARS] PROGMEM = STATUS_UPLOAD_NAMES;
static const char CHECK_NAMES[][STATUS_CHECK_CHARS] PROGMEM = STATUS_CHECK_NAMES;
#ifdef OMNIGEN_ENCODERS
static const char HEADING_NAMES[][STATUS_HEADING_CHARS] PROGMEM = STATUS_HEADING_NAMES;
#endif

void protocol_init(uint8_t cause)
{
    line_init(&rx_line);
    reset_cause = cause;
    store_init(); /* the stored schedule's pointer; its image is checked between ticks */
}

/* A small appender over one reply line (never longer than PROTOCOL_LINE_CHARS, its newline
 * included). What does not fit is dropped and the line marked cut; end_line() then ends it at
 * its last whole field with " cut=1", so the host still reads one line of whole fields. */
typedef struct {
    char buf[PROTOCOL_LINE_CHARS];
    uint8_t n;
    uint8_t cut;
} out_t;
static const char CUT_MARK[] PROGMEM = " cut=1\n";

static void put_c(out_t *o, char c)
{
    if (o->n < sizeof o->buf - 1u) /* the newline's place is kept */
        o->buf[o->n++] = c;
    else
        o->cut = 1;
}

static void put_P(out_t *o, const char *flash)
{
    char c;
    while ((c = (char)pgm_read_byte(flash++)) != '\0')
        put_c(o, c);
}

static void put_s(out_t *o, const char *s)
{
    while (*s)
        put_c(o, *s++);
}

static void end_line(out_t *o)
{
    if (o->cut) {
        /* back to a field's end (a space) where the mark and the newline fit; the prefix's
         * space is always one */
        uint8_t n = (uint8_t)(sizeof o->buf - (sizeof CUT_MARK - 1u));
        while (n > 0 && o->buf[n] != ' ')
            n--;
        o->n = n;
        for (const char *m = CUT_MARK; pgm_read_byte(m) != '\0'; m++)
            o->buf[o->n++] = (char)pgm_read_byte(m);
        return;
    }
    o->buf[o->n++] = '\n';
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

static void put_hex8(out_t *o, uint8_t v)
{
    for (int8_t shift = 4; shift >= 0; shift -= 4) {
        const uint8_t d = (uint8_t)((v >> shift) & 0xfu);
        put_c(o, (char)(d < 10u ? (uint8_t)('0' + d) : (uint8_t)('A' - 10u + d)));
    }
}

static void put_hex16(out_t *o, uint16_t v)
{
    put_hex8(o, (uint8_t)(v >> 8));
    put_hex8(o, (uint8_t)v);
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
    end_line(&o);
    send(&o);
}

/* ---- replies owed, in order ---------------------------------------------------------------- */
static void count(uint8_t code)
{
    uint16_t *counter = code >= LINE_FIRST_REFUSAL ? &refused : code != LINE_OK ? &bad_lines : 0;
    if (counter && *counter != 0xffffu)
        (*counter)++;
}

static void owe(uint8_t code)
{
    owed[owed_n++] = code;
}

static void flush_owed(void)
{
    while (owed_n && owed[0] != OWED_HELD && uart_tx_free() >= PROTOCOL_SHORT_REPLY) {
        reply(owed[0]);
        owed_n--;
        for (uint8_t i = 0; i < owed_n; i++)
            owed[i] = owed[i + 1];
    }
    /* No line is taken while these are owed (protocol_poll), so they stay in order. */
    while (!owed_n && stop_oks && uart_tx_free() >= PROTOCOL_SHORT_REPLY) {
        reply(LINE_OK);
        stop_oks--;
    }
}

/* The waiting command's reply goes into its place. */
static void settle_held(uint8_t code)
{
    for (uint8_t i = 0; i < owed_n; i++)
        if (owed[i] == OWED_HELD) {
            owed[i] = code;
            break;
        }
    held = 0;
}

/* ---- status and version lines ------------------------------------------------------------------ */
/* `status ...` / `tlm ...`: the fields of omnigen.link.protocol.STATUS_FIELDS, in that order. */
static void status_line(out_t *o, const char *prefix_P)
{
    const control_state_t *c = control_state();
    put_P(o, prefix_P);
    field_u32(o, PSTR(" t="), c->ticks);
    put_P(o, PSTR(" mode="));
    put_P(o, MODE_NAMES[c->mode]);
    field_u32(o, PSTR(" s="), c->s_q8 >> 8);
    put_P(o, PSTR("."));
    put_u32(o, ((c->s_q8 & 0xffu) * 10u) >> 8); /* one decimal, truncated */
    const uint8_t crab = c->steer == CONTROL_STEER_CRAB;
    put_P(o, PSTR(" k="));
    put_i32(o, crab ? 0 : c->steer_value);
    put_P(o, PSTR(" phi="));
    put_i32(o, crab ? c->steer_value : 0);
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
    /* which schedule `run` starts, its check and its image CRC (docs/link.md) */
    const uint8_t sst = store_sched_state();
    const uint8_t stored = sst == STORE_SCHED_OK || sst == STORE_SCHED_CHECKING || sst == STORE_SCHED_BAD;
    const uint8_t check = !stored ? control_builtin_status()
                                  : sst == STORE_SCHED_OK ? SCHED_OK
                                  : sst == STORE_SCHED_CHECKING ? SCHED_PENDING : store_sched_code();
    put_P(o, stored ? PSTR(" src=stored sst=") : PSTR(" src=builtin sst="));
    put_P(o, CHECK_NAMES[check]);
    put_P(o, PSTR(" scrc="));
    put_hex16(o, stored ? store_image_crc() : (uint16_t)SCHEDULE_CRC16);
    put_P(o, sst == STORE_SCHED_OLD ? PSTR(" ee=old up=") : PSTR(" ee=ok up="));
    put_P(o, UPLOAD_NAMES[store_upload_state()]);
    field_u32(o, PSTR(" upn="), store_upload_bytes());
    put_P(o, PSTR(" stg="));
    put_P(o, SETTINGS_NAMES[settings_state()]);
    field_u32(o, PSTR(" bat="), battery_mv());
#ifdef OMNIGEN_IMU
    field_u32(o, PSTR(" cl="), control_loop_closed()); /* omnigen.link.protocol.SENSOR_STATUS_FIELDS */
#endif
    end_line(o);
}

#ifdef OMNIGEN_ENCODERS
/* `pose ...`: the fields of omnigen.link.protocol.POSE_FIELDS, in that order. */
static void pose_line(out_t *o)
{
    pose_report_t p;
    pose_read(&p);
    field_u32(o, PSTR("pose t="), p.ticks);
    put_P(o, PSTR(" x="));
    put_i32(o, p.x_mm);
    put_P(o, PSTR(" y="));
    put_i32(o, p.y_mm);
    put_P(o, PSTR(" th="));
    put_i32(o, p.th_cdeg);
    put_P(o, PSTR(" l="));
    put_i32(o, p.left);
    put_P(o, PSTR(" r="));
    put_i32(o, p.right);
    put_P(o, PSTR(" hs="));
    put_P(o, HEADING_NAMES[p.source]);
    end_line(o);
}
#endif

static void version_line(out_t *o)
{
    static const uint8_t plan_hash[SCHED_PLAN_HASH_BYTES] PROGMEM = CONFIG_PLAN_HASH;
    put_P(o, PSTR("version fw=" CONFIG_OMNIGEN_VERSION));
    field_u32(o, PSTR(" tables="), KIN_TABLES_FORMAT);
    field_u32(o, PSTR(" sched="), SCHED_FORMAT_VERSION);
    field_u32(o, PSTR(" config="), CONFIG_FORMAT_VERSION);
    field_u32(o, PSTR(" ee="), STORE_LAYOUT_VERSION);
    field_u32(o, PSTR(" set="), SETTINGS_FORMAT);
    put_P(o, PSTR(" robot=" CONFIG_ROBOT_NAME " sha=" CONFIG_ROBOT_SHA256_PREFIX " id="));
    for (uint8_t i = 0; i < SCHED_PLAN_HASH_BYTES; i++)
        put_hex8(o, pgm_read_byte(&plan_hash[i]));
#ifdef OMNIGEN_ENCODERS
    {
        /* the wheel counts (left, right) now; the pose line has those of its last step */
        int32_t left, right;
        encoders_read(&left, &right);
        put_P(o, PSTR(" enc="));
        put_i32(o, left);
        put_P(o, PSTR(","));
        put_i32(o, right);
        /* the wheel-speed loop's trims (speed.c) off 1, in 0.01 % (truncated): short, the line is long */
        const uint16_t *trim = motor_trims_q14();
        put_P(o, PSTR(" trim="));
        put_i32(o, ((int32_t)trim[0] - (1L << 14)) * 10000 / (1L << 14));
        put_P(o, PSTR(","));
        put_i32(o, ((int32_t)trim[1] - (1L << 14)) * 10000 / (1L << 14));
    }
#endif
#ifdef OMNIGEN_IMU
    /* the gyro's state, until it has a telemetry line of its own */
    put_P(o, PSTR(" imu="));
    put_hex8(o, imu_who_am_i());
    put_P(o, PSTR(","));
    put_hex8(o, imu_flags());
    put_P(o, PSTR(","));
    put_i32(o, imu_gyro_z_raw());
    put_P(o, PSTR(","));
    put_u32(o, imu_reads_ok());
    put_P(o, PSTR(","));
    put_u32(o, imu_reads_failed());
    put_P(o, PSTR(","));
    put_u32(o, twi_bus_resets());
    put_P(o, PSTR(","));
    put_u32(o, imu_bias_ready());
    put_P(o, PSTR(","));
    put_i32(o, imu_bias_q8());
    put_P(o, PSTR(","));
    put_i32(o, imu_heading());
#endif
    end_line(o);
}

/* ---- commands --------------------------------------------------------------------------------- */
static uint8_t prints_a_line(uint8_t kind)
{
    return kind == LINE_CMD_STATUS || kind == LINE_CMD_VERSION || kind == LINE_CMD_SYNC || kind == LINE_CMD_GET;
}

/* What a waiting command needs is there: its line and reply fit the TX ring (and come after
 * every reply owed before it), or the EEPROM queue takes the chunk. */
static uint8_t can_execute(const line_cmd_t *cmd)
{
    if (prints_a_line(cmd->kind))
        return owed[0] == OWED_HELD && uart_tx_free() >= PROTOCOL_MAX_REPLY;
    if (cmd->kind == LINE_CMD_DATA)
        return store_can_take(cmd->data_len);
    return 1;
}

static uint8_t stored_run_active(void)
{
    /* The EEPROM is written while nothing reads it: no run may be in progress, paused or
     * waiting to resume. */
    const uint8_t mode = control_state()->mode;
    return mode == CONTROL_RUN || mode == CONTROL_PAUSE || mode == CONTROL_ABORT;
}

static uint8_t execute(const line_cmd_t *cmd)
{
    out_t o = {.n = 0};
    switch (cmd->kind) {
    case LINE_CMD_DRIVE:
        return control_drive(cmd->kappa_q32, cmd->speed_mm_s);
    case LINE_CMD_CRAB:
        return control_crab(cmd->phi_cdeg, cmd->speed_mm_s);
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
    case LINE_CMD_SYNC:
        put_P(&o, PSTR("sync "));
        put_u32(&o, cmd->offset);
        end_line(&o);
        send(&o);
        return LINE_OK;
    case LINE_CMD_LOAD:
        return stored_run_active() ? LINE_ERR_RUN_ACTIVE : store_begin(cmd);
    case LINE_CMD_DATA:
        return store_chunk(cmd);
    case LINE_CMD_FORGET:
        return stored_run_active() ? LINE_ERR_RUN_ACTIVE : store_forget();
    case LINE_CMD_SET:
        return settings_set(cmd->setting, cmd->value);
    case LINE_CMD_GET: {
        int16_t v = 0;
        const uint8_t code = settings_get(cmd->setting, &v);
        if (code != LINE_OK)
            return code;
        put_P(&o, PSTR("val "));
        put_u32(&o, cmd->setting);
        put_P(&o, PSTR(" "));
        put_i32(&o, v);
        end_line(&o);
        send(&o);
        return LINE_OK;
    }
    case LINE_CMD_DEFAULTS:
        settings_defaults();
        return LINE_OK;
    case LINE_CMD_STAGE:
        return settings_stage(cmd->setting, cmd->value);
    case LINE_CMD_COMMIT:
        return settings_commit();
    case LINE_CMD_TELEMETRY:
        /* ms -> whole ticks, rounded up; a period restarts from now */
        telemetry_ticks = (uint16_t)((cmd->period_ms + (1000u / CONFIG_TICK_HZ) - 1u) / (1000u / CONFIG_TICK_HZ));
        telemetry_count = 0;
#ifdef OMNIGEN_ENCODERS
        pose_due = 0;
#endif
        return LINE_OK;
    default: /* blank line */
        return LINE_OK;
    }
}

/* A realtime stop: everything received before it is gone (the partial line, a complete one
 * not yet parsed, the command waiting, a `data` chunk waiting for EEPROM room among them);
 * replies owed for commands already executed stay, and each `stop` line is owed one `ok`. */
static void flush(void)
{
    line_init(&rx_line);
    line_ready = 0;
    if (held) {
        uint8_t j = 0;
        for (uint8_t i = 0; i < owed_n; i++)
            if (owed[i] != OWED_HELD)
                owed[j++] = owed[i];
        owed_n = j;
        held = 0;
    }
    const uint8_t lines = uart_rx_stop_lines();
    stop_oks = (uint16_t)(stop_oks + lines > 0xffffu ? 0xffffu : stop_oks + lines);
    control_stop();
}

/* Received bytes into the line buffer, up to the end of one line; a stop behind a complete line
 * is taken first, so nothing received before it runs. */
static void take_bytes(void)
{
    while (!line_ready || uart_rx_flush_pending()) {
        uint8_t byte = 0;
        const uint8_t got = uart_rx_pop(&byte);
        if (got == RX_NONE)
            return;
        if (got == RX_FLUSH)
            flush();
        else if (got == RX_LOST)
            line_mark_overrun(&rx_line);
        else if (line_feed(&rx_line, byte))
            line_ready = 1;
    }
}

static uint8_t parse_line(line_cmd_t *cmd)
{
    line_ready = 0;
#ifdef FW_TEST_HOOKS
    /* Test builds only (tests/): `hang` stops the main loop, so the watchdog path can be
     * exercised in simavr. Never in a firmware built by make or omnigen build. */
    if (rx_line.len == 4 && memcmp(rx_line.text, "hang", 4) == 0)
        for (;;) {
        }
#endif
    return line_parse(&rx_line, cmd);
}

uint8_t protocol_poll(void)
{
    take_bytes();
    flush_owed();
    if (held) {
        if (can_execute(&held_cmd)) {
            const uint8_t code = execute(&held_cmd);
            count(code);
            settle_held(code);
            flush_owed();
            return 1;
        }
        /* stop and pause behind a waiting command act at once; their replies wait behind its */
        if (line_ready && owed_n < OWED_MAX && line_is_urgent(&rx_line)) {
            line_cmd_t cmd;
            const uint8_t code = parse_line(&cmd);
            const uint8_t done = code == LINE_OK ? execute(&cmd) : code;
            count(done);
            owe(done);
            return 1;
        }
        return 0;
    }
    if (!line_ready || owed_n >= OWED_MAX || stop_oks)
        return 0;
    uint8_t code = parse_line(&held_cmd);
    if (code == LINE_OK) {
        held = 1;
        owe(OWED_HELD);
        if (!can_execute(&held_cmd))
            return 1; /* it waits; the next calls look again */
        code = execute(&held_cmd);
        settle_held(code);
    } else {
        owe(code);
    }
    count(code);
    flush_owed();
    return 1; /* one line per call: the control tick is never held up for long */
}

uint8_t protocol_has_work(void)
{
    if (uart_rx_flush_pending())
        return 1;
    if (((owed_n && owed[0] != OWED_HELD) || (!owed_n && stop_oks)) && uart_tx_free() >= PROTOCOL_SHORT_REPLY)
        return 1;
    if (held) /* the EEPROM interrupt or the TX interrupt that makes room also wakes the loop */
        return can_execute(&held_cmd) || (line_ready && line_is_urgent(&rx_line));
    return line_ready ? owed_n < OWED_MAX && !stop_oks : uart_rx_pending();
}

void protocol_tick(void)
{
    store_tick(); /* right after the control tick */
    /* Lines first: a `stop` that has arrived never waits behind a telemetry line's formatting. */
    for (uint8_t i = 0; i < OWED_MAX && protocol_poll(); i++) {
    }
#ifdef OMNIGEN_ENCODERS
    if (pose_due && !held && !owed_n && !stop_oks && uart_tx_free() >= POSE_LINE_CHARS) {
        out_t o = {.n = 0};
        pose_line(&o);
        send(&o);
        pose_due = 0;
    }
#endif
    if (telemetry_ticks == 0 || ++telemetry_count < telemetry_ticks)
        return;
    telemetry_count = 0;
#ifdef OMNIGEN_ENCODERS
    pose_due = 1; /* a pose line not yet sent is dropped for this one */
#endif
    /* Whole lines or none, and none while a reply is owed: a period shorter than the link can
     * carry drops telemetry lines, never delays replies. */
    if (held || owed_n || stop_oks || uart_tx_free() < PROTOCOL_LINE_CHARS)
        return;
    out_t o = {.n = 0};
    status_line(&o, PSTR("tlm"));
    send(&o);
}
