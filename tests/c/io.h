/* Shared I/O of the tests' C programs (tests/ctest.py builds and runs them).
 *
 * On the host: reading an image file, the whole of stdin, whitespace-separated commands and
 * numbers from stdin. On the AVR (in simavr, under the harness): lines out of USART0 and the end
 * of the program, which stops the simulation. Everything is static inline: a program includes
 * this whatever it uses, warning-free. */
#ifndef TESTS_IO_H
#define TESTS_IO_H

#include <stddef.h>
#include <stdint.h>

#ifdef __AVR__

#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>

/* USART0 transmitter at 2 Mbit/s (UBRR 0, double speed at 16 MHz): the harness reads lines. */
static inline void io_uart_init(void)
{
    UBRR0H = 0;
    UBRR0L = 0;
    UCSR0A = 1 << U2X0;
    UCSR0B = 1 << TXEN0;
}

static inline void io_put(char c)
{
    while (!(UCSR0A & (1 << UDRE0))) {
    }
    UDR0 = (uint8_t)c;
}

/* v as `digits` lowercase hex digits, most significant first. */
static inline void io_hex(uint32_t v, uint8_t digits)
{
    while (digits--)
        io_put("0123456789abcdef"[(v >> (4 * digits)) & 0xfu]);
}

/* The end: sleep with interrupts off, where simavr stops (the harness reports state "done").
 * The transmitter finishes its last byte first. */
static inline void io_end(void)
{
    while (!(UCSR0A & (1 << UDRE0))) {
    }
    cli();
    sleep_enable();
    sleep_cpu();
    for (;;) {
    }
}

#else

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* The whole file into buf (at most cap bytes); its length, or -1. */
static inline long io_read_file(const char *path, uint8_t *buf, size_t cap)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return -1;
    const size_t n = fread(buf, 1, cap, f);
    fclose(f);
    return (long)n;
}

/* All of stdin into buf (at most cap bytes); its length. */
static inline size_t io_read_stdin(uint8_t *buf, size_t cap)
{
    return fread(buf, 1, cap, stdin);
}

/* The next word from stdin into w (at most n - 1 chars); 0 at the end. */
static inline int io_word(char *w, size_t n)
{
    char fmt[16];
    snprintf(fmt, sizeof fmt, "%%%zus", n - 1);
    return scanf(fmt, w) == 1;
}

static inline long io_long(void)
{
    long v = 0;
    if (scanf("%ld", &v) != 1)
        exit(3);
    return v;
}

static inline unsigned long io_ulong(void)
{
    unsigned long v = 0;
    if (scanf("%lu", &v) != 1)
        exit(3);
    return v;
}

#endif
#endif
