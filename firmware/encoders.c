/* Encoder counting (encoders.h): the only file that touches EICRA/EICRB/EIMSK/EIFR and the encoder
 * pins. Every edge of A interrupts; at that instant A != B means A leads B (forward), A == B that
 * B leads (backward), so each A edge is one count, two per quadrature cycle. */
#include "config.h" /* OMNIGEN_ENCODERS and the pins, from the robot file's [encoders] */
#ifdef OMNIGEN_ENCODERS
#include "encoders.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#define ENC_VECT_(n) INT##n##_vect
#define ENC_VECT(n) ENC_VECT_(n)

/* INT0..3 take their sense bits in EICRA, INT4..7 in EICRB; ISCn1:0 = 01 is any edge. The
 * ATmega128's INT0..3 have no such mode (01 is reserved there; the robot model refuses them on
 * it), the ATmega2560's have (the model takes INT0..7 there). */
#define ENC_ANY_EDGE_REG(n) (*((n) < 4 ? &EICRA : &EICRB))
#define ENC_ANY_EDGE_BIT(n) (1u << (2 * ((n) & 3)))
#if defined(__AVR_ATmega128__)
_Static_assert(ENC_LEFT_INT >= 4 && ENC_RIGHT_INT >= 4, "encoder A on an any-edge INT4..7 (ATmega128)");
#endif
_Static_assert(ENC_LEFT_INT != ENC_RIGHT_INT, "one INT per side");

/* 32 bits: at 1410 counts a revolution, 16 bits would wrap after ~23 revolutions (~4 m). */
static volatile int32_t count_left, count_right;

ISR(ENC_VECT(ENC_LEFT_INT))
{
    const uint8_t a = (uint8_t)((ENC_LEFT_A_PIN >> ENC_LEFT_A_BIT) & 1u);
    const uint8_t b = (uint8_t)((ENC_LEFT_B_PIN >> ENC_LEFT_B_BIT) & 1u);
    if ((uint8_t)(a ^ b ^ ENC_LEFT_REVERSED))
        count_left++;
    else
        count_left--;
}

ISR(ENC_VECT(ENC_RIGHT_INT))
{
    const uint8_t a = (uint8_t)((ENC_RIGHT_A_PIN >> ENC_RIGHT_A_BIT) & 1u);
    const uint8_t b = (uint8_t)((ENC_RIGHT_B_PIN >> ENC_RIGHT_B_BIT) & 1u);
    if ((uint8_t)(a ^ b ^ ENC_RIGHT_REVERSED))
        count_right++;
    else
        count_right--;
}

void encoders_init(void)
{
    /* The pins stay inputs (their reset state, no pull-up: the encoder drives them). Sense first,
     * then the stale flag cleared, then enabled: the reset default (low level) never fires. */
    ENC_ANY_EDGE_REG(ENC_LEFT_INT) |= (uint8_t)ENC_ANY_EDGE_BIT(ENC_LEFT_INT);
    ENC_ANY_EDGE_REG(ENC_RIGHT_INT) |= (uint8_t)ENC_ANY_EDGE_BIT(ENC_RIGHT_INT);
    EIFR = (uint8_t)((1u << ENC_LEFT_INT) | (1u << ENC_RIGHT_INT));
    EIMSK |= (uint8_t)((1u << ENC_LEFT_INT) | (1u << ENC_RIGHT_INT));
}

void encoders_read(int32_t *left, int32_t *right)
{
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        *left = count_left;
        *right = count_right;
    }
}

#endif
