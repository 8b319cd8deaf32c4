/* The control tick and the drive modes; see control.h and docs/firmware.md. */
#include "control.h"

#include <avr/interrupt.h>

#include "fixmul.h"
#include "hw.h"
#include "ir.h"
#include "kin.h"
#include "line.h"
#include "motor.h"
#include "progmem.h"
#include "sched.h"
#include "schedule.h"
#include "servo.h"
#include "store.h"
#include "tables.h"

static control_state_t st;
static volatile uint8_t frames;
static int32_t target_q16;      /* drive: requested chassis step, signed */
static int32_t drive_kappa_q32;
static uint16_t deadman_ticks;  /* drive: ticks left before it stops by itself */
static uint16_t clear_ticks;    /* obstacle: consecutive clear samples so far */
static uint8_t ramping;         /* run: catching up with the planned speed after a hold */
static uint8_t run_ended;       /* run: the last (partial) step has been staged */
static uint8_t settle;          /* run: ticks left for the servos to reach the start's curvature */
static uint8_t sched_status;    /* sched_open of the built-in image, once at init */
static uint8_t sched_valid;     /* a run was started: pause/resume apply */
static sched_t builtin;         /* the built-in image opened at init, at s = 0 */
static sched_t sched;           /* where the chassis is */

static uint8_t read_builtin(uint16_t offset)
{
    return CORE_READ_U8(&SCHEDULE_IMAGE[offset]);
}

/* floor(step · ratio / 2^14) exactly: (4·step)·ratio / 2^16 keeps the shifts whole bytes. */
static uint32_t mul_q14(uint32_t step_q16, uint16_t ratio_q14)
{
    return fixmul_u32_u16_shr16(step_q16 << 2, ratio_q14);
}

static uint32_t abs_u32(int32_t v)
{
    return v < 0 ? 0u - (uint32_t)v : (uint32_t)v;
}

/* Start of a servo frame: apply what the last tick staged, then let the main loop tick. */
ISR(TIMER1_OVF_vect)
{
    servo_latch();
    motor_latch();
    frames++;
}

uint8_t control_frames(void)
{
    return frames;
}

void control_init(void)
{
    st.mode = CONTROL_IDLE;
    motor_off();
    /* The built-in image cannot change: check its version, size and CRC once here (a long
     * loop, see main.c) rather than at every `run`. */
    sched_status = (uint8_t)sched_open(&builtin, read_builtin, SCHEDULE_IMAGE_BYTES);
}

const control_state_t *control_state(void)
{
    return &st;
}

uint8_t control_idle(void)
{
    /* A segment a call: a command or a frame waits a few hundred cycles at most. */
    return sched_prefetch();
}

/* Motors off at once, no ramp: a command or an obstacle must not coast on under power. */
static void halt(uint8_t mode)
{
    st.mode = mode;
    st.speed_q16 = 0;
    st.obstacle = 0;
    target_q16 = 0;
    motor_off();
}

uint8_t control_drive(int32_t kappa_q32, int32_t speed_mm_s)
{
    const uint32_t k = abs_u32(kappa_q32);
    const uint32_t v = abs_u32(speed_mm_s);
    if (k > KIN_KAPPA_MAX_Q32)
        return LINE_ERR_RADIUS;
    if (v > CONFIG_MAX_SPEED_MM_S)
        return LINE_ERR_SPEED;
    /* mm/s -> mm/tick·2^16 = v·2^16/50 = v·2^15/25, rounded; one division per command. */
    const uint32_t step = ((v << 15) + 12u) / 25u;
    kin_cmd_t cmd;
    kin_lookup(kappa_q32, &cmd);
    const uint16_t ratio = cmd.ratio_q14[KIN_LEFT] > cmd.ratio_q14[KIN_RIGHT] ? cmd.ratio_q14[KIN_LEFT]
                                                                              : cmd.ratio_q14[KIN_RIGHT];
    if (mul_q14(step, ratio) > CONFIG_MAX_WHEEL_STEP_Q16)
        return LINE_ERR_WHEEL_SPEED;
    if (st.mode != CONTROL_DRIVE)
        st.obstacle = 0;
    st.mode = CONTROL_DRIVE;
    drive_kappa_q32 = kappa_q32;
    target_q16 = speed_mm_s < 0 ? -(int32_t)step : (int32_t)step;
    deadman_ticks = CONFIG_DRIVE_TIMEOUT_TICKS;
    return LINE_OK;
}

void control_stop(void)
{
    halt(CONTROL_IDLE);
}

uint8_t control_run(void)
{
    /* The uploaded schedule when one is stored and valid (store.c), else the built-in one;
     * none while an upload writes the EEPROM (reading it then would stall for each byte). */
    if (store_busy())
        return LINE_ERR_UPLOAD_BUSY;
    const sched_t *source = store_schedule();
    if (!source) {
        switch (sched_status) {
        case SCHED_OK:
            break;
        case SCHED_ERR_VERSION:
            return LINE_ERR_SCHED_VERSION;
        case SCHED_ERR_SIZE:
            return LINE_ERR_SCHED_SIZE;
        default:
            return LINE_ERR_SCHED_CRC;
        }
        source = &builtin;
    }
    sched = *source;
    sched_rewind(&sched);
    sched_valid = 1;
    run_ended = 0;
    settle = CONFIG_SETTLE_TICKS;
    ramping = st.speed_q16 != 0; /* already moving (a drive): ramp onto the plan */
    st.mode = CONTROL_RUN;
    st.obstacle = 0;
    st.s_q16 = 0;
    return LINE_OK;
}

uint8_t control_pause(void)
{
    if (st.mode != CONTROL_RUN)
        return LINE_ERR_NOT_RUNNING;
    halt(CONTROL_PAUSE);
    return LINE_OK;
}

uint8_t control_resume(void)
{
    if ((st.mode != CONTROL_PAUSE && st.mode != CONTROL_ABORT) || !sched_valid)
        return LINE_ERR_NOT_PAUSED;
    st.mode = CONTROL_RUN;
    st.obstacle = 0;
    ramping = 1;
    return LINE_OK;
}

/* Asymmetric debounce: the first obstacle sample on a sensor facing the direction of travel
 * holds the motors off; going on needs CONFIG_IR_CLEAR_TICKS clear samples in a row. Returns
 * 1 while the motors must stay off. The common case (no obstacle, none seen) is inline. */
static uint8_t obstacle_debounce(uint8_t facing) __attribute__((noinline));

__attribute__((always_inline)) static inline uint8_t obstacle_holds(int32_t heading)
{
    const uint8_t facing = heading > 0 ? IR_FRONT : heading < 0 ? IR_REAR : 0;
    if (!st.obstacle && !(st.ir & facing))
        return 0;
    return obstacle_debounce(facing);
}

static uint8_t obstacle_debounce(uint8_t facing)
{
    if (!st.obstacle) {
        st.obstacle = 1;
        clear_ticks = 0;
        return 1;
    }
    if (st.ir & facing) {
        clear_ticks = 0;
        return 1;
    }
    if (++clear_ticks < CONFIG_IR_CLEAR_TICKS)
        return 1;
    st.obstacle = 0;
#if !CONFIG_IR_ON_CLEAR_RESUME
    halt(st.mode == CONTROL_RUN ? CONTROL_ABORT : CONTROL_IDLE);
    return 1;
#else
    return 0;
#endif
}

/* Chassis step toward the target by at most CONFIG_ACCEL_STEP_Q16 per tick. A reversal
 * stops at zero for one tick first: the obstacle check then looks the new way before the
 * motors ever turn that way. */
static int32_t ramp(int32_t speed, int32_t target)
{
    const int32_t a = (int32_t)CONFIG_ACCEL_STEP_Q16;
    if ((speed > 0 && target < 0) || (speed < 0 && target > 0))
        target = 0;
    if (target > speed)
        return target - speed > a ? speed + a : target;
    return speed - target > a ? speed - a : target;
}

static void tick_drive(void)
{
    if (deadman_ticks == 0) {
        halt(CONTROL_IDLE); /* the link went quiet: servos hold */
        return;
    }
    deadman_ticks--;
    st.kappa_q32 = drive_kappa_q32;
    const int32_t heading = st.speed_q16 != 0 ? st.speed_q16 : target_q16;
    if (obstacle_holds(heading)) {
        st.speed_q16 = 0; /* motors off in this tick, not at the next frame (control_tick) */
        return;
    }
    st.speed_q16 = ramp(st.speed_q16, target_q16);
}

static void tick_run(void)
{
    if (run_ended) { /* the last partial step has been driven */
        halt(CONTROL_DONE);
        st.kappa_q32 = 0;
        return;
    }
    if (settle) { /* steer first, then drive: a wheel swinging while it rolls slips */
        settle--;
        st.kappa_q32 = sched_kappa_lead_q32(&sched, 0);
        st.speed_q16 = 0;
        return;
    }
    const int32_t planned = (int32_t)sched_step_q16(&sched);
    if (obstacle_holds(planned)) {
        st.speed_q16 = 0; /* motors off in this tick (control_tick) */
        ramping = 1;
        return;
    }
    /* The plan's own profile (start and end ramps, desaturation) is followed exactly; the
     * firmware ramps only to catch up after a pause or an obstacle. */
    int32_t speed = planned;
    if (ramping) {
        speed = ramp(st.speed_q16, planned);
        ramping = speed != planned;
    }
    /* The coming frame's curvature at its middle plus the servo pre-steer: at the lead position
     * s + step·(1/2 + τ·TICK_HZ), which never moves back (a slower step leaves it where it is).
     * The distance is a function of the step alone: recomputed only when the step changes. */
    static uint32_t lead_step_q16, lead_dist_q16; /* 0 -> 0 */
    if ((uint32_t)speed != lead_step_q16) {
        lead_step_q16 = (uint32_t)speed;
        lead_dist_q16 = fixmul_u32_u16_shr16((uint32_t)speed << 8, CONFIG_LEAD_Q8);
    }
    const uint32_t pos = sched_position_q16(&sched);
    st.kappa_q32 = sched_kappa_lead_q32(&sched, lead_dist_q16);
    /* Advance by what the motors are told; the last step is only what is left. */
    if (!sched_advance(&sched, (uint32_t)speed))
        run_ended = 1;
    st.s_q16 = sched_position_q16(&sched);
    st.speed_q16 = (int32_t)(st.s_q16 - pos);
}

void control_tick(uint8_t elapsed)
{
    BOARD_PROBE_PORT |= BOARD_PROBE_MASK;
    if (elapsed > 1 && st.late < 0xff00u)
        st.late = (uint16_t)(st.late + elapsed - 1u);
    st.ticks++;
    st.ir = ir_read();
    if (st.mode == CONTROL_DRIVE)
        tick_drive();
    else if (st.mode == CONTROL_RUN)
        tick_run();

    /* kin_lookup is a pure function of κ: while κ holds (a drive, straight stretches, idle)
     * the last result stands. */
    static kin_cmd_t cmd;
    static int32_t cmd_kappa_q32;
    static uint8_t cmd_valid;
    if (!cmd_valid || cmd_kappa_q32 != st.kappa_q32) {
        kin_lookup(st.kappa_q32, &cmd);
        cmd_kappa_q32 = st.kappa_q32;
        cmd_valid = 1;
    }
    servo_stage(cmd.servo_ocr);
    if (st.speed_q16 == 0) {
        motor_off(); /* at once: stopping never waits for the frame */
    } else {
        _Static_assert((int)KIN_LEFT == (int)MOTOR_LEFT && (int)KIN_RIGHT == (int)MOTOR_RIGHT, "side order");
        motor_stage(st.speed_q16 > 0, abs_u32(st.speed_q16), cmd.ratio_q14);
    }
    BOARD_PROBE_PORT &= (uint8_t)~BOARD_PROBE_MASK;
}
