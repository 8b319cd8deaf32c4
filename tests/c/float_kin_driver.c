/* Host driver of the benchmark's generated float baseline, float_kin.c (tests/test_baseline.py):
 * float_kin_lookup for each kappa_q32 on the command line, one line each:
 *   servo_ocr FL FR RL RR, ratio_q14 left right */
#include "io.h"
#include "kin.h"

void float_kin_lookup(int32_t kappa_q32, kin_cmd_t *out);

int main(int argc, char **argv)
{
    for (int i = 1; i < argc; i++) {
        kin_cmd_t c;
        float_kin_lookup((int32_t)strtol(argv[i], NULL, 10), &c);
        printf("%u %u %u %u %u %u\n", c.servo_ocr[0], c.servo_ocr[1], c.servo_ocr[2],
               c.servo_ocr[3], c.ratio_q14[0], c.ratio_q14[1]);
    }
    return 0;
}
