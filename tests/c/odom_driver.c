/* Host driver for firmware/core/odom.h: one command a line on stdin, one answer line each.
 *   step DSUM GAIN DTH DIR  -> "x_q16 y_q16 th x_mm y_mm th_cdeg" (uint32 state as unsigned)
 *   sin A                   -> "sin cos" of the binary angle A
 *   gain MM RL RR           -> odom_gain_q24
 *   gyro DH BAM             -> odom_gyro_dth
 *   enc DL DR BAM           -> odom_encoder_dth
 *   crab PHI                -> odom_crab_dir
 *   reset                   -> "0 0 0 0 0 0" */
#include <inttypes.h>
#include <stdio.h>
#include <string.h>

#include "odom.h"

int main(void)
{
    char line[256], word[16];
    odom_pose_t p;
    odom_reset(&p);
    while (fgets(line, sizeof line, stdin)) {
        long long a = 0, b = 0, c = 0, d = 0;
        const int n = sscanf(line, "%15s %lld %lld %lld %lld", word, &a, &b, &c, &d);
        if (n < 1)
            continue; /* a blank line */
        if (!strcmp(word, "step") && n == 5) {
            odom_step(&p, (int32_t)a, (uint32_t)b, (int32_t)c, (uint32_t)d);
        } else if (!strcmp(word, "reset")) {
            odom_reset(&p);
        } else if (!strcmp(word, "sin") && n == 2) {
            printf("%" PRId32 " %" PRId32 "\n", odom_sin_q15((uint32_t)a), odom_cos_q15((uint32_t)a));
            continue;
        } else if (!strcmp(word, "gain") && n == 4) {
            printf("%" PRIu32 "\n", odom_gain_q24((uint32_t)a, (uint16_t)b, (uint16_t)c));
            continue;
        } else if (!strcmp(word, "gyro") && n == 3) {
            printf("%" PRId32 "\n", odom_gyro_dth((int32_t)a, (uint32_t)b));
            continue;
        } else if (!strcmp(word, "enc") && n == 4) {
            printf("%" PRId32 "\n", odom_encoder_dth((int32_t)a, (int32_t)b, (uint32_t)c));
            continue;
        } else if (!strcmp(word, "crab") && n == 2) {
            printf("%" PRIu32 "\n", odom_crab_dir((int32_t)a));
            continue;
        } else {
            return 2;
        }
        printf("%" PRIu32 " %" PRIu32 " %" PRIu32 " %" PRId32 " %" PRId32 " %" PRId32 "\n", p.x_q16, p.y_q16, p.th,
               odom_mm(p.x_q16), odom_mm(p.y_q16), odom_cdeg(p.th));
    }
    return 0;
}
