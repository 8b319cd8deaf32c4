/* kin_lookup on the ATmega128 (the assembly path, hardware multiply) in simavr (tests/test_tables.py):
 * for each curvature of inputs.h (written by the test), one line of 24 hex digits, the four
 * servo OCRs and the two speed ratios; then "c" WORST MEAN EMPTY, the cycles of one lookup
 * (Timer1 at the CPU clock) and of the same timer reads around nothing, 4 hex digits each. */
#include <avr/pgmspace.h>

#include "inputs.h"
#include "io.h"
#include "kin.h"

int main(void)
{
    io_uart_init();
    TCCR1A = 0;
    TCCR1B = 1 << CS10; /* CPU clock */
    uint16_t max = 0;
    uint32_t sum = 0;
    for (uint16_t i = 0; i < N_INPUTS; i++) {
        const int32_t k = (int32_t)pgm_read_dword(&inputs[i]);
        kin_cmd_t c;
        const uint16_t t0 = TCNT1;
        kin_lookup(k, &c);
        const uint16_t dt = (uint16_t)(TCNT1 - t0);
        if (dt > max)
            max = dt;
        sum += dt;
        for (uint8_t j = 0; j < 4; j++)
            io_hex(c.servo_ocr[j], 4);
        io_hex(c.ratio_q14[0], 4);
        io_hex(c.ratio_q14[1], 4);
        io_put('\n');
    }
    /* the same timer reads around nothing: the measuring overhead */
    const uint16_t t0 = TCNT1;
    __asm__ volatile("" ::: "memory");
    const uint16_t empty = (uint16_t)(TCNT1 - t0);
    io_put('c');
    io_hex(max, 4);
    io_hex((uint16_t)(sum / N_INPUTS), 4);
    io_hex(empty, 4);
    io_put('\n');
    io_end();
}
