/* The receive interrupt's `stop`-line matcher (core/rx.c, rx_match_feed) against the parser
 * (core/line.c) it must agree with, on the host (tests/test_rx.py):
 *   - exhaustively: every line of up to EXHAUSTIVE_LEN bytes over an alphabet of the bytes that
 *     matter (the letters of `stop` in both cases, blanks, CR, another letter, a bad byte, the
 *     cancel byte), terminated by LF;
 *   - every padding of `stop` with blanks around it to lengths beyond the 64-character limit;
 *   - a stream of seeded random bytes (argv[1] = seed, argv[2] = bytes), a hardware loss on
 *     some, fed without a break: at every newline the matcher fires iff the line since the last
 *     newline or cancel (with no loss in it) parses as `stop`.
 * Aborts on the first disagreement; prints "lines N stops M" per part. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "line.h"
#include "rx.h"

enum { EXHAUSTIVE_LEN = 6 };
static const uint8_t ALPHABET[] = {'s', 'S', 't', 'T', 'o', 'O', 'p', 'P', ' ', '\t', '\r', 'x', 0x01, LINE_CANCEL_BYTE};
enum { NA = sizeof ALPHABET };

static unsigned long lines, stops;

/* The parser's verdict on one wire line (bytes then LF), from a fresh line. */
static int parses_as_stop(const uint8_t *b, size_t n)
{
    line_buf_t lb;
    line_cmd_t cmd;
    line_init(&lb);
    for (size_t i = 0; i < n; i++)
        if (line_feed(&lb, b[i]))
            abort(); /* no LF inside */
    if (!line_feed(&lb, '\n'))
        abort();
    return line_parse(&lb, &cmd) == LINE_OK && cmd.kind == LINE_CMD_STOP;
}

static void check_line(const uint8_t *b, size_t n)
{
    rx_match_t m;
    rx_match_init(&m);
    for (size_t i = 0; i < n; i++)
        if (rx_match_feed(&m, b[i], 0))
            abort(); /* fires only on a newline */
    const int fired = rx_match_feed(&m, '\n', 0);
    const int want = parses_as_stop(b, n);
    if (fired != want) {
        fprintf(stderr, "disagree (matcher %d, parser %d) on:", fired, want);
        for (size_t i = 0; i < n; i++)
            fprintf(stderr, " %02x", b[i]);
        fprintf(stderr, "\n");
        abort();
    }
    lines++;
    stops += (unsigned long)want;
}

static void exhaustive(void)
{
    uint8_t b[EXHAUSTIVE_LEN];
    unsigned idx[EXHAUSTIVE_LEN];
    for (size_t len = 0; len <= EXHAUSTIVE_LEN; len++) {
        memset(idx, 0, sizeof idx);
        for (;;) {
            for (size_t i = 0; i < len; i++)
                b[i] = ALPHABET[idx[i]];
            check_line(b, len);
            size_t k = 0;
            while (k < len && ++idx[k] == NA)
                idx[k++] = 0;
            if (k == len)
                break;
        }
    }
    printf("exhaustive lines %lu stops %lu\n", lines, stops);
}

static void padded(void)
{
    uint8_t b[80];
    lines = stops = 0;
    for (size_t lead = 0; lead < 72; lead++)
        for (size_t trail = 0; lead + 4 + trail < sizeof b; trail++) {
            size_t n = 0;
            for (size_t i = 0; i < lead; i++)
                b[n++] = (i & 1) ? '\t' : ' ';
            memcpy(b + n, "sToP", 4);
            n += 4;
            for (size_t i = 0; i < trail; i++)
                b[n++] = ' ';
            check_line(b, n);
            /* the same with CR LF */
            b[n] = '\r';
            check_line(b, n + 1);
        }
    printf("padded lines %lu stops %lu\n", lines, stops);
}

/* xorshift32: the stream is a function of the seed alone */
static uint32_t rng_state;
static uint32_t rng(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 17;
    rng_state ^= rng_state << 5;
    return rng_state;
}

static void stream(uint32_t seed, unsigned long n)
{
    static const char *const PIECES[] = {"stop", "STOP", " ", "\t", "\r", "\n", "s", "top", "x", "stop\n", "  stop  \r\n"};
    rx_match_t m;
    line_buf_t lb;
    line_cmd_t cmd;
    int lost = 0;
    rng_state = seed ? seed : 1u;
    rx_match_init(&m);
    line_init(&lb);
    lines = stops = 0;
    for (unsigned long i = 0; i < n;) {
        uint8_t piece[16];
        size_t len;
        const uint32_t r = rng();
        if ((r & 3u) == 0) { /* any byte but the stop byte (the ring handles that one) */
            piece[0] = (uint8_t)(r >> 8);
            if (piece[0] == RX_STOP_BYTE)
                piece[0] = '\n';
            len = 1;
        } else {
            const char *p = PIECES[(r >> 8) % (sizeof PIECES / sizeof PIECES[0])];
            len = strlen(p);
            memcpy(piece, p, len);
        }
        for (size_t k = 0; k < len; k++, i++) {
            const uint8_t byte = piece[k];
            const uint8_t hw_lost = (rng() % 97u) == 0;
            if (hw_lost) { /* the parser learns of it as the ring tells it: before this byte */
                line_mark_overrun(&lb);
                lost = 1;
            }
            const uint8_t fired = rx_match_feed(&m, byte, hw_lost);
            if (byte == LINE_CANCEL_BYTE)
                lost = 0;
            if (!line_feed(&lb, byte)) {
                if (fired)
                    abort();
                continue;
            }
            const int want = line_parse(&lb, &cmd) == LINE_OK && cmd.kind == LINE_CMD_STOP;
            if (want && lost)
                abort(); /* the parser never takes a line that lost bytes */
            if (fired != want)
                abort();
            lines++;
            stops += (unsigned long)want;
            lost = 0;
        }
    }
    printf("stream lines %lu stops %lu\n", lines, stops);
}

int main(int argc, char **argv)
{
    exhaustive();
    padded();
    stream(argc > 1 ? (uint32_t)strtoul(argv[1], 0, 10) : 1u, argc > 2 ? strtoul(argv[2], 0, 10) : 1000000ul);
    return 0;
}
