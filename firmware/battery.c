/* The battery; see battery.h. */
#include "battery.h"

#include "hw.h"
#include "motor.h"
#include "settings_table.h"

#if SETTINGS_BATTERY

enum {
    FILTER_SHIFT = 3,     /* first-order filter, time constant 8 ticks (0.16 s) */
    SETTLE_TICKS = 16,    /* conversions before the cut-off is trusted */
    SCALE_STEP_Q14 = 16   /* a new duty scale when it moves by more than 0.1 % */
};

static uint8_t compensate;
static uint16_t divider_q12, nominal_mv, cutoff_mv;
static uint16_t filtered_q4;      /* ADC counts · 16 */
static uint8_t samples;
static uint16_t cutoff_q4;        /* the cut-off as filtered counts: compared in the tick */
static uint16_t mv;
static uint16_t scale_q14 = 1u << 14;
static uint8_t low;

void battery_init(void)
{
    /* AVCC reference, right-adjusted, the battery's channel; clock 16 MHz / 128 = 125 kHz */
    ADMUX = (uint8_t)((1u << REFS0) | CONFIG_BATTERY_ADC_CHANNEL);
    ADCSRA = (uint8_t)((1u << ADEN) | (1u << ADSC) | (1u << ADPS2) | (1u << ADPS1) | (1u << ADPS0));
}

static uint16_t counts_q4_of_mv(uint16_t millivolts)
{
    /* counts·16 = mV · 1024 · 16 / (5000 · divider): the pin voltage over the reference (32 bits
     * in two steps: mV · 2^14 / 5000 <= 98,304, then · 2^12 / divider_q12) */
    const uint32_t pin_q14 = ((uint32_t)millivolts << 14) / 5000u;
    const uint32_t q4 = (pin_q14 << 12) / divider_q12;
    return q4 > 0xffffu ? 0xffffu : (uint16_t)q4;
}

void battery_configure(uint8_t on, uint16_t divider, uint16_t nominal, uint16_t cutoff)
{
    compensate = on;
    divider_q12 = divider;
    nominal_mv = nominal;
    cutoff_mv = cutoff;
    cutoff_q4 = counts_q4_of_mv(cutoff_mv);
    if (!compensate)
        scale_q14 = 1u << 14;
    motor_set_battery(scale_q14);
}

void battery_tick(void)
{
    if (ADCSRA & (1u << ADSC))
        return; /* still converting (it never is: a conversion takes 0.1 ms) */
    const uint16_t adc = ADCW;
    ADCSRA |= (uint8_t)(1u << ADSC);
    if (samples < SETTLE_TICKS) {
        filtered_q4 = samples ? (uint16_t)(filtered_q4 + (((int16_t)(adc << 4) - (int16_t)filtered_q4) >> 1))
                              : (uint16_t)(adc << 4);
        samples++;
        return;
    }
    filtered_q4 = (uint16_t)(filtered_q4 + (((int16_t)(adc << 4) - (int16_t)filtered_q4) >> FILTER_SHIFT));
    low = filtered_q4 < cutoff_q4;
}

uint8_t battery_idle(void)
{
    if (samples == 0)
        return 0;
    /* mV = counts·16 · 5000 / (1024 · 16) · divider: the pin in mV·16 (<= 79,921), then the
     * divider (Q4.12, <= 6): within 32 bits */
    const uint32_t pin_q4 = ((uint32_t)filtered_q4 * 5000u) >> 10;
    const uint16_t now = (uint16_t)((pin_q4 * divider_q12) >> 16);
    if (now == mv)
        return 0;
    mv = now;
    if (compensate && mv) {
        uint32_t s = ((uint32_t)nominal_mv << 14) / mv;
        if (s > 2u << 14)
            s = 2u << 14; /* a pack at half its voltage is not driven at twice the duty */
        const uint16_t diff = (uint16_t)(s > scale_q14 ? s - scale_q14 : scale_q14 - s);
        if (diff > SCALE_STEP_Q14) {
            scale_q14 = (uint16_t)s;
            motor_set_battery(scale_q14);
        }
    }
    return 1;
}

uint16_t battery_mv(void)
{
    return mv;
}

uint8_t battery_low(void)
{
    return low;
}

#else /* no [battery]: nothing measured, nothing scaled */

void battery_init(void) {}
void battery_configure(uint8_t on, uint16_t divider, uint16_t nominal, uint16_t cutoff)
{
    (void)on, (void)divider, (void)nominal, (void)cutoff;
}
void battery_tick(void) {}
uint8_t battery_idle(void) { return 0; }
uint16_t battery_mv(void) { return 0; }
uint8_t battery_low(void) { return 0; }

#endif
