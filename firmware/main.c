/* Reset, safe state, watchdog and the main loop; see docs/firmware.md. */
#include "main.h"

#include <avr/interrupt.h>
#include <avr/sleep.h>
#include <avr/wdt.h>

#include "battery.h"
#include "control.h"
#include "hw.h"
#ifdef OMNIGEN_ENCODERS
#include "encoders.h"
#include "pose.h"
#endif
#ifdef OMNIGEN_IMU
#include "imu.h"
#endif
#include "ir.h"
#include "motor.h"
#include "protocol.h"
#include "servo.h"
#include "settings.h"
#include "store.h"
#include "uart.h"

/* .noinit: .init4 clears .bss after .init3 has captured this. */
static uint8_t reset_cause __attribute__((section(".noinit")));

/* First code after any reset, before .data/.bss are set up (so before anything slow): the
 * watchdog may still be running after a watchdog reset, and the motor and servo pins must be
 * safe before anything else happens. Uses no RAM variables but reset_cause (.noinit).
 * .init3 runs after .init2 has set up the stack, so it may call an ordinary function (a
 * naked one in .init3 would defeat -fstack-usage). */
__asm__(".section .init3,\"ax\",@progbits\n\tcall main_early\n\t.text\n");
void main_early(void) __attribute__((used));
void main_early(void)
{
    reset_cause = CPU_RESET_FLAGS;
    CPU_RESET_FLAGS = 0;
    wdt_enable(WDTO_60MS);
    /* simavr 1.6 keeps the 16 ms timer of a watchdog reset running through this change (it
     * compares the new prescaler with itself); a kick restarts it at the new period. */
    wdt_reset();
    motor_safe_init();
    servo_safe_init();
    ir_safe_init();
    BOARD_PROBE_PORT &= (uint8_t)~BOARD_PROBE_MASK;
    BOARD_PROBE_DDR |= BOARD_PROBE_MASK;
}

uint8_t main_reset_cause(void)
{
    return reset_cause;
}

int main(void)
{
    servo_init();
    uart_init();
    battery_init();
    settings_init(); /* the stored calibration, before the first tick looks anything up */
    /* Nothing here is long: the schedules are checked between ticks (control_idle, store_idle),
     * so boot is bounded whatever their size. */
    control_init();
#ifdef OMNIGEN_ENCODERS
    encoders_init(); /* counting from boot: the INTs are enabled by the sei below */
    pose_init();
#endif
#ifdef OMNIGEN_IMU
    imu_init(); /* the bus only: the device is configured from the first tick on */
#endif
    protocol_init(reset_cause);
    uint8_t frames_seen = control_frames();
    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();
    for (;;) {
        const uint8_t frames = control_frames();
        if (frames != frames_seen) {
            control_tick((uint8_t)(frames - frames_seen));
#ifdef OMNIGEN_IMU
            {
                /* the read the tick asked for: its TWI interrupts run after the tick */
                const control_state_t *c = control_state();
                imu_start(control_still(), c->steer, c->steer_value);
            }
#ifdef OMNIGEN_ENCODERS
            /* the next tick's corrections, from the heading imu_start updated and the distance of
             * the pose's last step (the frame that heading was read in: docs/control.md) */
            control_heading(pose_ds_q16());
#else
            control_heading(0); /* the next tick's corrections, from the heading imu_start updated */
#endif
#endif
#ifdef OMNIGEN_ENCODERS
            pose_update(); /* after the gyro's estimate has taken its read */
#endif
            frames_seen = frames;
            protocol_tick();
            /* Fed only here: a stalled timer, a hung tick or a runaway loop resets the MCU
             * within ~60 ms, and reset means motors off, servos straight. */
            wdt_reset();
            continue;
        }
        /* Lines first, then the work between ticks, a small piece at a time. */
        if (protocol_poll() || control_idle() || store_idle() || settings_idle() || battery_idle())
            continue;
        /* Sleep until the next interrupt unless work arrived since the checks above; sei
         * takes effect after the next instruction, so no wake-up is lost in between. */
        cli();
        if (control_frames() == frames_seen && !protocol_has_work()) {
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
