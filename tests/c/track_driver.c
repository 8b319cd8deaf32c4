/* Host driver for firmware/core/track.h (tests/test_track.py): the first stdin line
 * "TRACK_MUL E_MAX APPROACH_MUL Y_MAX_Q16", then per line "R" (a reset) or
 * "S CRAB E DS_Q16" (a step); after each, one line "y_q16 approach". */
#include <stdio.h>

#include "track.h"

int main(void)
{
    long track_mul, e_max, approach_mul, y_max;
    if (scanf("%ld %ld %ld %ld", &track_mul, &e_max, &approach_mul, &y_max) != 4)
        return 2;
    const track_params_t p = {(int32_t)track_mul, (int32_t)e_max, (int32_t)approach_mul, (int32_t)y_max};
    track_t t;
    track_reset(&t);
    char op[2];
    while (scanf("%1s", op) == 1) {
        if (op[0] == 'R') {
            track_reset(&t);
        } else {
            unsigned crab;
            long e, ds;
            if (scanf("%u %ld %ld", &crab, &e, &ds) != 3)
                return 2;
            track_step(&t, &p, (uint8_t)crab, (int32_t)e, (int32_t)ds);
        }
        printf("%ld %ld\n", (long)t.y_q16, (long)track_approach(&t, &p));
    }
    return 0;
}
