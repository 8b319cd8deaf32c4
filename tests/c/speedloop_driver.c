/* Host driver for firmware/core/speedloop.h (tests/test_speed_loop.py): the first stdin line
 * "MM_Q24_PER_COUNT MIN_WANT_Q16", then per line "R SIDE" (a side's trim back to 1, as motor.c does
 * on a new gain), "X" (a restart) or
 * "S DRIVING STEP_Q16 RATIO_L RATIO_R DL DR" (a step); after each, one line
 * "changed trim_l trim_r want_l want_r got_l got_r step steady n". */
#include <stdio.h>

#include "speedloop.h"

int main(void)
{
    unsigned long mm_q24, min_want;
    if (scanf("%lu %lu", &mm_q24, &min_want) != 2)
        return 2;
    const speed_params_t p = {(uint32_t)mm_q24, (uint32_t)min_want};
    speed_t s;
    uint16_t trim[2] = {SPEED_TRIM_ONE_Q14, SPEED_TRIM_ONE_Q14};
    speed_restart(&s);
    s.want_q16[0] = s.want_q16[1] = 0;
    s.got[0] = s.got[1] = 0;
    char op[2];
    while (scanf("%1s", op) == 1) {
        unsigned changed = 0;
        if (op[0] == 'R') {
            unsigned side;
            if (scanf("%u", &side) != 1 || side > 1)
                return 2;
            trim[side] = SPEED_TRIM_ONE_Q14;
        } else if (op[0] == 'X') {
            speed_restart(&s);
        } else {
            unsigned driving, rl, rr;
            long step, dl, dr;
            if (scanf("%u %ld %u %u %ld %ld", &driving, &step, &rl, &rr, &dl, &dr) != 6)
                return 2;
            const uint16_t ratio[2] = {(uint16_t)rl, (uint16_t)rr};
            changed = speed_step(&s, &p, trim, (uint8_t)driving, (int32_t)step, ratio, (int32_t)dl, (int32_t)dr);
        }
        printf("%u %u %u %lu %lu %d %d %ld %u %u\n", changed, trim[0], trim[1],
               (unsigned long)s.want_q16[0], (unsigned long)s.want_q16[1], s.got[0], s.got[1], (long)s.step_q16,
               s.steady, s.n);
    }
    return 0;
}
