/* Drive motors; see motor.h. */
#include "motor.h"

#include <avr/interrupt.h>

#include "fixmul.h"
#include "hw.h"

static uint16_t dither_q16[2]; /* fraction of a count carried to the next tick */
static uint16_t counts[2];
/* Per side: the duty factor (Q2.14: 1 / the side's gain, times the battery's nominal / measured
 * voltage) and the duty no side exceeds once it is applied (the wheel-speed limit, factored). */
static uint16_t inv_gain_q14[2] = {1u << 14, 1u << 14};
static uint16_t battery_q14 = 1u << 14;
#ifdef OMNIGEN_ENCODERS
static uint16_t trim_q14[2] = {1u << 14, 1u << 14}; /* the wheel-speed loop's (speed.c), 0.9 .. 1.1 */
#endif
static uint16_t factor_q14[2] = {1u << 14, 1u << 14};
static uint32_t cap_q16[2] = {CONFIG_MAX_WHEEL_DUTY_Q16, CONFIG_MAX_WHEEL_DUTY_Q16};
static uint8_t factor_gen;    /* changes with every new factor: the tick's cache is stale */
static uint8_t inverted;      /* bit m: module m's direction pin inverted (motor_reversed) */
/* Staged registers for the next frame, applied by motor_latch(). */
static volatile struct {
    uint8_t pending;
    uint8_t dir;              /* bit m: module m's direction pin high */
    uint8_t ocr[2];
    uint8_t tccr[2];
} next;

void motor_safe_init(void)
{
    BOARD_MOTOR_LEFT_TCCR = 0; /* COM off: the pin is its PORT bit, which is low */
    BOARD_MOTOR_RIGHT_TCCR = 0;
    BOARD_MOTOR_LEFT_PORT &= (uint8_t)~BOARD_MOTOR_LEFT_MASK;
    BOARD_MOTOR_RIGHT_PORT &= (uint8_t)~BOARD_MOTOR_RIGHT_MASK;
    BOARD_MOTOR_LEFT_DDR |= BOARD_MOTOR_LEFT_MASK;
    BOARD_MOTOR_RIGHT_DDR |= BOARD_MOTOR_RIGHT_MASK;
    BOARD_DIR_FL_PORT &= (uint8_t)~BOARD_DIR_FL_MASK;
    BOARD_DIR_FR_PORT &= (uint8_t)~BOARD_DIR_FR_MASK;
    BOARD_DIR_RL_PORT &= (uint8_t)~BOARD_DIR_RL_MASK;
    BOARD_DIR_RR_PORT &= (uint8_t)~BOARD_DIR_RR_MASK;
    BOARD_DIR_FL_DDR |= BOARD_DIR_FL_MASK;
    BOARD_DIR_FR_DDR |= BOARD_DIR_FR_MASK;
    BOARD_DIR_RL_DDR |= BOARD_DIR_RL_MASK;
    BOARD_DIR_RR_DDR |= BOARD_DIR_RR_MASK;
    /* Timers run from here on, outputs still disconnected. */
    BOARD_MOTOR_LEFT_OCR = 0;
    BOARD_MOTOR_RIGHT_OCR = 0;
    CPU_MOTOR_CLOCK_START();
    BOARD_MOTOR_LEFT_TCCR = (uint8_t)BOARD_MOTOR_LEFT_MODE;
    BOARD_MOTOR_RIGHT_TCCR = (uint8_t)BOARD_MOTOR_RIGHT_MODE;
}

void motor_off(void)
{
    uint8_t sreg = SREG;
    cli(); /* the frame interrupt must not re-enable what is being stopped */
    next.pending = 0;
    BOARD_MOTOR_LEFT_TCCR = (uint8_t)BOARD_MOTOR_LEFT_MODE;
    BOARD_MOTOR_RIGHT_TCCR = (uint8_t)BOARD_MOTOR_RIGHT_MODE;
    SREG = sreg;
    dither_q16[0] = dither_q16[1] = 0;
    counts[0] = counts[1] = 0;
}

void motor_off_at_frame(void)
{
    dither_q16[0] = dither_q16[1] = 0;
    counts[0] = counts[1] = 0;
    uint8_t sreg = SREG;
    cli();
    next.ocr[MOTOR_LEFT] = next.ocr[MOTOR_RIGHT] = 0; /* the direction stays as staged last */
    next.tccr[MOTOR_LEFT] = (uint8_t)BOARD_MOTOR_LEFT_MODE;
    next.tccr[MOTOR_RIGHT] = (uint8_t)BOARD_MOTOR_RIGHT_MODE;
    next.pending = 1;
    SREG = sreg;
}

/* Whole counts (0..256) for this tick; the remainder goes to the next (first-order error
 * diffusion: over n ticks the counts sum to the requested duty within one count). */
__attribute__((always_inline)) static inline uint16_t dither(uint8_t side, uint32_t duty_q16)
{
    uint32_t acc = duty_q16 + dither_q16[side];
    uint16_t n = (uint16_t)(acc >> 16);
    dither_q16[side] = (uint16_t)acc;
    return n > 256 ? 256 : n; /* never beyond 256/256 */
}

/* Outside the tick (settings, the battery's filter): a division is fine here. */
static void refactor(void)
{
    for (uint8_t s = 0; s < 2; s++) {
        uint32_t f = ((uint32_t)inv_gain_q14[s] * battery_q14) >> 14;
#ifdef OMNIGEN_ENCODERS
        /* the speed loop's trim, the third factor (speed.c): at most 1.1, so the product fits */
        f = ((f > 0xffffu ? 0xffffu : f) * trim_q14[s]) >> 14;
#endif
        factor_q14[s] = f > 0xffffu ? 0xffffu : (uint16_t)f;
        uint32_t cap = fixmul_u32_u16_shr16((uint32_t)CONFIG_MAX_WHEEL_DUTY_Q16 << 2, factor_q14[s]);
        cap_q16[s] = cap > (256UL << 16) ? 256UL << 16 : cap;
    }
    factor_gen++;
}

void motor_set_gain(uint8_t side, uint16_t gain_q14)
{
    inv_gain_q14[side] = (uint16_t)((1UL << 28) / gain_q14); /* gains within 0.75 .. 1.25 (settings): 1/g <= 4/3 */
#ifdef OMNIGEN_ENCODERS
    trim_q14[side] = 1u << 14; /* a new gain: the trim measured against the old one starts again at 1 */
#endif
    refactor();
}

#ifdef OMNIGEN_ENCODERS
uint16_t *motor_trims_q14(void)
{
    return trim_q14;
}

void motor_trim_changed(void)
{
    refactor();
}
#endif

void motor_set_battery(uint16_t scale_q14)
{
    battery_q14 = scale_q14;
    refactor();
}

void motor_set_inverted(uint8_t mask)
{
    inverted = mask;
}

/* The duty of each side (counts of 256 · 2^16, before the dither) for a chassis step and the
 * sides' speed ratios: the step's duty at ratio 1 and each side's factor, then per side the ratio
 * (config.h: CONFIG_MOTOR_DUTY_*). Never beyond the robot's limits, whatever was asked (a
 * schedule is checked against them when it is stored, and this holds even if it were not): the
 * chassis speed here, each side's wheel speed below (the limit is the model's wheel speed: the
 * factor scales it as it scales the duty, so the wheel itself never goes faster). */
static void duties(uint32_t step_q16, const uint16_t ratio_q14[2], uint32_t duty[2])
{
    if (step_q16 > CONFIG_MAX_STEP_Q16)
        step_q16 = CONFIG_MAX_STEP_Q16;
    const uint32_t u = fixmul_u32_u16_shr16(step_q16 << CONFIG_MOTOR_DUTY_PRESHIFT, CONFIG_MOTOR_DUTY_MUL);
    for (uint8_t s = 0; s < 2; s++) {
        const uint32_t d = fixmul_u32_u16_shr16(fixmul_u32_u16_shr16(u << 2, factor_q14[s]), ratio_q14[s]);
        duty[s] = d > cap_q16[s] ? cap_q16[s] : d;
    }
}

/* The duties of the step and ratios the next tick is expected to stage, worked out between ticks
 * (a cache: motor_stage compares its own inputs with them). */
static struct {
    uint32_t step_q16;
    uint16_t ratio_q14[2];
    uint8_t gen;
    uint8_t ok;
    uint32_t duty[2];
} ahead;

uint8_t motor_prepare(uint32_t step_q16, const uint16_t ratio_q14[2])
{
    if (ahead.ok && ahead.step_q16 == step_q16 && ahead.ratio_q14[0] == ratio_q14[0]
        && ahead.ratio_q14[1] == ratio_q14[1] && ahead.gen == factor_gen)
        return 0;
    duties(step_q16, ratio_q14, ahead.duty);
    ahead.step_q16 = step_q16;
    ahead.ratio_q14[0] = ratio_q14[0];
    ahead.ratio_q14[1] = ratio_q14[1];
    ahead.gen = factor_gen;
    ahead.ok = 1;
    return 1;
}

void motor_stage(uint8_t forward, uint32_t step_q16, const uint16_t ratio_q14[2])
{
    uint32_t duty[2];
    if (ahead.ok && ahead.step_q16 == step_q16 && ahead.ratio_q14[0] == ratio_q14[0]
        && ahead.ratio_q14[1] == ratio_q14[1] && ahead.gen == factor_gen) {
        duty[0] = ahead.duty[0];
        duty[1] = ahead.duty[1];
    } else {
        duties(step_q16, ratio_q14, duty);
    }
    const uint32_t duty_left = duty[MOTOR_LEFT], duty_right = duty[MOTOR_RIGHT];
    const uint16_t n_left = dither(MOTOR_LEFT, duty_left);
    const uint16_t n_right = dither(MOTOR_RIGHT, duty_right);
    counts[MOTOR_LEFT] = n_left;
    counts[MOTOR_RIGHT] = n_right;
    /* duty = (OCR + 1)/256 while connected; 0 counts = disconnected, pin low. */
    const uint8_t ocr_l = n_left ? (uint8_t)(n_left - 1u) : 0;
    const uint8_t ocr_r = n_right ? (uint8_t)(n_right - 1u) : 0;
    const uint8_t tccr_l = (uint8_t)(n_left ? BOARD_MOTOR_LEFT_MODE | BOARD_MOTOR_LEFT_COM : BOARD_MOTOR_LEFT_MODE);
    const uint8_t tccr_r = (uint8_t)(n_right ? BOARD_MOTOR_RIGHT_MODE | BOARD_MOTOR_RIGHT_COM : BOARD_MOTOR_RIGHT_MODE);
    uint8_t sreg = SREG;
    cli();
    next.dir = (uint8_t)(forward ? ~inverted : inverted);
    next.ocr[MOTOR_LEFT] = ocr_l;
    next.ocr[MOTOR_RIGHT] = ocr_r;
    next.tccr[MOTOR_LEFT] = tccr_l;
    next.tccr[MOTOR_RIGHT] = tccr_r;
    next.pending = 1;
    SREG = sreg;
}

void motor_latch(void)
{
    if (!next.pending)
        return;
    next.pending = 0;
    const uint8_t dir = next.dir;
#define MOTOR_DIR(m, bit)                                   \
    if (dir & (bit))                                        \
        BOARD_DIR_##m##_PORT |= BOARD_DIR_##m##_MASK;       \
    else                                                    \
        BOARD_DIR_##m##_PORT &= (uint8_t)~BOARD_DIR_##m##_MASK;
    MOTOR_DIR(FL, 1u)
    MOTOR_DIR(FR, 2u)
    MOTOR_DIR(RL, 4u)
    MOTOR_DIR(RR, 8u)
#undef MOTOR_DIR
    /* The motor OCRs are double-buffered in fast PWM: a PWM period is never cut. */
    BOARD_MOTOR_LEFT_OCR = next.ocr[MOTOR_LEFT];
    BOARD_MOTOR_RIGHT_OCR = next.ocr[MOTOR_RIGHT];
    BOARD_MOTOR_LEFT_TCCR = next.tccr[MOTOR_LEFT];
    BOARD_MOTOR_RIGHT_TCCR = next.tccr[MOTOR_RIGHT];
}

uint16_t motor_counts(uint8_t side)
{
    return counts[side];
}
