/* USART0 line transport; see uart.h. */
#include "uart.h"

#include <avr/interrupt.h>
#include <avr/pgmspace.h>

#include "hw.h"

_Static_assert(UART_TX_SIZE == 256, "TX indices wrap as uint8_t");
_Static_assert((UART_RX_SIZE & (UART_RX_SIZE - 1)) == 0 && UART_RX_SIZE <= 128, "RX ring is a power of two");

static volatile uint8_t rx_buf[UART_RX_SIZE];
static volatile uint8_t rx_head, rx_tail;
static volatile uint8_t rx_lost_flag, rx_lost_at; /* bytes lost just before index rx_lost_at */
static volatile uint16_t rx_lost_count;
static volatile char tx_buf[UART_TX_SIZE];
static volatile uint8_t tx_head, tx_tail;

void uart_init(void)
{
    UBRR0H = (uint8_t)(CONFIG_UBRR >> 8);
    UBRR0L = (uint8_t)(CONFIG_UBRR & 0xffu);
    UCSR0A = CONFIG_U2X ? (uint8_t)(1U << U2X0) : 0;
    UCSR0C = (uint8_t)((1U << UCSZ01) | (1U << UCSZ00)); /* 8N1 */
    UCSR0B = (uint8_t)((1U << RXEN0) | (1U << TXEN0) | (1U << RXCIE0));
}

static void rx_mark_lost(void)
{
    if (!rx_lost_flag) {
        rx_lost_flag = 1;
        rx_lost_at = rx_head;
    }
    if (rx_lost_count != 0xffffu)
        rx_lost_count++;
}

ISR(USART0_RX_vect)
{
    uint8_t status = UCSR0A;
    uint8_t byte = UDR0;
    if (status & (1U << DOR0)) /* the hardware dropped bytes before this one */
        rx_mark_lost();
    if (status & (1U << FE0)) /* a garbled byte: NUL makes its line a bad-byte error */
        byte = 0;
    uint8_t next = (uint8_t)((rx_head + 1u) & (UART_RX_SIZE - 1u));
    if (next == rx_tail) {
        rx_mark_lost();
        return;
    }
    rx_buf[rx_head] = byte;
    rx_head = next;
}

uint8_t uart_rx_pop(uint8_t *byte)
{
    uint8_t tail = rx_tail;
    if (rx_lost_flag && tail == rx_lost_at) {
        rx_lost_flag = 0;
        return UART_RX_LOST;
    }
    if (tail == rx_head)
        return UART_RX_NONE;
    *byte = rx_buf[tail];
    rx_tail = (uint8_t)((tail + 1u) & (UART_RX_SIZE - 1u));
    return UART_RX_BYTE;
}

uint8_t uart_rx_pending(void)
{
    return rx_tail != rx_head || rx_lost_flag;
}

uint16_t uart_rx_lost(void)
{
    uint16_t n;
    uint8_t sreg = SREG;
    cli();
    n = rx_lost_count;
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
