/* The receive ring; see rx.h. */
#include "rx.h"

#include "line.h"

_Static_assert((RX_SIZE & (RX_SIZE - 1)) == 0 && RX_SIZE <= 128, "indices wrap as uint8_t");

void rx_init(rx_ring_t *r)
{
    r->head = r->tail = 0;
    r->pending_loss = 0;
    r->flush_head = 0;
    r->flush_seq = r->flush_seen = 0;
    r->lost_count = 0;
    r->loss_told = 0;
    r->stop_lines = r->stop_lines_seen = 0;
    rx_match_init(&r->match);
}

/* ---- the `stop`-line matcher: line_feed() + line_parse() narrowed to one answer ------------ */
enum { RX_MATCH_BLANKS = 0, RX_MATCH_STOP = 4, RX_MATCH_SPOILED = 5 };
static const char STOP_LETTERS[4] = {'s', 't', 'o', 'p'};

void rx_match_init(rx_match_t *m)
{
    m->state = RX_MATCH_BLANKS;
    m->len = 0;
    m->cr = 0;
}

uint8_t rx_match_feed(rx_match_t *m, uint8_t byte, uint8_t hw_lost)
{
    if (hw_lost) /* bytes of this line are unknown: line_parse answers error:12 */
        m->state = RX_MATCH_SPOILED;
    if (byte == LINE_CANCEL_BYTE) {
        rx_match_init(m);
        return 0;
    }
    if (byte == '\n') {
        const uint8_t stop = m->state == RX_MATCH_STOP;
        rx_match_init(m);
        return stop;
    }
    if (m->cr) { /* a CR not followed by LF: error:11 */
        m->cr = 0;
        m->state = RX_MATCH_SPOILED;
    }
    if (byte == '\r') {
        m->cr = 1;
        return 0;
    }
    if ((byte < 0x20u && byte != '\t') || byte > 0x7eu || m->len >= LINE_MAX_CHARS) {
        m->state = RX_MATCH_SPOILED; /* error:11, error:10 */
        return 0;
    }
    m->len++;
    const uint8_t blank = byte == ' ' || byte == '\t';
    const uint8_t s = m->state;
    if (s == RX_MATCH_SPOILED || (blank && (s == RX_MATCH_BLANKS || s == RX_MATCH_STOP)))
        return 0;
    /* a letter of "stop" in its place (either case), else the line is something else */
    if (s < RX_MATCH_STOP && (uint8_t)(byte | 0x20u) == (uint8_t)STOP_LETTERS[s])
        m->state = (uint8_t)(s + 1u);
    else
        m->state = RX_MATCH_SPOILED;
    return 0;
}

static void count_loss(rx_ring_t *r)
{
    if (r->lost_count != 0xffffu)
        r->lost_count++;
}

uint8_t rx_push(rx_ring_t *r, uint8_t byte, uint8_t hw_lost)
{
    if (hw_lost) {
        r->pending_loss = 1;
        count_loss(r);
    }
    const uint8_t stop_line = byte != RX_STOP_BYTE && rx_match_feed(&r->match, byte, hw_lost);
    if (byte == RX_STOP_BYTE || stop_line) {
        r->pending_loss = 0; /* what was lost came before the stop: dropped with the rest */
        r->flush_head = r->head; /* before flush_seq: the consumer reads them in the other order */
        if (stop_line)
            r->stop_lines++;
        else
            rx_match_init(&r->match); /* a line starts after the stop byte */
        r->flush_seq++;
        return stop_line ? RX_PUSH_STOP_LINE : RX_PUSH_STOP_BYTE;
    }
    const uint8_t head = r->head;
    const uint8_t next = (uint8_t)((head + 1u) & (RX_SIZE - 1u));
    if (next == r->tail) { /* full: this byte is lost, and marked on the next one stored */
        r->pending_loss = 1;
        count_loss(r);
        return 0;
    }
    r->buf[head] = byte;
    const uint8_t bit = (uint8_t)(1u << (head & 7u));
    if (r->pending_loss)
        r->lost[head >> 3] |= bit;
    else
        r->lost[head >> 3] &= (uint8_t)~bit;
    r->pending_loss = 0;
    r->head = next; /* last: the byte and its mark are in place when the consumer sees it */
    return 0;
}

uint8_t rx_pop(rx_ring_t *r, uint8_t *byte)
{
    const uint8_t seq = r->flush_seq;
    if (seq != r->flush_seen) {
        r->flush_seen = seq;
        r->tail = r->flush_head;
        r->loss_told = 0;
        return RX_FLUSH;
    }
    const uint8_t tail = r->tail;
    if (tail == r->head)
        return RX_NONE;
    if (!r->loss_told && (r->lost[tail >> 3] & (1u << (tail & 7u)))) {
        r->loss_told = 1;
        return RX_LOST;
    }
    *byte = r->buf[tail];
    r->loss_told = 0;
    r->tail = (uint8_t)((tail + 1u) & (RX_SIZE - 1u));
    return RX_BYTE;
}

uint8_t rx_pending(const rx_ring_t *r)
{
    return r->tail != r->head || r->flush_seq != r->flush_seen;
}

uint8_t rx_flush_pending(const rx_ring_t *r)
{
    return r->flush_seq != r->flush_seen;
}

uint8_t rx_stop_lines(rx_ring_t *r)
{
    const uint8_t n = (uint8_t)(r->stop_lines - r->stop_lines_seen);
    r->stop_lines_seen = (uint8_t)(r->stop_lines_seen + n);
    return n;
}
