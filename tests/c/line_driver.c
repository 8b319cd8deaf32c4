/* Host driver of firmware/core/line.c (tests/test_line.py, tests/test_soak.py), built with the
 * sanitizers: stdin is fed to the parser byte by byte; argv[1] (optional) lists byte offsets,
 * comma-separated, before which bytes were "lost" (line_mark_overrun). One output line per reply:
 *   code kind straight radius kappa speed period phi offset setting value */
#include "io.h"
#include "line.h"

int main(int argc, char **argv)
{
    static uint8_t in[1 << 20];
    static size_t lost[256];
    const size_t n = io_read_stdin(in, sizeof in);
    size_t nlost = 0, lost_i = 0;
    for (char *p = argc > 1 ? argv[1] : NULL; p && *p && nlost < 256;) {
        lost[nlost++] = strtoul(p, &p, 10);
        if (*p == ',')
            p++;
    }
    line_buf_t b;
    line_init(&b);
    for (size_t i = 0; i < n; i++) {
        while (lost_i < nlost && lost[lost_i] == i) {
            line_mark_overrun(&b);
            lost_i++;
        }
        if (line_feed(&b, in[i])) {
            line_cmd_t c;
            const unsigned code = line_parse(&b, &c);
            printf("%u %u %u %ld %ld %ld %u %ld %u %u %ld\n", code, (unsigned)c.kind, (unsigned)c.straight,
                   (long)c.radius_mm, (long)c.kappa_q32, (long)c.speed_mm_s, (unsigned)c.period_ms,
                   (long)c.phi_cdeg, (unsigned)c.offset, (unsigned)c.setting, (long)c.value);
        }
    }
    return 0;
}
