/* Shared I/O of the tests' host C drivers (tests/ctest.py builds and runs them): reading an image
 * file, reading whitespace-separated commands from stdin, printing numbers. */
#ifndef TESTS_IO_H
#define TESTS_IO_H

#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* The whole file into buf (at most cap bytes); its length, or -1. */
static long io_read_file(const char *path, uint8_t *buf, size_t cap)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return -1;
    const size_t n = fread(buf, 1, cap, f);
    fclose(f);
    return (long)n;
}

/* The next word from stdin into w (at most n - 1 chars); 0 at the end. */
static int io_word(char *w, size_t n)
{
    char fmt[16];
    snprintf(fmt, sizeof fmt, "%%%zus", n - 1);
    return scanf(fmt, w) == 1;
}

static long io_long(void)
{
    long v = 0;
    if (scanf("%ld", &v) != 1)
        exit(3);
    return v;
}

static unsigned long io_ulong(void)
{
    unsigned long v = 0;
    if (scanf("%lu", &v) != 1)
        exit(3);
    return v;
}

#endif
