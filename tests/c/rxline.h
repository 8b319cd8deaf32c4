/* The receive path of the firmware on the host: bytes through the interrupt's ring (core/rx.c,
 * with its loss marks and the realtime stop byte) into the line parser (core/line.c), the main
 * loop reading the ring only now and then, so the ring overflows as it does on a real link.
 * Shared by the libFuzzer target (tests/fuzz/fuzz_line.c) and the host driver the tests run
 * (tests/c/rxline_driver.c): one check, two runners.
 *
 * Input: data[0] = how many bytes arrive between two visits of the main loop (1..64), data[1] =
 * how many ring entries one visit takes at most (1..64), data[2] = a hardware-overrun pattern
 * (0: none), then the bytes on the wire. The check, for every line the parser completes:
 *   - when any byte of it was lost on the way (or the newline before it, which merged two lines),
 *     its reply is a line-kind error (10..19): it executes nothing, whatever the bytes say;
 *   - otherwise its reply and command are those of the same line parsed whole;
 * and the realtime stop drops every byte that came before it and was not yet taken. The
 * interrupt's `stop`-line matcher fires exactly on the wire's lines (from a newline, cancel or
 * stop, no hardware loss in them) that line_parse() parses as `stop`: every one it fires on is
 * checked against the parser, and a `stop` line that reaches the parser whole means it missed
 * one. Each stop line is answered (code 0, kind stop) where the consumer takes its flush. */
#ifndef TESTS_RXLINE_H
#define TESTS_RXLINE_H

#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "line.h"
#include "rx.h"

enum { RXLINE_MAX = 8192 };

typedef void (*rxline_reply_fn)(uint8_t code, const line_cmd_t *cmd, int lost);

typedef struct {
    rx_ring_t ring;
    line_buf_t line;
    size_t idx[RX_SIZE];          /* input index of each ring entry (the ring's shadow) */
    uint8_t dropped[RXLINE_MAX];  /* input byte i never reached the ring, or a loss came before it */
    size_t start;                 /* input index where the line being parsed began: after the last
                                     newline, cancel or stop the parser took */
    size_t last_stop;             /* input index of the last stop byte or stop line pushed */
    size_t wire_start;            /* input index where the wire's current line began */
    int wire_hw_lost;             /* a hardware loss since wire_start */
    size_t replies;
    rxline_reply_fn reply;
    const uint8_t *wire;
} rxline_t;

static int rxline_span_lost(const rxline_t *s, size_t from, size_t to)
{
    for (size_t i = from; i <= to; i++)
        if (s->dropped[i])
            return 1;
    return 0;
}

/* The reference: the line's own bytes from `from` to its newline `to`, parsed whole. */
static uint8_t rxline_reference(const rxline_t *s, size_t from, size_t to, line_cmd_t *cmd)
{
    line_buf_t b;
    line_init(&b);
    for (size_t i = from; i <= to; i++)
        if (line_feed(&b, s->wire[i]))
            return line_parse(&b, cmd);
    abort(); /* the span ends with its newline */
}

static void rxline_take(rxline_t *s, unsigned budget)
{
    while (budget--) {
        uint8_t byte = 0;
        const uint8_t tail = s->ring.tail;
        const uint8_t got = rx_pop(&s->ring, &byte);
        if (got == RX_NONE)
            return;
        if (got == RX_FLUSH) {
            line_init(&s->line);
            s->start = s->last_stop + 1;
            for (uint8_t k = rx_stop_lines(&s->ring); k; k--) {
                line_cmd_t stop;
                memset(&stop, 0, sizeof stop);
                stop.kind = LINE_CMD_STOP;
                s->replies++;
                if (s->reply)
                    s->reply(LINE_OK, &stop, 0);
            }
            continue;
        }
        if (got == RX_LOST) {
            line_mark_overrun(&s->line);
            continue;
        }
        const size_t at = s->idx[tail];
        if (byte == LINE_CANCEL_BYTE) {
            line_feed(&s->line, byte);
            s->start = at + 1;
            continue;
        }
        if (!line_feed(&s->line, byte))
            continue;
        line_cmd_t cmd;
        const uint8_t code = line_parse(&s->line, &cmd);
        const int lost = rxline_span_lost(s, s->start, at);
        if (lost) {
            if (code < LINE_ERR_TOO_LONG || code >= LINE_FIRST_REFUSAL || cmd.kind != LINE_CMD_EMPTY)
                abort(); /* a line that lost a byte was parsed as a command */
        } else {
            line_cmd_t want;
            if (rxline_reference(s, s->start, at, &want) != code || want.kind != cmd.kind)
                abort();
            if (cmd.kind == LINE_CMD_STOP) /* whole from the wire's line start: the matcher missed it */
                abort();
        }
        s->replies++;
        if (s->reply)
            s->reply(code, &cmd, lost);
        s->start = at + 1;
    }
}

static size_t rxline_run(rxline_t *s, const uint8_t *data, size_t size, rxline_reply_fn reply)
{
    memset(s, 0, sizeof *s);
    rx_init(&s->ring);
    line_init(&s->line);
    s->reply = reply;
    if (size < 3)
        return 0;
    const unsigned pace = 1u + (data[0] & 63u), budget = 1u + (data[1] & 63u), hw = data[2];
    s->wire = data + 3;
    const size_t n = size - 3 < RXLINE_MAX ? size - 3 : RXLINE_MAX;
    uint8_t pending = 0; /* a loss not yet attached to an input byte */
    for (size_t i = 0; i < n; i++) {
        const uint8_t byte = s->wire[i];
        const uint8_t hw_lost = hw && (i % 17u) == (hw % 17u) && (hw & 0x80u);
        const uint8_t head = s->ring.head;
        const int full = ((head + 1u) & (RX_SIZE - 1u)) == s->ring.tail;
        if (byte == RX_STOP_BYTE) {
            pending = 0;
            s->dropped[i] = 0;
            s->last_stop = i;
        } else if (full) {
            s->dropped[i] = 1;
        } else {
            s->idx[head] = i;
            s->dropped[i] = (uint8_t)(hw_lost || pending);
            pending = 0;
        }
        if (hw_lost && (byte == RX_STOP_BYTE || full)) /* the loss sits before this byte */
            pending = byte != RX_STOP_BYTE;
        if (hw_lost)
            s->wire_hw_lost = 1;
        const uint8_t pushed = rx_push(&s->ring, byte, hw_lost);
        if (byte == RX_STOP_BYTE ? pushed != RX_PUSH_STOP_BYTE : pushed == RX_PUSH_STOP_BYTE)
            abort();
        if (pushed == RX_PUSH_STOP_LINE) {
            line_cmd_t want;
            if (byte != '\n' || s->wire_hw_lost || rxline_reference(s, s->wire_start, i, &want) != LINE_OK
                || want.kind != LINE_CMD_STOP)
                abort(); /* the matcher fired on a line the parser does not take as `stop` */
            s->dropped[i] = 0;
            pending = 0;
            s->last_stop = i;
        }
        if (byte == '\n' || byte == LINE_CANCEL_BYTE || byte == RX_STOP_BYTE) {
            s->wire_start = i + 1;
            s->wire_hw_lost = 0;
        }
        if ((i + 1) % pace == 0)
            rxline_take(s, budget);
    }
    rxline_take(s, 0xffffu);
    return s->replies;
}

#endif
