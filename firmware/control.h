/* The 50 Hz control tick and the drive modes (docs/firmware.md).
 *
 * The tick rides on the Timer1 overflow, the start of each 20 ms servo frame. That interrupt
 * latches the servo OCRs and motor duty/directions the previous tick staged and counts the
 * frame; the main loop then runs control_tick(), which reads the IR sensors, steps the
 * schedule or the live drive, looks up the tables and stages the next frame's commands.
 * So frame k + 1 is driven, servos and motors alike, by what tick k computed; only stopping
 * (an obstacle, `stop`, the deadman) acts at once. Integer only. */
#ifndef CONTROL_H
#define CONTROL_H

#include <stdint.h>

typedef enum {
    CONTROL_IDLE = 0, /* after reset or `stop`: motors off */
    CONTROL_DRIVE,    /* live `drive R V` under its deadman */
    CONTROL_RUN,      /* executing the stored schedule */
    CONTROL_PAUSE,    /* run held by `pause` */
    CONTROL_DONE,     /* schedule finished: motors off, servos straight */
    CONTROL_ABORT     /* run ended by an obstacle (ir.on_clear = "abort") */
} control_mode_t;

typedef struct {
    uint32_t ticks;      /* control ticks since reset */
    uint8_t mode;        /* control_mode_t */
    uint8_t ir;          /* last IR sample, bit per module (ir.h) */
    uint8_t obstacle;    /* 1 while an obstacle holds the motors off */
    int32_t kappa_q32;   /* curvature of the servo commands staged last */
    int32_t speed_q16;   /* chassis step staged for the next frame (mm/tick·2^16, < 0 reverse) */
    uint32_t s_q16;      /* schedule position (mm·2^16) */
    uint16_t late;       /* frames the tick missed */
} control_state_t;

void control_init(void);
/* Servo frames started since reset (mod 256), counted by the frame interrupt. */
uint8_t control_frames(void);
/* Run once per frame; `frames` = frames started since the previous call (1 unless late). */
void control_tick(uint8_t frames);
const control_state_t *control_state(void);
/* Work for the time between ticks (reading the schedule ahead); returns nonzero while there is
 * more of it, so the main loop sleeps only once it is done. */
uint8_t control_idle(void);

/* Commands: LINE_OK or a refusal code (core/line.h); a refusal changes nothing. */
uint8_t control_drive(int32_t kappa_q32, int32_t speed_mm_s);
void control_stop(void);
uint8_t control_run(void);
uint8_t control_pause(void);
uint8_t control_resume(void);

#endif
