/* JSON-lines trace output (format in docs/harness.md). */
#include <ctype.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>

#include "sim.h"

#define TRACE_BUFFER_BYTES (1 << 20)
#define MAX_LOG_EVENTS 200

static char *trace_buffer;

void trace_open(const char *path)
{
    if (!path || strcmp(path, "-") == 0) {
        H.trace = stdout;
    } else {
        H.trace = fopen(path, "w");
        if (!H.trace) {
            fprintf(stderr, "omnigen-sim: error: cannot write trace '%s'\n", path);
            exit(2);
        }
    }
    trace_buffer = malloc(TRACE_BUFFER_BYTES);
    if (trace_buffer)
        setvbuf(H.trace, trace_buffer, _IOFBF, TRACE_BUFFER_BYTES);
}

void trace_close(void)
{
    if (!H.trace)
        return;
    if (H.trace == stdout)
        fflush(stdout);
    else
        fclose(H.trace);
    H.trace = NULL;
}

void trace_printf(const char *fmt, ...)
{
    if (!H.trace)
        return;
    va_list ap;
    va_start(ap, fmt);
    vfprintf(H.trace, fmt, ap);
    va_end(ap);
}

/* Bytes as a JSON string, one code point per byte (latin-1), so Python's
 * s.encode("latin-1") gives back the exact bytes. */
void trace_json_bytes(const uint8_t *bytes, size_t len)
{
    if (!H.trace)
        return;
    FILE *f = H.trace;
    putc('"', f);
    for (size_t i = 0; i < len; i++) {
        uint8_t b = bytes[i];
        if (b == '"' || b == '\\') {
            putc('\\', f);
            putc(b, f);
        } else if (b < 0x20 || b >= 0x7f) {
            fprintf(f, "\\u%04x", b);
        } else {
            putc(b, f);
        }
    }
    putc('"', f);
}

/* simavr's errors become trace events (they say why a run went wrong). Its warnings are
 * left out: 1.6 warns about every OCR write made before the timer mode is set. */
static void trace_logger(avr_t *avr, const int level, const char *format, va_list ap)
{
    if (level != LOG_ERROR)
        return;
    if (H.log_events >= MAX_LOG_EVENTS) {
        H.log_dropped++;
        return;
    }
    char raw[512], msg[512];
    vsnprintf(raw, sizeof raw, format, ap);
    /* simavr colours its errors: drop the ANSI sequences and the line breaks */
    size_t len = 0;
    for (const char *r = raw; *r; r++) {
        if (*r == '\033') {
            while (r[1] && !isalpha((unsigned char)r[1]))
                r++;
            if (r[1])
                r++;
        } else if (*r != '\n' && *r != '\r') {
            msg[len++] = *r;
        }
    }
    msg[len] = 0;
    H.log_events++;
    trace_printf("{\"t\":%llu,\"ev\":\"log\",\"level\":\"error\",\"msg\":",
                 avr ? (unsigned long long)avr->cycle : 0ULL);
    trace_json_bytes((const uint8_t *)msg, len);
    trace_printf("}\n");
    fprintf(stderr, "omnigen-sim: simavr: %s\n", msg);
}

void trace_logger_install(void)
{
    avr_global_logger_set(trace_logger);
}
