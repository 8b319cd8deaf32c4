/* The harness's ADC input (tests/test_harness.py, tests/test_true_robot.py): single
 * conversions, ADLAR off. One line per conversion, "TTTT C R CCC": Timer1 at its start
 * (clk/1024, 64 us a count; 0 at reset), the channel, the reference (A = AVCC, I = internal
 * 2.56 V) and the 10-bit code, all hex.
 *
 * By default every 3.2 ms until 1.2 s, cycling through channel 0 (AVCC), channel 3 (AVCC),
 * channel 0 against the internal reference and channel 5 (AVCC), then "." and the end.
 * With ADC_ON_REQUEST: a conversion against AVCC for each byte '0'..'7' received, forever. */
#include "io.h"

#define REFS_AVCC (1 << REFS0)
#define REFS_INTERNAL ((1 << REFS1) | (1 << REFS0))
#define STEP_COUNTS 50       /* 3.2 ms */
#define END_COUNTS 18750     /* 1.2 s */

static void convert(uint8_t channel, uint8_t refs)
{
    ADMUX = (uint8_t)(refs | channel);
    uint16_t at = TCNT1;
    ADCSRA |= 1 << ADSC;
    while (ADCSRA & (1 << ADSC)) {
    }
    uint16_t code = ADC;
    io_hex(at, 4);
    io_put(' ');
    io_hex(channel, 1);
    io_put(' ');
    io_put(refs == REFS_AVCC ? 'A' : 'I');
    io_put(' ');
    io_hex(code, 3);
    io_put('\n');
}

int main(void)
{
    TCCR1B = (1 << CS12) | (1 << CS10); /* clk/1024, counting from 0 */
    io_uart_init();
    ADCSRA = (1 << ADEN) | (1 << ADPS2) | (1 << ADPS1) | (1 << ADPS0); /* 125 kHz ADC clock */
#ifdef ADC_ON_REQUEST
    UCSR0B |= 1 << RXEN0;
    for (;;) {
        while (!(UCSR0A & (1 << RXC0))) {
        }
        uint8_t c = UDR0;
        if (c >= '0' && c <= '7')
            convert((uint8_t)(c - '0'), REFS_AVCC);
    }
#else
    static const uint8_t CHANNEL[] = {0, 3, 0, 5};
    static const uint8_t REFS[] = {REFS_AVCC, REFS_AVCC, REFS_INTERNAL, REFS_AVCC};
    uint16_t next = STEP_COUNTS;
    for (uint8_t k = 0; next < END_COUNTS; k = (uint8_t)((k + 1) % sizeof CHANNEL)) {
        while (TCNT1 < next) {
        }
        next += STEP_COUNTS;
        convert(CHANNEL[k], REFS[k]);
    }
    io_put('.');
    io_put('\n');
    io_end();
#endif
}
