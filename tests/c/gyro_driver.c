/* Host driver for firmware/core/gyro.h: "SIGN [BAND_Q8]" on the first line (the rest band,
 * default: any sample), then one sample a line, "RAW"
 * (moving: gyro_est_step) or "RAW r" (at a stop: gyro_est_step then gyro_est_rest); after each,
 * "n bias_q8 heading frac" (the heading read as int32). */
#include <stdio.h>
#include <stdlib.h>

#include "gyro.h"

int main(void)
{
    int sign, raw;
    long band = 2147483647L;
    char line[64], rest;
    gyro_est_t g;
    gyro_est_reset(&g);
    if (!fgets(line, sizeof line, stdin) || sscanf(line, "%d %ld", &sign, &band) < 1)
        return 2;
    while (fgets(line, sizeof line, stdin)) {
        const int got = sscanf(line, "%d %c", &raw, &rest);
        if (got < 1)
            return 2;
        gyro_est_step(&g, (int16_t)raw, (int8_t)sign);
        if (got == 2 && rest == 'r')
            gyro_est_rest(&g, (int16_t)raw, (int32_t)band);
        printf("%u %ld %ld %ld\n", (unsigned)g.n, (long)g.bias_q8, (long)(int32_t)g.heading, (long)g.frac);
    }
    return 0;
}
