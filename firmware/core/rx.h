/* The receive ring between the UART interrupt and the line parser, hardware-free so the host
 * fuzzes it with the parser (tests/fuzz/). The interrupt pushes every byte; two bytes never
 * enter the ring:
 *   RX_STOP_BYTE   the realtime stop: acted on in the interrupt, and every byte received before
 *                  it is dropped (the partial line and the lines not yet parsed);
 *   the newline of a `stop` line: the interrupt follows each line from its start (after a
 *                  newline, the cancel byte, the stop byte) with a small matcher that accepts
 *                  exactly the lines line_parse() parses as `stop` (case, blanks, CR LF, the
 *                  length limit; a hardware loss or a bad byte spoils the line), and acts on it
 *                  as on the stop byte: the line and all before it are dropped, and the
 *                  consumer owes it one `ok` (rx_stop_lines);
 * and a loss (ring full, or the hardware's own overrun) is marked on the byte that follows it,
 * so the parser learns of every loss at the place it happened, however many there were before
 * it catches up (a line that lost a byte is never parsed as a command). Single producer (the
 * interrupt), single consumer (the main loop): no locking. */
#ifndef CORE_RX_H
#define CORE_RX_H

#include <stdint.h>

enum { RX_SIZE = 64 };                       /* a power of two, <= 128 */
enum { RX_STOP_BYTE = 0x03 };                /* ETX, Ctrl-C on a terminal */

typedef enum { RX_NONE = 0, RX_BYTE, RX_LOST, RX_FLUSH } rx_pop_t;
/* What rx_push saw: nothing to act on, the stop byte, or the end of a `stop` line. */
typedef enum { RX_PUSH_NONE = 0, RX_PUSH_STOP_BYTE, RX_PUSH_STOP_LINE } rx_push_t;

/* The `stop`-line matcher's state (producer only). */
typedef struct {
    uint8_t state; /* RX_MATCH_*: blanks so far, k letters of "stop", or spoiled */
    uint8_t len;   /* characters the parser would store so far */
    uint8_t cr;    /* the previous byte was CR */
} rx_match_t;

typedef struct {
    volatile uint8_t buf[RX_SIZE];
    volatile uint8_t lost[RX_SIZE / 8]; /* bit i: bytes were lost just before buf[i] (producer writes) */
    volatile uint8_t head;              /* producer */
    volatile uint8_t pending_loss;      /* producer: a loss not yet attached to a byte */
    volatile uint8_t flush_head;        /* producer: a stop drops everything before this index */
    volatile uint8_t flush_seq;         /* producer: stops so far */
    volatile uint16_t lost_count;       /* producer: bytes lost (saturates) */
    volatile uint8_t stop_lines;        /* producer: `stop` lines acted on (wraps) */
    rx_match_t match;                   /* producer */
    uint8_t stop_lines_seen;            /* consumer */
    uint8_t tail;                       /* consumer */
    uint8_t flush_seen;                 /* consumer */
    uint8_t loss_told;                  /* consumer: the mark at tail has been reported */
} rx_ring_t;

void rx_init(rx_ring_t *r);
/* Interrupt side: one received byte; hw_lost = the hardware dropped bytes before it. Returns
 * RX_PUSH_STOP_BYTE or RX_PUSH_STOP_LINE when the caller must stop at once, else RX_PUSH_NONE. */
uint8_t rx_push(rx_ring_t *r, uint8_t byte, uint8_t hw_lost);
/* The matcher alone (rx_push runs it on every byte): feed one wire byte; returns 1 when it
 * ended a line line_parse() parses as `stop`. hw_lost as for rx_push. */
void rx_match_init(rx_match_t *m);
uint8_t rx_match_feed(rx_match_t *m, uint8_t byte, uint8_t hw_lost);
/* Main-loop side: RX_FLUSH once per stop (everything before it is gone: void the partial line),
 * RX_LOST where bytes were lost before the next one, RX_BYTE with *byte, or RX_NONE. */
uint8_t rx_pop(rx_ring_t *r, uint8_t *byte);
uint8_t rx_pending(const rx_ring_t *r);
/* A stop (byte or line) is waiting for rx_pop: nothing received before it may run now. */
uint8_t rx_flush_pending(const rx_ring_t *r);
/* After RX_FLUSH: how many `stop` lines the stops so far ended (each owed one `ok`), and
 * forget them. */
uint8_t rx_stop_lines(rx_ring_t *r);

#endif
