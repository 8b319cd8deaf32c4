/*
 * Test firmware for the simulator harness (tests/test_harness.py), ATmega128 @ 16 MHz.
 * Every output follows a fixed rule so the test can predict each edge:
 *
 *   servos  OC1A PB5, OC1B PB6, OC3A PE3, OC3B PE4: fast PWM mode 14, ICR = 39999,
 *           prescaler 8 (50 Hz, 0.5 us ticks); frame n of a timer uses OCR = SERVO_OCR(ch, n)
 *           (frames 16..31 of every 32 change only the OCR's high byte)
 *           (written in that timer's overflow ISR, i.e. at the start of frame n).
 *   motors  OC0 PB4 (OCR0 = 63), OC2 PB7 (OCR2 = 191): 8-bit fast PWM, prescaler 8.
 *   dir     PC0..PC3 = low nibble of the Timer1 frame counter.
 *   probe   PD7 high around a _delay_loop_2(PROBE_LOOP_COUNT) with interrupts off, once
 *           per Timer1 frame; PB0 toggles at the same time (a PORTB write while PB4..PB7
 *           carry PWM, which simavr must not let disturb them).
 *   UART0   38400 baud (UBRR 25, U2X 0). Lines end in '\n' (a '\r' before it is dropped).
 *           At boot: "boot:mcucsr=XX ee0=YY". Commands:
 *             !ir          -> "ir:abcd"   levels of PA0..PA3
 *             !wdt         -> "wdt:starving", then the watchdog (250 ms) is no longer kicked
 *             !ew A V      -> "ew:ok"     EEPROM[A] = V (decimal)
 *             !er A        -> "er:A=V"
 *             !sleep/!busy -> "mode:sleep"/"mode:busy"  main loop sleeps (idle) or spins
 *             !m L R       -> "m:ok"      OCR0 = L, OCR2 = R (decimal)
 *             !moff/!mon   -> "m:off"/"m:on"  motor outputs disconnected (pins low) / again PWM
 *             !halt        -> "halt", then cli + sleep: simavr stops the core ("done")
 *             !crash       -> "crash", then a store beyond RAM: simavr stops ("crashed")
 *             !badisr      -> "badisr", then the Timer0 overflow interrupt, which has no
 *                             ISR: avr-libc's default handler jumps to address 0
 *           anything else  -> "echo:" + the line, bytes unchanged.
 */
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <util/delay_basic.h>

/* Frames 0..15 step the low byte; frames 16..31 flip only the high byte (+256 on odd frames),
 * which a simulator that re-times a compare on a low-byte change alone would miss. */
#define SERVO_OCR(ch, n) (2000u + 250u * (ch) + (((n) & 16u) ? 256u * ((n) & 1u) : 37u * ((n) % 16u)))
#define MOTOR_LEFT_OCR 63
#define MOTOR_RIGHT_OCR 191
#define PROBE_LOOP_COUNT 1000 /* 4 cycles per count */
#define RX_RING_SIZE 128      /* power of two */
#define LINE_MAX 80

/* MCUCSR survives in .noinit: .init3 reads it before anything else, then clears it. */
static uint8_t mcucsr_at_boot __attribute__((section(".noinit")));

void early_init(void) __attribute__((naked, used, section(".init3")));
void early_init(void)
{
    mcucsr_at_boot = MCUCSR;
    MCUCSR = 0; /* WDRF must be clear before the watchdog can be switched off */
    wdt_disable();
}

static volatile uint8_t rx_ring[RX_RING_SIZE];
static volatile uint8_t rx_head, rx_tail;
static volatile uint8_t frame1_count, frame3_count;
static volatile uint8_t frame_pending;

ISR(USART0_RX_vect)
{
    uint8_t byte = UDR0;
    uint8_t next = (rx_head + 1) & (RX_RING_SIZE - 1);
    if (next != rx_tail) { /* full: drop, as a real ring would */
        rx_ring[rx_head] = byte;
        rx_head = next;
    }
}

ISR(TIMER1_OVF_vect)
{
    uint8_t n = ++frame1_count;
    OCR1A = SERVO_OCR(0, n);
    OCR1B = SERVO_OCR(1, n);
    PORTC = (PORTC & 0xF0) | (n & 0x0F);
    frame_pending = 1;
}

ISR(TIMER3_OVF_vect)
{
    uint8_t n = ++frame3_count;
    OCR3A = SERVO_OCR(2, n);
    OCR3B = SERVO_OCR(3, n);
}

static void uart_putc(uint8_t c)
{
    while (!(UCSR0A & _BV(UDRE0)))
        ;
    UDR0 = c;
}

static void uart_puts(const char *s)
{
    while (*s)
        uart_putc((uint8_t)*s++);
}

static void uart_put_hex(uint8_t v)
{
    static const char digits[] = "0123456789ABCDEF";
    uart_putc(digits[v >> 4]);
    uart_putc(digits[v & 0x0F]);
}

static void uart_put_dec(uint16_t v)
{
    char buf[6];
    utoa(v, buf, 10);
    uart_puts(buf);
}

static void hardware_init(void)
{
    /* Servo timers: ICR before the clock starts, WGM 14 split over TCCRnA/B. */
    DDRB |= _BV(PB0) | _BV(PB4) | _BV(PB5) | _BV(PB6) | _BV(PB7);
    DDRE |= _BV(PE3) | _BV(PE4);
    ICR1 = 39999;
    OCR1A = SERVO_OCR(0, 0);
    OCR1B = SERVO_OCR(1, 0);
    TCCR1A = _BV(COM1A1) | _BV(COM1B1) | _BV(WGM11);
    TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS11);
    ICR3 = 39999;
    OCR3A = SERVO_OCR(2, 0);
    OCR3B = SERVO_OCR(3, 0);
    TCCR3A = _BV(COM3A1) | _BV(COM3B1) | _BV(WGM31);
    TCCR3B = _BV(WGM33) | _BV(WGM32) | _BV(CS31);
    TIMSK |= _BV(TOIE1);
    ETIMSK |= _BV(TOIE3);

    /* Motor PWM: 8-bit fast PWM, non-inverting, prescaler 8. */
    OCR0 = MOTOR_LEFT_OCR;
    TCCR0 = _BV(WGM00) | _BV(WGM01) | _BV(COM01) | _BV(CS01);
    OCR2 = MOTOR_RIGHT_OCR;
    TCCR2 = _BV(WGM20) | _BV(WGM21) | _BV(COM21) | _BV(CS21);

    DDRC |= 0x0F;
    DDRD |= _BV(PD7);
    DDRA &= ~0x0F;
    PORTA |= 0x0F; /* IR inputs: pull-ups, active low */

    UBRR0H = 0;
    UBRR0L = 25;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);

    wdt_enable(WDTO_250MS);
}

#define MOTOR_COM_BITS_0 _BV(COM01)
#define MOTOR_COM_BITS_2 _BV(COM21)

static void motors_connect(uint8_t on)
{
    if (on) {
        TCCR0 |= MOTOR_COM_BITS_0;
        TCCR2 |= MOTOR_COM_BITS_2;
    } else {
        TCCR0 &= ~MOTOR_COM_BITS_0;
        TCCR2 &= ~MOTOR_COM_BITS_2;
        PORTB &= ~(_BV(PB4) | _BV(PB7));
    }
}

static void probe_pulse(void)
{
    PORTB ^= _BV(PB0);
    cli();
    PORTD |= _BV(PD7);
    _delay_loop_2(PROBE_LOOP_COUNT);
    PORTD &= ~_BV(PD7);
    sei();
}

static uint8_t sleep_mode_on, wdt_starving;

static void handle_line(char *line, uint8_t len)
{
    if (strcmp(line, "!ir") == 0) {
        uint8_t pins = PINA;
        uart_puts("ir:");
        for (uint8_t i = 0; i < 4; i++)
            uart_putc((pins & _BV(i)) ? '1' : '0');
    } else if (strcmp(line, "!wdt") == 0) {
        wdt_starving = 1;
        uart_puts("wdt:starving");
    } else if (strncmp(line, "!ew ", 4) == 0) {
        char *end;
        uint16_t addr = strtoul(line + 4, &end, 10);
        uint8_t value = strtoul(end, NULL, 10);
        eeprom_write_byte((uint8_t *)addr, value);
        uart_puts("ew:ok");
    } else if (strncmp(line, "!er ", 4) == 0) {
        uint16_t addr = strtoul(line + 4, NULL, 10);
        uart_puts("er:");
        uart_put_dec(addr);
        uart_putc('=');
        uart_put_dec(eeprom_read_byte((const uint8_t *)addr));
    } else if (strcmp(line, "!sleep") == 0) {
        sleep_mode_on = 1;
        uart_puts("mode:sleep");
    } else if (strcmp(line, "!busy") == 0) {
        sleep_mode_on = 0;
        uart_puts("mode:busy");
    } else if (strncmp(line, "!m ", 3) == 0) {
        char *end;
        OCR0 = strtoul(line + 3, &end, 10);
        OCR2 = strtoul(end, NULL, 10);
        uart_puts("m:ok");
    } else if (strcmp(line, "!moff") == 0) {
        motors_connect(0);
        uart_puts("m:off");
    } else if (strcmp(line, "!mon") == 0) {
        motors_connect(1);
        uart_puts("m:on");
    } else if (strcmp(line, "!halt") == 0) {
        uart_puts("halt\r\n");
        while (!(UCSR0A & _BV(TXC0)))
            ;
        cli();
        sleep_enable();
        sleep_cpu();
    } else if (strcmp(line, "!crash") == 0) {
        uart_puts("crash\r\n");
        *(volatile uint8_t *)(RAMEND + 0x100) = 1;
    } else if (strcmp(line, "!badisr") == 0) {
        uart_puts("badisr");
        TIMSK |= _BV(TOIE0);
    } else {
        uart_puts("echo:");
        for (uint8_t i = 0; i < len; i++)
            uart_putc((uint8_t)line[i]);
    }
    uart_puts("\r\n");
}

int main(void)
{
    static char line[LINE_MAX + 1];
    uint8_t len = 0;

    hardware_init();
    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();
    uart_puts("boot:mcucsr=");
    uart_put_hex(mcucsr_at_boot);
    uart_puts(" ee0=");
    uart_put_hex(eeprom_read_byte((const uint8_t *)0));
    uart_puts("\r\n");

    for (;;) {
        if (!wdt_starving)
            wdt_reset();
        if (frame_pending) {
            frame_pending = 0;
            probe_pulse();
        }
        while (rx_tail != rx_head) {
            uint8_t byte = rx_ring[rx_tail];
            rx_tail = (rx_tail + 1) & (RX_RING_SIZE - 1);
            if (byte == '\n') {
                if (len && line[len - 1] == '\r')
                    len--;
                line[len] = 0;
                handle_line(line, len);
                len = 0;
            } else if (len < LINE_MAX) {
                line[len++] = (char)byte;
            }
        }
        if (sleep_mode_on) {
            /* Sleep only if nothing arrived since the checks above (race-free idiom). */
            cli();
            if (rx_tail == rx_head && !frame_pending) {
                sleep_enable();
                sei();
                sleep_cpu();
                sleep_disable();
            }
            sei();
        }
    }
}
