/* Host driver for firmware/core/gyro_scale.h: lines "PPM HEADING" (HEADING as int32) on stdin;
 * after each, "k scaled". */
#include <stdio.h>

#include "gyro_scale.h"

int main(void)
{
    int ppm;
    long heading;
    while (scanf("%d %ld", &ppm, &heading) == 2) {
        const int32_t k = gyro_scale_q20((int16_t)ppm);
        printf("%ld %ld\n", (long)k, (long)gyro_scaled((uint32_t)(int32_t)heading, k));
    }
    return 0;
}
