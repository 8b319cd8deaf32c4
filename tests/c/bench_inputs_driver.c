/* Host check of the benchmark's generated input list, bench_inputs.h (tests/test_bench.py): it
 * compiles with the host's strict flags and holds what the Python side wrote. Prints
 *   COUNT SUM */
#include "io.h"
#include "bench_inputs.h"

int main(void)
{
    long long s = 0;
    for (int i = 0; i < BENCH_INPUTS_COUNT; i++)
        s += bench_kappa_q32[i];
    printf("%d %lld\n", BENCH_INPUTS_COUNT, s);
    return 0;
}
