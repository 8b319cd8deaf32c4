/* The control tick and the drive modes; see control.h and docs/firmware.md. */
#include "control.h"

#include <avr/interrupt.h>

#include "battery.h"
#include "fixmul.h"
#include "hw.h"
#include "ir.h"
#ifdef OMNIGEN_IMU
#include "heading.h"
#include "imu.h"
#ifdef OMNIGEN_ENCODERS
#include "track.h"
#endif
#endif
#include "kin.h"
#include "line.h"
#include "motor.h"
#include "progmem.h"
#include "run_limits.h"
#include "sched.h"
#include "schedule.h"
#include "servo.h"
#include "store.h"
#include "swing.h"
#include "tables.h"
#include "upload.h"

/* The built-in image's check runs between ticks after reset: so many bytes a call. */
enum { BUILTIN_CHECK_BYTES = 32 };

/* The tick rate (config.h, omnigen.target.TICK_HZ) in the forms the conversions take. */
enum {
    TICK_MS = 1000u / CONFIG_TICK_HZ,                          /* ms per tick */
    HALF_TICK_HZ = CONFIG_TICK_HZ / 2u,
};
#define TICKS2_PER_S2 ((uint32_t)CONFIG_TICK_HZ * CONFIG_TICK_HZ)
_Static_assert(1000u % CONFIG_TICK_HZ == 0 && CONFIG_TICK_HZ % 2u == 0, "whole ms per tick, an even rate");

static control_state_t st;
static volatile uint8_t frames;
static volatile uint8_t estop_seq; /* realtime stops seen by the receive interrupt */
static uint8_t estop_seen;         /* ... and acted on here */
/* live drive */
static uint8_t live_steer;
static int32_t live_value;      /* kappa_q32 or phi_cdeg */
static int32_t target_q16;      /* requested chassis step, signed */
static uint16_t deadman_ticks;  /* ticks left before it stops by itself */
/* The servos' swing (core/swing.h, the one rule; twin: omnigen.twin.control.swing_ticks): the servo
 * target the tick staged last, and the ticks left before the servos have reached it. Counted
 * down every tick whatever the mode; a live drive keeps its motors off while it lasts. */
static const swing_params_t swing = {
    .full_ticks = CONFIG_SETTLE_TICKS,
    .free_cdeg = CONFIG_SWING_FREE_CDEG,
    .dead_q16 = CONFIG_SWING_DEAD_Q16,
    .q16_per_cdeg = CONFIG_SWING_Q16_PER_CDEG,
};
static uint8_t swing_steer;
static int32_t swing_value;
static uint8_t swing_left;
/* obstacle hold */
static uint16_t clear_ticks;    /* consecutive clear samples of the sensors that held */
static uint8_t hold_facing;
/* the settings (settings.c): live drive limits, the obstacle hold */
static uint16_t drive_max_mm_s = CONFIG_MAX_SPEED_MM_S;
static int32_t drive_accel_q16 = CONFIG_ACCEL_STEP_Q16;
static uint16_t drive_timeout_ticks = CONFIG_DRIVE_TIMEOUT_TICKS;
static uint16_t ir_clear_ticks = CONFIG_IR_CLEAR_TICKS;
static uint8_t on_clear_resume = CONFIG_IR_ON_CLEAR_RESUME;
/* The servo commands of the last (steer, value), a pure function of them and the calibration,
 * and those of the (steer, value) the next tick is expected to have (prepared between ticks). */
static kin_cmd_t cmd, cmd_ahead;
static int32_t cmd_value, ahead_value;
static uint8_t cmd_steer = 0xff, ahead_steer = 0xff;
/* run */
static uint8_t sched_valid;     /* a run was started: pause/resume apply */
static uint8_t run_stored;      /* ... from the stored schedule (its reads are EEPROM reads) */
static uint8_t run_stopped;     /* the run stopped by itself this tick (a cusp's settle, the end) */
/* The run's schedule state, and a copy the time between ticks has already stepped one tick on
 * (ahead_ok): the tick takes it when nothing touched the state meanwhile (a hold, a start), the
 * same result it would compute, computed earlier. */
static sched_t sched_buf[2];
static sched_t *sched = &sched_buf[0], *sched_ahead = &sched_buf[1];
static sched_out_t ahead_out;
static uint8_t ahead_ok;
static sched_check_t builtin_check;

#ifdef OMNIGEN_IMU
/* The heading hold (core/heading.h, docs/control.md#closed-loop-heading-hold): its constants come
 * from config.h, which states them for the robot file's [imu] (omnigen.plan.firmware_config). */
#ifndef HEADING_YAW_MUL
#error "OMNIGEN_IMU without the robot file's [imu]: config.h states the heading hold's constants for its gyro"
#endif
_Static_assert(HEADING_KAPPA_LAG <= HEADING_KAPPA_LAG_MAX, "the pre-steer's ticks fit the curvature's history");
/* |planned kappa · step| · yaw_mul stays within int64 (heading_yaw) */
_Static_assert((((int64_t)KIN_KAPPA_MAX_Q32 * (int64_t)CONFIG_MAX_STEP_Q16) >> 16) < INT64_MAX / HEADING_YAW_MUL,
               "the planned yaw's product fits int64");
_Static_assert(HEADING_DKAPPA_MAX_Q32 < KIN_KAPPA_MAX_Q32, "a correction within the tables' range");
static const heading_params_t heading_params = {
    .yaw_mul = HEADING_YAW_MUL,
    .gain_mul = HEADING_GAIN_MUL,
    .dkappa_max_q32 = HEADING_DKAPPA_MAX_Q32,
    .phi_mul = HEADING_PHI_MUL,
    .dphi_max_cdeg = HEADING_DPHI_MAX_CDEG,
    .dphi_step_cdeg = HEADING_DPHI_STEP_CDEG,
    .cdeg_mul = HEADING_CDEG_MUL,
    .kappa_lag = HEADING_KAPPA_LAG,
};
static heading_t hdg;
#ifdef OMNIGEN_ENCODERS
/* The cross-track estimate (core/track.h, docs/control.md#cross-track): config.h's constants. */
static const track_params_t track_params = {
    .track_mul = TRACK_MUL,
    .e_max = TRACK_E_MAX,
    .approach_mul = TRACK_APPROACH_MUL,
    .y_max_q16 = TRACK_Y_MAX_Q16,
};
_Static_assert((int64_t)((TRACK_E_MAX + 255) >> TRACK_E_SHIFT) * TRACK_MUL < (1LL << 31)
               && (int64_t)((TRACK_Y_MAX_Q16 + 255) >> TRACK_Y_SHIFT) * TRACK_APPROACH_MUL < (1LL << 31),
               "the cross-track products fit int32 (core/track.h)");
_Static_assert(TRACK_DS_MAX_Q16 > CONFIG_MAX_STEP_Q16, "a tick's distance within the cross-track's clamp");
static track_t trk;
#define TRACK_APPROACH() track_approach(&trk, &track_params)
#else
#define TRACK_APPROACH() 0
#endif
static uint8_t loop_enabled = 1; /* the setting: 0 = open loop */
static uint8_t loop_closed;      /* the last control_heading held the heading */
/* What the next tick adds to its planned curvature / crab angle (set between ticks), and what
 * the last one added to st.steer_value (so the plan's value is known again after it). */
static int32_t corr_arc, corr_crab, corr_used;

__attribute__((always_inline)) static inline int32_t corr_of(uint8_t steer)
{
    return steer == CONTROL_STEER_CRAB ? corr_crab : corr_arc;
}

/* In the tick: the planned steering just set in st, corrected. */
__attribute__((always_inline)) static inline void correct(void)
{
    corr_used = corr_of(st.steer);
    st.steer_value += corr_used;
}

uint8_t control_loop_closed(void)
{
    return loop_closed;
}

void control_set_loop(uint8_t closed)
{
    loop_enabled = closed;
}

void control_heading(int32_t ds_q16)
{
    const uint32_t measured = (uint32_t)imu_heading();
    const uint8_t f = imu_flags();
    const uint8_t moving = st.mode == CONTROL_DRIVE || st.mode == CONTROL_RUN || st.mode == CONTROL_PAUSE
                           || st.mode == CONTROL_ABORT;
    /* open loop: no gyro (not up, failed, no bias yet), the setting, or nothing to hold */
    if (!loop_enabled || !imu_bias_ready() || !(f & IMU_READY) || (f & IMU_FAULT) || !moving) {
        heading_reset(&hdg, measured);
#ifdef OMNIGEN_ENCODERS
        track_reset(&trk);
#endif
        if (control_run_active()) /* restarted mid-run: the schedule's start is not known */
            hdg.anchored = 0;
        loop_closed = 0;
    } else {
        /* A run's crab segment may carry the plan's heading there (docs/schedule.md): the one this
         * tick drove, if the segment the schedule stands in is still that crab (a cusp's tick has
         * entered the next already). */
        const int32_t planned = st.steer_value - corr_used;
        const struct sched_seg *g = sched->seg;
        const uint8_t has_plan = control_run_active() && st.steer == CONTROL_STEER_CRAB
                                 && (g->flags & (SCHED_KIND_MASK | SCHED_FLAG_HEADING))
                                        == (SCHED_KIND_CRAB | SCHED_FLAG_HEADING)
                                 && g->a == planned;
        heading_step(&hdg, &heading_params, measured, st.steer, planned, st.speed_q16, has_plan,
                     has_plan ? g->b : 0, TRACK_APPROACH());
#ifdef OMNIGEN_ENCODERS
        /* the offset the error just corrected drove over the encoders' last step (the same frame:
         * the heading read and the counts both lag two frames), for the next approach */
        track_step(&trk, &track_params, st.steer == CONTROL_STEER_CRAB, (int32_t)(measured - hdg.ref), ds_q16);
#else
        (void)ds_q16;
#endif
        loop_closed = 1;
    }
    corr_arc = hdg.dkappa_q32;
    corr_crab = hdg.dphi_cdeg;
}
#define CORR_OF(steer) corr_of(steer)
#define CORRECT() correct()
#define CORR_NONE() (corr_used = 0)
#else
#define CORR_OF(steer) 0
#define CORRECT() ((void)0)
#define CORR_NONE() ((void)0)
#endif

static uint8_t read_builtin(uint16_t offset)
{
    return CORE_READ_U8(&SCHEDULE_IMAGE[offset]);
}

static uint32_t abs_u32(int32_t v)
{
    return v < 0 ? 0u - (uint32_t)v : (uint32_t)v;
}

/* Start of a servo frame: apply what the last tick staged, then let the main loop tick. A
 * realtime stop the tick has not yet seen keeps the motors off whatever was staged. */
ISR(TIMER1_OVF_vect)
{
    servo_latch();
    if (estop_seq == estop_seen)
        motor_latch();
    frames++;
}

void control_estop_isr(void)
{
    motor_off();
    estop_seq++;
}

uint8_t control_frames(void)
{
    return frames;
}

void control_init(void)
{
    st.mode = CONTROL_IDLE;
    motor_off();
    /* after a reset the servos may be anywhere: the whole range before a drive moves */
    swing_steer = CONTROL_STEER_ARC;
    swing_value = 0;
    swing_left = CONFIG_SETTLE_TICKS;
    /* straight ahead with the calibration in force (settings_init ran): from the first frame on */
    kin_lookup(0, &cmd);
    cmd_steer = CONTROL_STEER_ARC;
    cmd_value = 0;
    servo_stage(cmd.servo_ocr);
    /* The built-in image is checked between ticks (control_idle): bounded whatever its size. */
    sched_check_begin(&builtin_check, SCHEDULE_IMAGE_BYTES);
}

static uint32_t step_of(uint32_t speed_mm_s);

void control_set_drive(uint16_t max_speed_mm_s, uint16_t accel_mm_s2, uint16_t timeout_ms)
{
    drive_max_mm_s = max_speed_mm_s;
    /* mm/s² -> mm/tick²·2^16 = a·2^16 / TICK_HZ², rounded, at least 1 (outside the tick) */
    const uint32_t a = ((uint32_t)accel_mm_s2 * 65536u + TICKS2_PER_S2 / 2u) / TICKS2_PER_S2;
    drive_accel_q16 = a ? (int32_t)a : 1;
    drive_timeout_ticks = (uint16_t)((timeout_ms + TICK_MS - 1u) / TICK_MS);
    /* What runs obeys at once: a live drive or crab faster than the new limit slows to it (the
     * ramp's deceleration from the next tick on), and a shorter deadman cuts the time left. */
    const int32_t max_step = (int32_t)step_of(max_speed_mm_s);
    if (target_q16 > max_step)
        target_q16 = max_step;
    else if (target_q16 < -max_step)
        target_q16 = -max_step;
    if (deadman_ticks > drive_timeout_ticks)
        deadman_ticks = drive_timeout_ticks;
}

void control_set_obstacle(uint16_t clear_ms, uint8_t resume)
{
    const uint16_t ticks = (uint16_t)((clear_ms + TICK_MS - 1u) / TICK_MS);
    ir_clear_ticks = ticks ? ticks : 1;
    on_clear_resume = resume;
}

void control_servo_changed(void)
{
    cmd_steer = ahead_steer = 0xff; /* the next tick looks the servo commands up again */
}

uint8_t control_run_active(void)
{
    return st.mode == CONTROL_RUN || st.mode == CONTROL_PAUSE || st.mode == CONTROL_ABORT;
}

uint8_t control_reads_stored(void)
{
    return run_stored && control_run_active();
}

uint8_t control_builtin_status(void)
{
    return builtin_check.status;
}

#ifdef OMNIGEN_IMU
uint8_t control_still(void)
{
    return st.speed_q16 == 0 && swing_left == 0;
}
#endif

const control_state_t *control_state(void)
{
    return &st;
}

#ifdef OMNIGEN_ENCODERS
const uint16_t *control_ratio_q14(void)
{
    return cmd.ratio_q14;
}
#endif

static int32_t ramp(int32_t speed, int32_t target);

static uint8_t steer_of(uint8_t flags)
{
    return (flags & SCHED_KIND_MASK) == SCHED_KIND_CRAB ? CONTROL_STEER_CRAB : CONTROL_STEER_ARC;
}

static int32_t speed_of(const sched_out_t *out)
{
    return out->flags & SCHED_FLAG_REVERSE ? -(int32_t)out->ds_q16 : (int32_t)out->ds_q16;
}

/* The next tick's work, as far as it is known now (no obstacle, no command in between): the
 * schedule stepped on a copy, the servo commands and the motor duty it will need. Each is a
 * cache the tick compares against its own inputs, so a tick's result never depends on it. */
static uint8_t prepare(void)
{
    if (st.mode == CONTROL_RUN && !ahead_ok && sched->state != SCHED_END) {
        sched_copy(sched_ahead, sched);
        (void)sched_tick(sched_ahead, CONFIG_LEAD_Q8, &ahead_out);
        ahead_ok = 1;
        return 1;
    }
    uint8_t steer = st.steer;
    int32_t value = st.steer_value, speed = st.speed_q16;
    if (st.mode == CONTROL_RUN && ahead_ok) {
        steer = steer_of(ahead_out.flags);
        value = ahead_out.a + CORR_OF(steer);
        speed = speed_of(&ahead_out);
    } else if (st.mode == CONTROL_DRIVE && !swing_left) {
        steer = live_steer;
        value = live_value + CORR_OF(steer);
        speed = ramp(st.speed_q16, target_q16);
    } else {
        return 0;
    }
    const kin_cmd_t *c = &cmd;
    if (steer != cmd_steer || value != cmd_value) {
        if (steer != ahead_steer || value != ahead_value) {
            if (steer == CONTROL_STEER_CRAB)
                kin_crab(value, &cmd_ahead);
            else
                kin_lookup(value, &cmd_ahead);
            ahead_steer = steer;
            ahead_value = value;
            return 1;
        }
        c = &cmd_ahead;
    }
    return speed != 0 && motor_prepare(abs_u32(speed), c->ratio_q14);
}

uint8_t control_idle(void)
{
    if (builtin_check.status == SCHED_PENDING) {
        (void)sched_check_step(&builtin_check, &run_limits, read_builtin, BUILTIN_CHECK_BYTES);
        return 1;
    }
    if ((st.mode == CONTROL_RUN || st.mode == CONTROL_PAUSE) && sched_prefetch(sched))
        return 1;
    return prepare();
}

/* Motors off at once, no ramp: a command or an obstacle must not coast on under power. The
 * obstacle hold stays: only ir.clear_ms of continuous clear ends it. */
static void halt(uint8_t mode)
{
    st.mode = mode;
    st.speed_q16 = 0;
    target_q16 = 0;
    motor_off();
}

/* mm/s -> mm/tick·2^16 = v·2^16/TICK_HZ = v·2^15/(TICK_HZ/2), rounded; one division per
 * command. */
static uint32_t step_of(uint32_t speed_mm_s)
{
    return ((speed_mm_s << 15) + HALF_TICK_HZ / 2u) / HALF_TICK_HZ;
}

/* A live command: `steer`, `value`, the chassis step signed. A switch between arc and crab
 * stops the motors at once; the tick keeps them off while the servos swing (the swing rule). */
static void live(uint8_t steer, int32_t value, int32_t target)
{
    if (st.steer != steer) { /* the servos swing from one kind of steering to the other */
        st.speed_q16 = 0;
        motor_off();
    }
    st.mode = CONTROL_DRIVE;
    live_steer = steer;
    live_value = value;
    target_q16 = target;
    deadman_ticks = drive_timeout_ticks;
}

uint8_t control_drive(int32_t kappa_q32, int32_t speed_mm_s)
{
    const uint32_t v = abs_u32(speed_mm_s);
    if (abs_u32(kappa_q32) > KIN_KAPPA_MAX_Q32)
        return LINE_ERR_RADIUS;
    if (v > drive_max_mm_s)
        return LINE_ERR_SPEED;
    if (battery_low() && v)
        return LINE_ERR_LOW_BATTERY;
    const uint32_t step = step_of(v);
    kin_cmd_t cmd;
    kin_lookup(kappa_q32, &cmd);
    const uint16_t ratio = cmd.ratio_q14[KIN_LEFT] > cmd.ratio_q14[KIN_RIGHT] ? cmd.ratio_q14[KIN_LEFT]
                                                                              : cmd.ratio_q14[KIN_RIGHT];
    if (fixmul_u32_u16_shr16(step << 2, ratio) > CONFIG_MAX_WHEEL_STEP_Q16)
        return LINE_ERR_WHEEL_SPEED;
    live(CONTROL_STEER_ARC, kappa_q32, speed_mm_s < 0 ? -(int32_t)step : (int32_t)step);
    return LINE_OK;
}

uint8_t control_crab(int32_t phi_cdeg, int32_t speed_mm_s)
{
    const uint32_t v = abs_u32(speed_mm_s);
    if (abs_u32(phi_cdeg) > (uint32_t)KIN_CRAB_MAX_CDEG)
        return LINE_ERR_CRAB_ANGLE;
    if (v > drive_max_mm_s)
        return LINE_ERR_SPEED;
    if (battery_low() && v)
        return LINE_ERR_LOW_BATTERY;
    const uint32_t step = step_of(v);
    if (step > CONFIG_MAX_WHEEL_STEP_Q16) /* every wheel at the chassis speed */
        return LINE_ERR_WHEEL_SPEED;
    live(CONTROL_STEER_CRAB, phi_cdeg, speed_mm_s < 0 ? -(int32_t)step : (int32_t)step);
    return LINE_OK;
}

void control_stop(void)
{
    estop_seen = estop_seq; /* a realtime stop is acted on by this one */
    halt(CONTROL_IDLE);
}

uint8_t control_run(void)
{
    /* The uploaded schedule when one is stored and valid (store.c), else the built-in one;
     * none while an upload writes the EEPROM (reading it then would stall for each byte). */
    if (store_busy())
        return LINE_ERR_UPLOAD_BUSY;
    if (battery_low())
        return LINE_ERR_LOW_BATTERY;
    sched_read_fn source = store_schedule();
    switch (store_sched_state()) {
    case STORE_SCHED_CHECKING:
        return LINE_ERR_SCHED_CHECKING;
    case STORE_SCHED_BAD: /* a stored schedule that failed its check is not replaced silently */
        return upload_code(store_sched_code());
    case STORE_SCHED_OK:
        break;
    default: /* none stored: the built-in one, once its check passed */
        if (builtin_check.status != SCHED_OK)
            return upload_code(builtin_check.status);
        source = read_builtin;
    }
    run_stored = source != read_builtin;
    sched_open(sched, source);
    sched_start(sched, CONFIG_SETTLE_TICKS);
    ahead_ok = 0;
    sched_valid = 1;
    motor_off();
    st.speed_q16 = 0;
    st.mode = CONTROL_RUN;
    st.s_q8 = 0;
    return LINE_OK;
}

uint8_t control_pause(void)
{
    if (st.mode != CONTROL_RUN)
        return LINE_ERR_NOT_RUNNING;
    halt(CONTROL_PAUSE);
    sched_hold(sched);
    ahead_ok = 0;
    return LINE_OK;
}

uint8_t control_resume(void)
{
    if ((st.mode != CONTROL_PAUSE && st.mode != CONTROL_ABORT) || !sched_valid)
        return LINE_ERR_NOT_PAUSED;
    if (battery_low())
        return LINE_ERR_LOW_BATTERY;
    st.mode = CONTROL_RUN;
    return LINE_OK;
}

/* Obstacles. The first sample of a sensor facing the way the robot goes holds the motors off;
 * the hold ends only after CONFIG_IR_CLEAR_TICKS clear samples in a row of the sensors that
 * held, counted every tick whatever the mode (a pause, a stop or a new command does not end
 * it). Returns 1 while the motors must stay off. */
static void obstacle_track(void)
{
    if (!st.obstacle)
        return;
    if (st.ir & hold_facing)
        clear_ticks = 0;
    else if (clear_ticks != 0xffffu)
        clear_ticks++;
}

static uint8_t obstacle_holds(uint8_t facing) __attribute__((noinline));

static uint8_t obstacle_holds(uint8_t facing)
{
    if (st.ir & facing) {
        st.obstacle = 1;
        hold_facing = facing;
        clear_ticks = 0;
        return 1;
    }
    if (!st.obstacle)
        return 0;
    if (clear_ticks < ir_clear_ticks)
        return 1;
    st.obstacle = 0;
    if (on_clear_resume)
        return 0;
    halt(st.mode == CONTROL_RUN ? CONTROL_ABORT : CONTROL_IDLE);
    return 1;
}

static uint8_t facing_of(int32_t heading)
{
    return heading > 0 ? IR_FRONT : heading < 0 ? IR_REAR : 0;
}

/* Chassis step toward the target by at most the drive acceleration per tick (drive.accel_mm_s2,
 * a setting). A reversal stops at zero for one tick first: the obstacle check then looks the
 * new way before the motors ever turn that way. */
static int32_t ramp(int32_t speed, int32_t target)
{
    const int32_t a = drive_accel_q16;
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
    st.steer = live_steer;
    st.steer_value = live_value;
    CORRECT();
    if (obstacle_holds(facing_of(st.speed_q16 != 0 ? st.speed_q16 : target_q16))) {
        st.speed_q16 = 0; /* motors off in this tick, not at the next frame (control_tick) */
        return;
    }
    st.speed_q16 = ramp(st.speed_q16, target_q16);
}

/* A run stops by itself at a cusp and at its end: the tick that reached the segment's end
 * staged that last (cut) step for the frame now starting, so the motors stop at the next frame,
 * not at once (control_tick); stops for a command or an obstacle stay immediate. */
static void tick_run(void)
{
    if (sched->state == SCHED_END) { /* the last step drives this frame */
        st.mode = CONTROL_DONE;
        st.speed_q16 = 0;
        target_q16 = 0;
        run_stopped = 1;
        st.steer = CONTROL_STEER_ARC;
        st.steer_value = 0;
        CORR_NONE();
        return;
    }
    if (sched->state == SCHED_DRIVE
        && obstacle_holds(sched_flags(sched) & SCHED_FLAG_REVERSE ? IR_REAR : IR_FRONT)) {
        sched_hold(sched);
        ahead_ok = 0;
        st.speed_q16 = 0; /* motors off in this tick (control_tick) */
        return;
    }
    sched_out_t out;
    if (ahead_ok) { /* stepped between ticks already: take that state */
        sched_t *const was = sched;
        sched = sched_ahead;
        sched_ahead = was;
        out = ahead_out;
        ahead_ok = 0;
    } else {
        (void)sched_tick(sched, CONFIG_LEAD_Q8, &out);
    }
    st.steer = steer_of(out.flags);
    st.steer_value = out.a;
    CORRECT();
    st.speed_q16 = speed_of(&out);
    st.s_q8 = sched_position_q8(sched);
    run_stopped = out.ds_q16 == 0; /* settling at a cusp */
}

void control_tick(uint8_t elapsed)
{
    BOARD_PROBE_PORT |= BOARD_PROBE_MASK;
    if (elapsed > 1 && st.late < 0xff00u)
        st.late = (uint16_t)(st.late + elapsed - 1u);
    st.ticks++;
    st.ir = ir_read();
    if (estop_seq != estop_seen) /* the realtime stop byte arrived since the last tick */
        control_stop();
    battery_tick();
    if (battery_low() && (st.mode == CONTROL_DRIVE || st.mode == CONTROL_RUN))
        halt(CONTROL_LOWBAT);
    obstacle_track();
    run_stopped = 0;
    if (st.mode == CONTROL_DRIVE)
        tick_drive();
    else if (st.mode == CONTROL_RUN)
        tick_run();

    /* The swing rule: a new servo target needs the time its swing takes (core/swing.h), on top
     * of what is left of the last one. A run settles by its own schedule (its start settles the
     * whole range; its cusps as planned); a live drive waits here. */
    /* (arc to arc needs none: not even looked at, so a run's curvature changes cost nothing; nor
     * does a crab change within a tick's turn, the heading hold's every tick: no call for it) */
    if (st.steer != swing_steer || st.steer == CONTROL_STEER_CRAB) {
        if (!swing_free(&swing, swing_steer, swing_value, st.steer, st.steer_value)) {
            const uint8_t need = swing_ticks(&swing, swing_steer, swing_value, st.steer, st.steer_value);
            if (need > swing_left)
                swing_left = need;
        }
        swing_steer = st.steer;
        swing_value = st.steer_value;
    }
    if (swing_left) {
        swing_left--;
        if (st.mode == CONTROL_DRIVE)
            st.speed_q16 = 0;
    }

    /* The servo commands are a pure function of (steer, value) and the calibration: while they
     * hold (a drive, straight stretches, idle) the last result stands. */
    if (cmd_steer != st.steer || cmd_value != st.steer_value) {
        if (ahead_steer == st.steer && ahead_value == st.steer_value) /* prepared between ticks */
            cmd = cmd_ahead;
        else if (st.steer == CONTROL_STEER_CRAB)
            kin_crab(st.steer_value, &cmd);
        else
            kin_lookup(st.steer_value, &cmd);
        cmd_steer = st.steer;
        cmd_value = st.steer_value;
    }
    servo_stage(cmd.servo_ocr);
    if (st.speed_q16 == 0) {
        if (run_stopped)
            motor_off_at_frame(); /* the run's last step drives out its frame (tick_run) */
        else
            motor_off(); /* at once: a command or an obstacle never waits for the frame */
    } else {
        _Static_assert((int)KIN_LEFT == (int)MOTOR_LEFT && (int)KIN_RIGHT == (int)MOTOR_RIGHT, "side order");
        motor_stage(st.speed_q16 > 0, abs_u32(st.speed_q16), cmd.ratio_q14);
    }
#ifdef OMNIGEN_IMU
    imu_tick(); /* last: the outputs are staged; the bus work starts after the tick (imu_start) */
#endif
    BOARD_PROBE_PORT &= (uint8_t)~BOARD_PROBE_MASK;
}
