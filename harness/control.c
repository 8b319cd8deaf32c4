/*
 * The control channel (--control, docs/harness.md#control-channel): one command line on
 * stdin, one JSON reply line on stdout. Without --pty the run is driven: the core advances
 * only inside `run`, so a client places every input at an exact cycle (run to it, then act).
 * With --pty the run is paced and the commands act at the cycle they arrive.
 *
 * The trace goes to a memory buffer that `events` drains (a copy goes to --trace FILE).
 */
#define _GNU_SOURCE
#include <math.h>
#include <errno.h>
#include <poll.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <unistd.h>

#include "avr_ioport.h"
#include "sim.h"

#define CONTROL_PROTOCOL 1

struct buf {
    char *data;
    size_t len, cap;
};

static struct {
    struct buf trace;      /* trace text not yet drained by `events` */
    struct buf tx;         /* every byte the firmware sent, from the start */
    struct buf in;         /* command bytes not yet a whole line */
    FILE *trace_copy;
    unsigned notes;        /* NOTE_* seen since the current `run` began */
    int eof;
} C;

static void buf_add(struct buf *b, const void *data, size_t len)
{
    if (b->len + len + 1 > b->cap) {
        size_t cap = b->cap ? b->cap : 4096;
        while (b->len + len + 1 > cap)
            cap *= 2;
        char *p = realloc(b->data, cap);
        if (!p) {
            fprintf(stderr, "omnigen-sim: error: out of memory\n");
            exit(1);
        }
        b->data = p;
        b->cap = cap;
    }
    memcpy(b->data + b->len, data, len);
    b->len += len;
    b->data[b->len] = 0;
}

static ssize_t trace_cookie_write(void *cookie, const char *data, size_t len)
{
    (void)cookie;
    buf_add(&C.trace, data, len);
    return (ssize_t)len;
}

void control_open(const char *trace_copy_path)
{
    cookie_io_functions_t io = {.write = trace_cookie_write};
    H.trace = fopencookie(NULL, "w", io);
    if (!H.trace) {
        fprintf(stderr, "omnigen-sim: error: cannot open the trace buffer\n");
        exit(1);
    }
    if (trace_copy_path) {
        C.trace_copy = fopen(trace_copy_path, "w");
        if (!C.trace_copy) {
            fprintf(stderr, "omnigen-sim: error: cannot write trace '%s'\n", trace_copy_path);
            exit(2);
        }
    }
}

void control_note_tx_byte(uint8_t byte) { buf_add(&C.tx, &byte, 1); }

void control_note(int what) { C.notes |= (unsigned)what; }

/* ---- replies ---------------------------------------------------------------------------- */

static void reply(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
static void reply(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    fputs("{\"ok\":true", stdout);
    if (*fmt)
        fputc(',', stdout);
    vfprintf(stdout, fmt, ap);
    fputs("}\n", stdout);
    fflush(stdout);
    va_end(ap);
}

static void reply_error(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
static void reply_error(const char *fmt, ...)
{
    char msg[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    fputs("{\"ok\":false,\"error\":\"", stdout);
    for (const char *p = msg; *p; p++) {
        if (*p == '"' || *p == '\\')
            fputc('\\', stdout);
        fputc((unsigned char)*p >= 0x20 ? *p : '?', stdout);
    }
    fputs("\"}\n", stdout);
    fflush(stdout);
}

static void put_hex(const uint8_t *bytes, size_t len)
{
    static const char digits[] = "0123456789abcdef";
    for (size_t i = 0; i < len; i++) {
        fputc(digits[bytes[i] >> 4], stdout);
        fputc(digits[bytes[i] & 15], stdout);
    }
}

void control_hello(void)
{
    reply("\"hello\":\"omnigen-sim control\",\"protocol\":%d,\"freq_hz\":%u,\"cycle\":%llu,"
          "\"paced\":%s",
          CONTROL_PROTOCOL, H.freq_hz, (unsigned long long)H.avr->cycle,
          H.pty_mode ? "true" : "false");
}

/* ---- argument parsing -------------------------------------------------------------------- */

static int parse_u64(const char *s, uint64_t *out)
{
    if (!s || !*s)
        return -1;
    char *end;
    errno = 0;
    unsigned long long v = strtoull(s, &end, 10);
    if (*end || errno || *s == '-')
        return -1;
    *out = v;
    return 0;
}

static int hex_value(int c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'a' && c <= 'f')
        return c - 'a' + 10;
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return -1;
}

/* Hex text -> bytes (malloc'd, *len set); NULL when not an even run of hex digits. */
static uint8_t *parse_hex(const char *s, size_t *len)
{
    size_t n = s ? strlen(s) : 0;
    if (n == 0 || n % 2)
        return NULL;
    uint8_t *out = malloc(n / 2);
    for (size_t i = 0; out && i < n / 2; i++) {
        int hi = hex_value((unsigned char)s[2 * i]), lo = hex_value((unsigned char)s[2 * i + 1]);
        if (hi < 0 || lo < 0) {
            free(out);
            return NULL;
        }
        out[i] = (uint8_t)(hi << 4 | lo);
    }
    *len = n / 2;
    return out;
}

/* ---- commands ---------------------------------------------------------------------------- */

static int core_ended(void) { return H.avr->state == cpu_Done || H.avr->state == cpu_Crashed; }

/* run CYCLE|+N [until tx,pwm,reset] */
static void cmd_run(char **arg, int n)
{
    if (H.pty_mode) {
        reply_error("run: the run is paced to real time (--pty): commands act as they arrive");
        return;
    }
    uint64_t target;
    int relative = n >= 1 && arg[0][0] == '+';
    if (n < 1 || parse_u64(arg[0] + relative, &target) != 0) {
        reply_error("run: expected a cycle (absolute) or +N (cycles from now)");
        return;
    }
    if (relative)
        target += H.avr->cycle;
    unsigned until = 0;
    if (n >= 2) {
        if (n != 3 || strcmp(arg[1], "until") != 0) {
            reply_error("run: expected 'run CYCLE [until tx,pwm,reset]'");
            return;
        }
        for (char *w = strtok(arg[2], ","); w; w = strtok(NULL, ",")) {
            if (strcmp(w, "tx") == 0)
                until |= NOTE_TX_LINE;
            else if (strcmp(w, "pwm") == 0)
                until |= NOTE_PWM;
            else if (strcmp(w, "reset") == 0)
                until |= NOTE_RESET;
            else {
                reply_error("run: unknown event '%s' (tx, pwm, reset)", w);
                return;
            }
        }
    }
    const char *stop = "cycle";
    C.notes = 0;
    while (H.avr->cycle < target) {
        if (core_ended()) {
            stop = "core";
            break;
        }
        harness_step();
        if (C.notes & until) {
            stop = (C.notes & until & NOTE_RESET) ? "reset"
                   : (C.notes & until & NOTE_PWM) ? "pwm" : "tx";
            break;
        }
    }
    if (core_ended())
        stop = "core";
    reply("\"cycle\":%llu,\"stop\":\"%s\",\"core\":\"%s\"", (unsigned long long)H.avr->cycle,
          stop, sim_state_name(H.avr->state));
}

static void cmd_uart(char **arg, int n)
{
    size_t len;
    uint8_t *bytes = n == 1 ? parse_hex(arg[0], &len) : NULL;
    if (!bytes) {
        reply_error("uart: expected the bytes as hex digits (an even number, at least 2)");
        return;
    }
    uart_queue(bytes, len, "control");
    free(bytes);
    reply("\"queued\":%zu,\"rx_pending\":%zu", len, uart_pending_bytes());
}

static int parse_level(const char *s)
{
    return s && (strcmp(s, "0") == 0 || strcmp(s, "1") == 0) ? s[0] - '0' : -1;
}

static void cmd_ir(char **arg, int n)
{
    int ch = n == 2 ? ir_lookup(arg[0]) : -1;
    int level = n == 2 ? parse_level(arg[1]) : -1;
    if (ch < 0 || level < 0) {
        reply_error("ir: expected 'ir SENSOR 0|1' (SENSOR: 0..%d or an --ir pin)",
                    H.groups[ROLE_IR].count - 1);
        return;
    }
    struct watched_pin *pin = &H.groups[ROLE_IR].pins[ch];
    trace_printf("{\"t\":%llu,\"ev\":\"ir\",\"ch\":%d,\"pin\":\"%s\",\"level\":%d}\n",
                 (unsigned long long)H.avr->cycle, ch, pin->name, level);
    ir_drive(ch, level);
    reply("\"cycle\":%llu", (unsigned long long)H.avr->cycle);
}

/* pin PXn 0|1: drive any input pin from outside (not kept through a reset; IR pins: `ir`). */
static void cmd_pin(char **arg, int n)
{
    const char *p = n == 2 ? arg[0] : "";
    int level = n == 2 ? parse_level(arg[1]) : -1;
    if (strlen(p) != 3 || (p[0] != 'P' && p[0] != 'p') || p[2] < '0' || p[2] > '7' || level < 0) {
        reply_error("pin: expected 'pin PXn 0|1' (e.g. pin PD2 0)");
        return;
    }
    char port = (char)(p[1] & ~0x20);
    avr_irq_t *irq = avr_io_getirq(H.avr, AVR_IOCTL_IOPORT_GETIRQ(port), p[2] - '0');
    if (!irq) {
        reply_error("pin: %s has no port %c", H.mcu, port);
        return;
    }
    avr_raise_irq(irq, (uint32_t)level);
    reply("\"cycle\":%llu", (unsigned long long)H.avr->cycle);
}

/* gyro Z | gyro X Y Z: the rate (deg/s) the --imu part measures from now on. */
static void cmd_gyro(char **arg, int n)
{
    double dps[3] = {0, 0, 0};
    int ok = imu_present() && (n == 1 || n == 3);
    for (int i = 0; ok && i < n; i++) {
        char *end;
        double v = strtod(arg[i], &end);
        ok = end != arg[i] && *end == 0 && isfinite(v);
        dps[n == 1 ? 2 : i] = v;
    }
    if (!ok) {
        reply_error(imu_present() ? "gyro: expected 'gyro Z' or 'gyro X Y Z' in deg/s (e.g. gyro -12.5)"
                                  : "gyro: no MPU-6050 on the bus (start the harness with --imu ADDR)");
        return;
    }
    imu_set_rate(dps);
    reply("\"cycle\":%llu", (unsigned long long)H.avr->cycle);
}

/* quad PA PB EDGES CYCLES: an encoder's edges spread over the next CYCLES (quad.c). */
static void cmd_quad(char **arg, int n)
{
    char err[320];
    long long pending;
    if (quad_command(arg, n, &pending, err, sizeof err) != 0) {
        reply_error("%s", err);
        return;
    }
    reply("\"cycle\":%llu,\"pending\":%lld", (unsigned long long)H.avr->cycle, pending);
}

static void put_levels(const char *name, enum pin_role role)
{
    struct pin_group *g = &H.groups[role];
    printf(",\"%s\":[", name);
    for (int i = 0; i < g->count; i++)
        printf("%s%d", i ? "," : "", role == ROLE_IR ? g->pins[i].ir_level : g->pins[i].level);
    printf("]");
}

static void cmd_state(void)
{
    printf("{\"ok\":true,\"cycle\":%llu,\"freq_hz\":%u,\"core\":\"%s\",\"pc\":%u,\"motor\":[",
           (unsigned long long)H.avr->cycle, H.freq_hz, sim_state_name(H.avr->state),
           (unsigned)H.avr->pc);
    struct pin_group *m = &H.groups[ROLE_MOTOR];
    for (int i = 0; i < m->count; i++)
        printf("%s{\"pin\":\"%s\",\"level\":%d,\"pwm\":%d}", i ? "," : "", m->pins[i].name,
               m->pins[i].level, pins_pwm_on(&m->pins[i]));
    printf("]");
    put_levels("servo", ROLE_SERVO);
    put_levels("dir", ROLE_DIR);
    put_levels("ir", ROLE_IR);
    printf(",\"rx_pending\":%zu,\"tx_bytes\":%zu}\n", uart_pending_bytes(), C.tx.len);
    fflush(stdout);
}

static void cmd_events(void)
{
    fflush(H.trace);
    fputs("{\"ok\":true,\"events\":[", stdout);
    /* the buffer holds whole JSON lines: join them with commas */
    int first = 1;
    for (char *line = C.trace.data; line && *line;) {
        char *nl = strchr(line, '\n');
        size_t len = nl ? (size_t)(nl - line) : strlen(line);
        if (len) {
            if (!first)
                fputc(',', stdout);
            fwrite(line, 1, len, stdout);
            first = 0;
        }
        line += len + (nl != NULL);
    }
    fputs("]}\n", stdout);
    fflush(stdout);
    if (C.trace_copy && C.trace.len)
        fwrite(C.trace.data, 1, C.trace.len, C.trace_copy);
    C.trace.len = 0;
    if (C.trace.data)
        C.trace.data[0] = 0;
}

static void cmd_tx(char **arg, int n)
{
    uint64_t from = 0;
    if (n > 1 || (n == 1 && parse_u64(arg[0], &from) != 0)) {
        reply_error("tx: expected 'tx [FROM]' (a byte offset into the output)");
        return;
    }
    if (from > C.tx.len)
        from = C.tx.len;
    printf("{\"ok\":true,\"from\":%llu,\"total\":%zu,\"hex\":\"", (unsigned long long)from,
           C.tx.len);
    put_hex((const uint8_t *)C.tx.data + from, C.tx.len - from);
    printf("\"}\n");
    fflush(stdout);
}

static uint8_t *eeprom_or_error(uint32_t *size)
{
    uint8_t *ee = harness_eeprom(size);
    if (!ee)
        reply_error("%s has no EEPROM", H.mcu);
    return ee;
}

static void cmd_ee(char **arg, int n)
{
    uint32_t size;
    uint8_t *ee = eeprom_or_error(&size);
    if (!ee)
        return;
    uint64_t addr = 0, len = size;
    if (n > 2 || (n >= 1 && parse_u64(arg[0], &addr) != 0) ||
        (n == 2 && parse_u64(arg[1], &len) != 0) || addr > size || len > size - addr) {
        reply_error("ee: expected 'ee [ADDR [LEN]]' within the %u-byte EEPROM", size);
        return;
    }
    printf("{\"ok\":true,\"addr\":%llu,\"hex\":\"", (unsigned long long)addr);
    put_hex(ee + addr, (size_t)len);
    printf("\"}\n");
    fflush(stdout);
}

static void cmd_ee_write(char **arg, int n)
{
    uint32_t size;
    uint8_t *ee = eeprom_or_error(&size);
    if (!ee)
        return;
    uint64_t addr;
    size_t len = 0;
    uint8_t *bytes = n == 2 && parse_u64(arg[0], &addr) == 0 ? parse_hex(arg[1], &len) : NULL;
    if (!bytes || addr > size || len > size - addr) {
        free(bytes);
        reply_error("ee_write: expected 'ee_write ADDR HEX' within the %u-byte EEPROM", size);
        return;
    }
    memcpy(ee + addr, bytes, len);
    eeprom_time_poked((uint32_t)addr, (uint32_t)len);
    free(bytes);
    reply("\"written\":%zu", len);
}

/* Executes one command line; returns 1 after `quit`. */
static int execute(char *line)
{
    char *arg[8];
    int n = 0;
    for (char *w = strtok(line, " \t\r"); w; w = strtok(NULL, " \t\r")) {
        if (n == 8) {
            reply_error("too many words");
            return 0;
        }
        arg[n++] = w;
    }
    if (n == 0)
        return 0; /* blank line: nothing, no reply */
    const char *cmd = arg[0];
    char **rest = arg + 1;
    int nrest = n - 1;
    if (strcmp(cmd, "run") == 0)
        cmd_run(rest, nrest);
    else if (strcmp(cmd, "uart") == 0)
        cmd_uart(rest, nrest);
    else if (nrest && (strcmp(cmd, "reset") == 0 || strcmp(cmd, "power") == 0 || strcmp(cmd, "state") == 0 ||
                       strcmp(cmd, "events") == 0 || strcmp(cmd, "quit") == 0))
        reply_error("%s takes no arguments", cmd); /* `quit now` is not taken for a quit */
    else if (strcmp(cmd, "reset") == 0 || strcmp(cmd, "power") == 0) {
        int power = cmd[0] == 'p';
        harness_reset(power ? "power" : "control", power);
        reply("\"cycle\":%llu", (unsigned long long)H.avr->cycle);
    } else if (strcmp(cmd, "ir") == 0)
        cmd_ir(rest, nrest);
    else if (strcmp(cmd, "pin") == 0)
        cmd_pin(rest, nrest);
    else if (strcmp(cmd, "gyro") == 0)
        cmd_gyro(rest, nrest);
    else if (strcmp(cmd, "quad") == 0)
        cmd_quad(rest, nrest);
    else if (strcmp(cmd, "state") == 0)
        cmd_state();
    else if (strcmp(cmd, "events") == 0)
        cmd_events();
    else if (strcmp(cmd, "tx") == 0)
        cmd_tx(rest, nrest);
    else if (strcmp(cmd, "ee") == 0)
        cmd_ee(rest, nrest);
    else if (strcmp(cmd, "ee_write") == 0)
        cmd_ee_write(rest, nrest);
    else if (strcmp(cmd, "quit") == 0) {
        reply("\"cycle\":%llu", (unsigned long long)H.avr->cycle);
        return 1;
    } else
        reply_error("unknown command '%s' (run, uart, reset, power, ir, pin, gyro, quad, state, events, tx, "
                    "ee, ee_write, quit)",
                    cmd);
    return 0;
}

/* Executes every whole line in the input buffer; returns 1 after `quit`. */
static int execute_lines(void)
{
    size_t done = 0;
    int quit = 0;
    while (!quit && done < C.in.len) {
        char *start = C.in.data + done;
        char *nl = memchr(start, '\n', C.in.len - done);
        if (!nl)
            break;
        *nl = 0;
        done = (size_t)(nl - C.in.data) + 1;
        quit = execute(start);
    }
    memmove(C.in.data, C.in.data + done, C.in.len - done);
    C.in.len -= done;
    return quit;
}

/* Reads what stdin has (blocking: wait for it); returns 0 at EOF or on an error. */
static int read_input(int blocking)
{
    if (!blocking) {
        struct pollfd pfd = {.fd = STDIN_FILENO, .events = POLLIN};
        if (poll(&pfd, 1, 0) <= 0)
            return 1;
    }
    char chunk[4096];
    ssize_t got;
    do
        got = read(STDIN_FILENO, chunk, sizeof chunk);
    while (got < 0 && errno == EINTR);
    if (got <= 0)
        return 0;
    buf_add(&C.in, chunk, (size_t)got);
    return 1;
}

const char *control_serve(void)
{
    for (;;) {
        if (execute_lines())
            return "quit";
        if (!read_input(1))
            return "eof";
    }
}

void control_poll(void)
{
    if (C.eof)
        return;
    if (!read_input(0)) {
        C.eof = 1;
        H.quit_requested = 1; /* the client went away: end the run as a signal would */
        return;
    }
    if (execute_lines())
        H.quit_requested = 1;
}

void control_finish(void)
{
    if (!C.trace_copy)
        return;
    fflush(H.trace);
    fwrite(C.trace.data ? C.trace.data : "", 1, C.trace.len, C.trace_copy);
    fclose(C.trace_copy);
    C.trace_copy = NULL;
}
