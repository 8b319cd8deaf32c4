/* Servo PWM: Timer1 and Timer3 in fast PWM mode 14 (ICR = 39999, clk/8: 20 ms frames of
 * 0.5 µs ticks, pulse = OCR + 1 ticks). No policy here: the control tick decides, this module
 * clamps every value to the configured pulse limits and writes it at the start of a frame. */
#ifndef SERVO_H
#define SERVO_H

#include <stdint.h>

/* Reset state, from .init3 (no RAM used): both timers running, every servo straight ahead. */
void servo_safe_init(void);
/* After .data/.bss exist, before interrupts: stage straight ahead, enable the frame
 * (Timer1 overflow) interrupt, whose handler is the control tick's (control.c). */
void servo_init(void);
/* OCRs for the next frame (FL, FR, RL, RR); clamped to CONFIG_SERVO_OCR_MIN..MAX. */
void servo_stage(const uint16_t ocr[4]);
/* From the frame interrupt, at the start of a frame: write the staged OCRs. The pulses of the
 * frame have not ended yet (the shortest is ~1000 µs away), so the values shape this frame
 * whole in simavr (OCR applied at once) and the next one on silicon (OCR double-buffered to
 * TOP): never a cut or stretched pulse either way. */
void servo_latch(void);

#endif
