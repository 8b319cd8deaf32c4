/* Host driver for firmware/core/heading.h (tests/test_heading.py): the first stdin line
 * "YAW_MUL GAIN_MUL DKAPPA_MAX PHI_MUL DPHI_MAX DPHI_STEP KAPPA_LAG MEASURED0", then per line
 * "R MEASURED" (a reset), "U" (the start unknown: anchored cleared) or
 * "S MEASURED STEER VALUE SPEED_Q16 HAS_PLAN PLAN_CDEG APPROACH" (a step), the first line ending in
 * CDEG_MUL;
 * after each, one line "ref crab_ref crab_phi crab_moved dkappa_q32 dphi_cdeg start anchored"
 * (the headings as uint32). */
#include <stdio.h>

#include "heading.h"

int main(void)
{
    long yaw_mul, gain_mul, dk_max, phi_mul, dphi_max, dphi_step, cdeg_mul;
    unsigned lag;
    unsigned long m0;
    if (scanf("%ld %ld %ld %ld %ld %ld %u %lu %ld", &yaw_mul, &gain_mul, &dk_max, &phi_mul, &dphi_max, &dphi_step,
              &lag, &m0, &cdeg_mul) != 9)
        return 2;
    const heading_params_t p = {(int32_t)yaw_mul, (int32_t)gain_mul, (int32_t)dk_max, (int32_t)phi_mul,
                                (int16_t)dphi_max, (uint16_t)dphi_step, (int32_t)cdeg_mul, (uint8_t)lag};
    heading_t h;
    heading_reset(&h, (uint32_t)m0);
    char op[2];
    while (scanf("%1s", op) == 1) {
        unsigned long m;
        if (op[0] == 'U') {
            h.anchored = 0;
        } else if (scanf("%lu", &m) != 1) {
            return 2;
        } else if (op[0] == 'R') {
            heading_reset(&h, (uint32_t)m);
        } else {
            unsigned steer, has_plan;
            long value, speed, plan, approach;
            if (scanf("%u %ld %ld %u %ld %ld", &steer, &value, &speed, &has_plan, &plan, &approach) != 6)
                return 2;
            heading_step(&h, &p, (uint32_t)m, (uint8_t)steer, (int32_t)value, (int32_t)speed, (uint8_t)has_plan,
                         (int32_t)plan, (int32_t)approach);
        }
        printf("%lu %lu %ld %u %ld %d %lu %u\n", (unsigned long)h.ref, (unsigned long)h.crab_ref, (long)h.crab_phi,
               (unsigned)h.crab_moved, (long)h.dkappa_q32, (int)h.dphi_cdeg, (unsigned long)h.start,
               (unsigned)h.anchored);
    }
    return 0;
}
