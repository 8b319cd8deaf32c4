/* The receive ring; see rx.h. */
#include "rx.h"

_Static_assert((RX_SIZE & (RX_SIZE - 1)) == 0 && RX_SIZE <= 128, "indices wrap as uint8_t");

void rx_init(rx_ring_t *r)
{
    r->head = r->tail = 0;
    r->pending_loss = 0;
    r->flush_head = 0;
    r->flush_seq = r->flush_seen = 0;
    r->lost_count = 0;
    r->loss_told = 0;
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
    if (byte == RX_STOP_BYTE) {
        r->pending_loss = 0; /* what was lost came before the stop: dropped with the rest */
        r->flush_head = r->head; /* before flush_seq: the consumer reads them in the other order */
        r->flush_seq++;
        return 1;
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
