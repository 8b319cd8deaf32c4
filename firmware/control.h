/* The 50 Hz control tick and the drive modes (docs/firmware.md).
 *
 * The tick rides on the Timer1 overflow, the start of each 20 ms servo frame. That interrupt
 * latches the servo OCRs and motor duty/directions the previous tick staged and counts the
 * frame; the main loop then runs control_tick(), which reads the IR sensors, steps the
 * schedule or the live drive, looks up the servo commands and stages the next frame's.
 * So frame k + 1 is driven, servos and motors alike, by what tick k computed; only stopping
 * (an obstacle, `stop`, the realtime stop byte, the deadman) acts at once. Integer only. */
#ifndef CONTROL_H
#define CONTROL_H

#include <stdint.h>

#include "sched.h"

typedef enum {
    CONTROL_IDLE = 0, /* after reset or `stop`: motors off */
    CONTROL_DRIVE,    /* live `drive R V` or `crab PHI V` under its deadman */
    CONTROL_RUN,      /* executing a schedule */
    CONTROL_PAUSE,    /* run held by `pause` */
    CONTROL_DONE,     /* schedule finished: motors off, servos straight */
    CONTROL_ABORT,    /* run ended by an obstacle (ir.on_clear = "abort") */
    CONTROL_LOWBAT    /* stopped: the battery is below battery.cutoff_v; moving is refused */
} control_mode_t;

/* What the servos are commanded: a curvature, or all wheels parallel (crab). */
enum { CONTROL_STEER_ARC = 0, CONTROL_STEER_CRAB = 1 };

typedef struct {
    uint32_t ticks;      /* control ticks since reset */
    uint8_t mode;        /* control_mode_t */
    uint8_t ir;          /* last IR sample, bit per module (ir.h) */
    uint8_t obstacle;    /* 1 while an obstacle holds the motors off */
    uint8_t steer;       /* CONTROL_STEER_* of the servo commands staged last */
    int32_t steer_value; /* ARC: kappa_q32; CRAB: phi in 0.01 deg */
    int32_t speed_q16;   /* chassis step staged for the next frame (mm/tick·2^16, < 0 reverse) */
    uint32_t s_q8;       /* schedule position (mm·2^8) */
    uint16_t late;       /* frames the tick missed */
} control_state_t;

void control_init(void);
/* Servo frames started since reset (mod 256), counted by the frame interrupt. */
uint8_t control_frames(void);
/* Run once per frame; `frames` = frames started since the previous call (1 unless late). */
void control_tick(uint8_t frames);
const control_state_t *control_state(void);
/* A firmware with encoders: the side speed ratios (Q14, KIN_LEFT/RIGHT) the last tick staged. */
const uint16_t *control_ratio_q14(void);
/* Work for the time between ticks (reading the schedule ahead, checking the built-in image);
 * returns nonzero while there is more of it, so the main loop sleeps only once it is done. */
uint8_t control_idle(void);

/* Commands: LINE_OK or a refusal code (core/line.h); a refusal changes nothing. */
uint8_t control_drive(int32_t kappa_q32, int32_t speed_mm_s);
uint8_t control_crab(int32_t phi_cdeg, int32_t speed_mm_s);
void control_stop(void);
uint8_t control_run(void);
uint8_t control_pause(void);
uint8_t control_resume(void);
/* The settings' part (settings.c, outside the tick): the live drive's speed limit (whole mm/s,
 * at most the robot file's: a live drive faster slows to it), acceleration and deadman (a
 * shorter one cuts the time left); the obstacle hold's clear time and what
 * follows it (1 resume, 0 abort); the servo calibration changed (look the commands up again). */
void control_set_drive(uint16_t max_speed_mm_s, uint16_t accel_mm_s2, uint16_t timeout_ms);
void control_set_obstacle(uint16_t clear_ms, uint8_t resume);
void control_servo_changed(void);
/* A run (stored or built-in) is in progress, paused or aborted by an obstacle. */
uint8_t control_run_active(void);
/* A run of the stored schedule is in progress, paused or held: the EEPROM is being read. */
uint8_t control_reads_stored(void);
/* The built-in schedule's check: SCHED_PENDING while it runs (control_idle), then its verdict. */
uint8_t control_builtin_status(void);

/* Nothing moves the chassis now: no motor step staged and no servo swing left (the gyro's
 * bias at stops, imu.c, adds its own settle). Defined in a build with the gyro only. */
uint8_t control_still(void);
/* The heading hold (OMNIGEN_IMU only; docs/control.md#closed-loop-heading-hold): run once after
 * each tick (main loop, after imu_start), it sets the corrections the next tick adds to its
 * curvature or crab angle from the gyro's heading; the setting turns it off (0: open loop); and
 * whether it held the heading after the last tick (1) or the robot ran open loop (0). ds_q16:
 * the encoders' distance of the pose estimate's last step (pose_ds_q16, mm·2^16) for the
 * cross-track term (with OMNIGEN_ENCODERS; 0 and unused without). */
void control_heading(int32_t ds_q16);
void control_set_loop(uint8_t closed);
uint8_t control_loop_closed(void);

/* The realtime stop (the UART receive interrupt calls it): motors off now, and a latch the
 * tick obeys, so no frame staged before it re-enables them. */
void control_estop_isr(void);

#endif
