/* The battery (optional: [battery] in the robot file, docs/bringup.md): its voltage through a
 * divider on an ADC pin of port F, read once a tick against AVCC (5 V), filtered; the motor duty
 * scaled by nominal / measured (the division outside the tick, motor_set_battery) and the robot
 * stopped below the cut-off. Without [battery] every function is a no-op and battery_low() is 0. */
#ifndef BATTERY_H
#define BATTERY_H

#include <stdint.h>

void battery_init(void);
/* The settings: compensation on/off, battery.divider (Q4.12), nominal and cut-off voltage (mV). */
void battery_configure(uint8_t compensate, uint16_t divider_q12, uint16_t nominal_mv, uint16_t cutoff_mv);
/* In the tick: take the last conversion into the filter, start the next one. */
void battery_tick(void);
/* Between ticks: the voltage in mV and, when it moved, the duty scale. 1 if it did work. */
uint8_t battery_idle(void);
/* The filtered voltage (mV; 0 without [battery], or before the first conversion). */
uint16_t battery_mv(void);
/* Below the cut-off (filtered, after the first few conversions). */
uint8_t battery_low(void);

#endif
