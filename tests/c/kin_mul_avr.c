/* kin_lookup's rounded product (KIN_MUL_ROUND, the assembly text inside it) against the C
 * expression, in simavr (tests/test_tables.py): every int16 d times 18 fractions. One line:
 *   "m" BAD(8 hex) FIRST_D(4) FIRST_F(4) PAIRS>>16(4) */
#include "io.h"
#include "kin.c" /* for its KIN_MUL_ROUND, the product inside kin_lookup's assembly */

static volatile int32_t sink;

/* The same instruction text, on registers the compiler picks within the macro's constraints. */
static __attribute__((noinline)) int16_t mul_asm(int16_t d, uint16_t f)
{
    int16_t p;
    uint8_t t;
    __asm__(KIN_MUL_ROUND("%A[d]", "%B[d]", "%A[f]", "%B[f]", "%[t]", "%A[p]", "%B[p]") "clr r1"
            : [p] "=&r"(p), [t] "=&r"(t), [d] "+a"(d)
            : [f] "a"(f)
            : "r0");
    return p;
}

int main(void)
{
    static const uint16_t fs[] = {0,      1,      2,      0x7f,   0x80,   0xff,   0x100, 0x7fff, 0x8000,
                                  0x8001, 0xaaaa, 0x5555, 0xfeff, 0xff00, 0xfffe, 0xffff, 12345, 54321};
    io_uart_init();
    uint16_t first_d = 0, first_f = 0;
    uint32_t bad = 0, pairs = 0;
    int16_t d = -32768;
    do {
        for (uint8_t j = 0; j < sizeof fs / sizeof fs[0]; j++) {
            const uint16_t f = fs[j];
            const int16_t want = (int16_t)(((int32_t)d * (int32_t)f + INT32_C(0x8000)) >> 16);
            if (mul_asm(d, f) != want && bad++ == 0) {
                first_d = (uint16_t)d;
                first_f = f;
            }
            pairs++;
        }
    } while (d++ != 32767);
    sink = (int32_t)pairs;
    io_put('m');
    io_hex(bad, 8);
    io_hex(first_d, 4);
    io_hex(first_f, 4);
    io_hex(pairs >> 16, 4);
    io_put('\n');
    io_end();
}
