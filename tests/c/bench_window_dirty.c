/* An ATmega128 program whose window_kin is not a clean probe window (tests/test_bench.py): the
 * argument's load lands between the probe's edges, which omnigen.dev.bench.check_windows must catch.
 * window_empty is clean. Built, never run. */
#include <avr/io.h>
#include <stdint.h>

void kin_lookup(int32_t, void *);
void window_empty(void);
void window_kin(void *o);

volatile int32_t k;

__attribute__((noinline)) void window_empty(void)
{
    PORTD |= 0x80;
    PORTD &= 0x7f;
}

__attribute__((noinline)) void window_kin(void *o)
{
    PORTD |= 0x80;
    kin_lookup(k, o);
    PORTD &= 0x7f;
}

void kin_lookup(int32_t a, void *o)
{
    *(volatile int32_t *)o = a;
}

int main(void)
{
    static int32_t o;
    window_empty();
    window_kin(&o);
    for (;;) {
    }
}
