/* Host driver of firmware/core/kin.c with a robot's generated tables (tests/test_tables.py).
 *   kin_host sweep LO HI   kin_lookup for every kappa_q32 in [LO, HI]
 *   kin_host < int32s      kin_lookup for each little-endian int32 on stdin
 * Writes each kin_cmd_t's 12 bytes to stdout. */
#include "io.h"
#include "kin.h"

int main(int argc, char **argv)
{
    static char buf[1 << 20];
    kin_cmd_t c;
    setvbuf(stdout, buf, _IOFBF, sizeof buf);
    if (argc == 4) {
        const long long lo = atoll(argv[2]), hi = atoll(argv[3]);
        for (long long k = lo; k <= hi; k++) {
            kin_lookup((int32_t)k, &c);
            fwrite(&c, sizeof c, 1, stdout);
        }
    } else {
        int32_t k;
        while (fread(&k, sizeof k, 1, stdin) == 1) {
            kin_lookup(k, &c);
            fwrite(&c, sizeof c, 1, stdout);
        }
    }
    return 0;
}
