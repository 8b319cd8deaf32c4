/* The receive ring between the UART interrupt and the line parser, hardware-free so the host
 * fuzzes it with the parser (tests/fuzz/). The interrupt pushes every byte; two bytes never
 * enter the ring:
 *   RX_STOP_BYTE   the realtime stop: acted on in the interrupt, and every byte received before
 *                  it is dropped (the partial line and the lines not yet parsed);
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

typedef struct {
    volatile uint8_t buf[RX_SIZE];
    volatile uint8_t lost[RX_SIZE / 8]; /* bit i: bytes were lost just before buf[i] (producer writes) */
    volatile uint8_t head;              /* producer */
    volatile uint8_t pending_loss;      /* producer: a loss not yet attached to a byte */
    volatile uint8_t flush_head;        /* producer: a stop drops everything before this index */
    volatile uint8_t flush_seq;         /* producer: stops so far */
    volatile uint16_t lost_count;       /* producer: bytes lost (saturates) */
    uint8_t tail;                       /* consumer */
    uint8_t flush_seen;                 /* consumer */
    uint8_t loss_told;                  /* consumer: the mark at tail has been reported */
} rx_ring_t;

void rx_init(rx_ring_t *r);
/* Interrupt side: one received byte; hw_lost = the hardware dropped bytes before it. Returns 1
 * when it was the realtime stop (the caller acts on it), else 0. */
uint8_t rx_push(rx_ring_t *r, uint8_t byte, uint8_t hw_lost);
/* Main-loop side: RX_FLUSH once per stop (everything before it is gone: void the partial line),
 * RX_LOST where bytes were lost before the next one, RX_BYTE with *byte, or RX_NONE. */
uint8_t rx_pop(rx_ring_t *r, uint8_t *byte);
uint8_t rx_pending(const rx_ring_t *r);

#endif
