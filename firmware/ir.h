/* IR obstacle sensors: four GPIO inputs with pull-ups, polarity from the robot file.
 * No policy here (debounce and stopping are the control tick's). */
#ifndef IR_H
#define IR_H

#include <stdint.h>

/* Bit i = module i (FL, FR, RL, RR) sees an obstacle. */
enum { IR_FL = 1u << 0, IR_FR = 1u << 1, IR_RL = 1u << 2, IR_RR = 1u << 3 };
enum { IR_FRONT = IR_FL | IR_FR, IR_REAR = IR_RL | IR_RR };

/* Inputs with pull-ups, from .init3. A sensor that comes loose then reads clear when active
 * low and obstacle (the safe side) when active high. */
void ir_safe_init(void);
/* The sensors' polarity (ir.active_low: a low output is an obstacle), a setting. */
void ir_set_active_low(uint8_t low);
/* One sample of all four, 1 = obstacle. */
uint8_t ir_read(void);

#endif
