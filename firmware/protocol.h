/* The line protocol on USART0 (docs/protocol.md): drains received bytes through the core line
 * parser, executes each command and answers every line with exactly one `ok` or `error:N`;
 * status, version and periodic telemetry lines. Replies never wait: a line is taken only when
 * the TX ring has room for its longest answer. */
#ifndef PROTOCOL_H
#define PROTOCOL_H

#include <stdint.h>

void protocol_init(uint8_t reset_cause);
/* Handle at most one complete line; returns 1 if it consumed input (call again soon). */
uint8_t protocol_poll(void);
/* Something for protocol_poll to do (checked with interrupts off before sleeping). */
uint8_t protocol_has_work(void);
/* After each control tick: telemetry when due. */
void protocol_tick(void);

#endif
