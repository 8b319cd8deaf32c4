/* USART0 (PE0 RXD0, PE1 TXD0), 8N1 at CONFIG_BAUD. RX by interrupt into the ring of core/rx.h
 * (loss marks, the realtime stop byte and `stop` lines acted on in the interrupt); TX through a ring emptied by
 * the data-register-empty interrupt: writers never wait, so the control tick is never blocked
 * by the link. */
#ifndef UART_H
#define UART_H

#include <stdint.h>

#include "rx.h"

enum { UART_TX_SIZE = 256 };

void uart_init(void);
/* RX_BYTE with *byte, RX_LOST where bytes were lost before the next one, RX_FLUSH after a
 * realtime stop (everything received before it is gone), RX_NONE. */
uint8_t uart_rx_pop(uint8_t *byte);
uint8_t uart_rx_pending(void);
/* A realtime stop (the byte or a `stop` line) waits for uart_rx_pop: nothing before it runs. */
uint8_t uart_rx_flush_pending(void);
/* After RX_FLUSH: `stop` lines the stops ended (each owed one `ok`). */
uint8_t uart_rx_stop_lines(void);
/* Bytes dropped since reset (saturates). */
uint16_t uart_rx_lost(void);
/* Free space in the TX ring. */
uint16_t uart_tx_free(void);
/* Queue n bytes (RAM / flash); the caller checked uart_tx_free(): bytes that do not fit are
 * dropped, never waited for. */
void uart_write(const char *s, uint8_t n);
void uart_write_P(const char *flash_str);

#endif
