/* Host driver of core/swing.c (tests/test_control_swing.py): per stdin line "FULL FREE DEAD_Q16
 * Q16_PER_CDEG STEER_FROM VALUE_FROM STEER_TO VALUE_TO", one output line: the ticks. */
#include <stdio.h>

#include "swing.h"

int main(void)
{
    unsigned full, free_cdeg, sf, st;
    unsigned long dead, per;
    long vf, vt;
    while (scanf("%u %u %lu %lu %u %ld %u %ld", &full, &free_cdeg, &dead, &per, &sf, &vf, &st, &vt) == 8) {
        const swing_params_t p = {(uint8_t)full, (uint16_t)free_cdeg, (uint32_t)dead, (uint16_t)per};
        printf("%u\n", swing_ticks(&p, (uint8_t)sf, (int32_t)vf, (uint8_t)st, (int32_t)vt));
    }
    return 0;
}
