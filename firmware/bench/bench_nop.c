/* An empty callee with kin_lookup's signature: times the call and return by themselves. */
#include "bench.h"

void bench_nop(int32_t kappa_q32, kin_cmd_t *out)
{
    (void)kappa_q32;
    (void)out;
}
