/* USART0 line transport; see uart.h. */
#include "uart.h"

#include <avr/interrupt.h>
#include <avr/pgmspace.h>

#include "control.h"
#include "hw.h"

_Static_assert(UART_TX_SIZE == 256, "TX indices wrap as uint8_t");

static rx_ring_t rx;
static volatile char tx_buf[UART_TX_SIZE];
static volatile uint8_t tx_head, tx_tail;

void uart_init(void)
{
    rx_init(&rx);
    UBRR0H = (uint8_t)(CONFIG_UBRR >> 8);
    UBRR0L = (uint8_t)(CONFIG_UBRR & 0xffu);
    UCSR0A = CONFIG_U2X ? (uint8_t)(1U << U2X0) : 0;
    UCSR0C = (uint8_t)((1U << UCSZ01) | (1U << UCSZ00)); /* 8N1 */
    UCSR0B = (uint8_t)((1U << RXEN0) | (1U << TXEN0) | (1U << RXCIE0));
}

ISR(USART0_RX_vect)
{
    const uint8_t status = UCSR0A;
    uint8_t byte = UDR0;
    if (status & (1U << FE0)) /* a garbled byte: NUL makes its line a bad-byte error */
        byte = 0;
    /* DOR: the hardware dropped bytes before this one. The stop byte and a `stop` line act
     * here, at once. */
    if (rx_push(&rx, byte, (uint8_t)(status & (1U << DOR0))))
        control_estop_isr();
}

uint8_t uart_rx_pop(uint8_t *byte)
{
    return rx_pop(&rx, byte);
}

uint8_t uart_rx_pending(void)
{
    return rx_pending(&rx);
}

uint8_t uart_rx_flush_pending(void)
{
    return rx_flush_pending(&rx);
}

uint8_t uart_rx_stop_lines(void)
{
    return rx_stop_lines(&rx);
}

uint16_t uart_rx_lost(void)
{
    uint16_t n;
    uint8_t sreg = SREG;
    cli();
    n = rx.lost_count;
    SREG = sreg;
    return n;
}

uint16_t uart_tx_free(void)
{
    return (uint16_t)(UART_TX_SIZE - 1u - (uint8_t)(tx_head - tx_tail));
}

static void tx_put(char c)
{
    uint8_t next = (uint8_t)(tx_head + 1u);
    if (next == tx_tail)
        return;
    tx_buf[tx_head] = c;
    tx_head = next;
}

void uart_write(const char *s, uint8_t n)
{
    while (n--)
        tx_put(*s++);
    UCSR0B |= (uint8_t)(1U << UDRIE0);
}

void uart_write_P(const char *flash_str)
{
    char c;
    while ((c = (char)pgm_read_byte(flash_str++)) != '\0')
        tx_put(c);
    UCSR0B |= (uint8_t)(1U << UDRIE0);
}

ISR(USART0_UDRE_vect)
{
    uint8_t tail = tx_tail;
    if (tail == tx_head) {
        UCSR0B &= (uint8_t)~(1U << UDRIE0);
        return;
    }
    UDR0 = tx_buf[tail];
    tx_tail = (uint8_t)(tail + 1u);
}
