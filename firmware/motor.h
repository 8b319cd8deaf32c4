/* Drive motors: one 8-bit fast PWM per side (Timer0, Timer2; clk/8, 7812.5 Hz) and four
 * direction pins (high = forward). Stopped = compare output disconnected and pin low: with
 * the output on, OCR = 0 still gives a 1/256 pulse. Duty follows the wheel speed through the
 * motor calibration (wheel speed = full_duty_speed × (OCR + 1)/256), error-diffused across
 * ticks so that the average duty is the requested one, not just the nearest 1/256.
 * A new duty is staged by the tick and latched at the start of the next servo frame together
 * with the servo commands; stopping is immediate, or at the next frame where a run stops by
 * itself. */
#ifndef MOTOR_H
#define MOTOR_H

#include <stdint.h>

enum { MOTOR_LEFT = 0, MOTOR_RIGHT = 1 };

/* Reset state, from .init3 (no RAM used): PWM pins and direction pins outputs, low. */
void motor_safe_init(void);
/* Both motors off now (outputs disconnected, pins low), anything staged dropped; the dither
 * restarts from zero. */
void motor_off(void);
/* Stage the next frame's drive: chassis step (mm per tick · 2^16) and the wheel/chassis
 * speed ratio of each side (Q14), in one direction. */
void motor_stage(uint8_t forward, uint32_t step_q16, const uint16_t ratio_q14[2]);
/* Between ticks: work out the duties of the step and ratios the next motor_stage is expected to
 * get (it then only compares and dithers); 1 if it did work. */
uint8_t motor_prepare(uint32_t step_q16, const uint16_t ratio_q14[2]);
/* Calibration, outside the tick (settings.c, battery.c): a side's gain (its speed over the
 * model's at one duty, Q2.14), the battery's duty scale (nominal / measured voltage, Q2.14) and
 * which modules' direction pins are inverted (bit m). */
void motor_set_gain(uint8_t side, uint16_t gain_q14);
void motor_set_battery(uint16_t scale_q14);
void motor_set_inverted(uint8_t mask);
/* A firmware with encoders: the wheel-speed loop's trims (speed.c; Q2.14, the duty factor's third
 * part, 1 at boot and on a side's new gain), and after it moved one: the duty factors again
 * (between ticks; the tick's cached duties are stale). */
uint16_t *motor_trims_q14(void);
void motor_trim_changed(void);
/* Both motors off at the start of the next frame: the step staged for this one still drives
 * (a run's end or a cusp stops there, its last step cut to the segment's end); the dither
 * restarts from zero. */
void motor_off_at_frame(void);
/* From the frame interrupt: apply what was staged. */
void motor_latch(void);
/* Duty counts (of 256, 0 = off) each side got at the last motor_stage / motor_off. */
uint16_t motor_counts(uint8_t side);

#endif
