/* The wheel-speed loop (speed.h): core/speedloop.h once a tick, outside the tick. */
#include "config.h" /* OMNIGEN_ENCODERS, ENC_MM_Q24_PER_COUNT */
#ifdef OMNIGEN_ENCODERS
#include "speed.h"

#include "control.h"
#include "motor.h"
#include "speedloop.h"

_Static_assert((uint64_t)SPEED_MIN_COUNTS * ENC_MM_Q24_PER_COUNT >> 8 < (1ULL << 32), "the least travel fits");
_Static_assert(CONFIG_MAX_STEP_Q16 < SPEED_STEP_MAX_Q16, "a tick's step within the speed loop's clamp");
static const speed_params_t params = {
    .mm_q24_per_count = ENC_MM_Q24_PER_COUNT,
    .min_want_q16 = (uint32_t)((uint64_t)SPEED_MIN_COUNTS * ENC_MM_Q24_PER_COUNT >> 8),
};
static speed_t spd;
static uint8_t enabled = 1;

void speed_update(int32_t dl, int32_t dr)
{
    const control_state_t *c = control_state();
    const uint8_t driving = enabled && (c->mode == CONTROL_DRIVE || c->mode == CONTROL_RUN);
    if (speed_step(&spd, &params, motor_trims_q14(), driving, c->speed_q16, control_ratio_q14(), dl, dr))
        motor_trim_changed(); /* only when a trim moved: the duty cache stays good otherwise */
}

void speed_set_enabled(uint8_t on)
{
    enabled = on;
    speed_restart(&spd);
    uint16_t *trim = motor_trims_q14();
    if (!on && (trim[0] != SPEED_TRIM_ONE_Q14 || trim[1] != SPEED_TRIM_ONE_Q14)) {
        trim[0] = trim[1] = SPEED_TRIM_ONE_Q14;
        motor_trim_changed();
    }
}

#endif
