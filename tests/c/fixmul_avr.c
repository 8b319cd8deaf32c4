/* firmware/core/fixmul.h's AVR assembly in simavr (tests/test_firmware.py): 400 operand pairs,
 * edges then xorshift32 ones, one line each "X R PRODUCT" (8, 4 and 8 hex digits), then ".". */
#include "fixmul.h"
#include "io.h"

static const uint32_t XS[] = {0, 1, 0xffffUL, 0x10000UL, 0x12345678UL, 0x7fffffffUL, 0x80000000UL, 0xffffffffUL};
static const uint16_t RS[] = {0, 1, 0x7fff, 0x8000, 0xffff, 0x4000, 0x1234};

int main(void)
{
    io_uart_init();
    uint32_t s = 2463534242UL; /* xorshift32 */
    for (uint16_t i = 0; i < 400; i++) {
        uint32_t x;
        uint16_t r;
        if (i < 56) {
            x = XS[i % 8];
            r = RS[i / 8];
        } else {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            x = s;
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            r = (uint16_t)s;
        }
        io_hex(x, 8);
        io_put(' ');
        io_hex(r, 4);
        io_put(' ');
        io_hex(fixmul_u32_u16_shr16(x, r), 8);
        io_put('\n');
    }
    io_put('.');
    io_put('\n');
    io_end();
}
