/*
 * omnigen-sim: firmware-in-the-loop harness around libsimavr (docs/harness.md).
 * Shared state and the interfaces between the harness's parts.
 */
#ifndef OMNIGEN_SIM_H
#define OMNIGEN_SIM_H

#include <stdint.h>
#include <stdio.h>

#include "avr_timer.h"
#include "sim_avr.h"
#include "sim_irq.h"

#define MAX_GROUP_PINS 8
#define PIN_NAME_LEN 4 /* "PB5" + NUL */

enum pin_role { ROLE_SERVO, ROLE_MOTOR, ROLE_DIR, ROLE_IR, ROLE_PROBE, ROLE_COUNT };

struct watched_pin;

/* A timer compare unit whose output (OCnx) can drive a watched pin. */
struct oc_source {
    avr_timer_t *timer;
    int comp;               /* AVR_TIMER_COMPA.. */
    int connected;          /* COM bits non-zero at the last look */
    struct watched_pin *pin;
    /* a 16-bit OCR's low-byte write: simavr's handler, which pins.c wraps (ocr_low_write) */
    avr_io_write_t ocr_write;
    void *ocr_write_param;
};

struct watched_pin {
    char name[PIN_NAME_LEN];
    char port; /* 'A'.. */
    int bit;
    enum pin_role role;
    int ch; /* index within its group */
    avr_irq_t *irq;
    struct oc_source oc[2]; /* PB7 is both OC2 and OC1C */
    int n_oc;
    int level;                /* last recorded level */
    uint64_t last_edge_cycle; /* for monotonic exact stamps */

    /* servo: the rising edge of the pulse in progress */
    int have_rise;
    uint64_t rise_cycle;

    /* motor: high time inside the current frame, and the last whole PWM period */
    uint64_t high_cycles;
    uint64_t high_since;      /* valid while level == 1 */
    int have_pwm_rise, have_pwm_fall;
    uint64_t pwm_rise_cycle, pwm_fall_cycle;
    int have_period;          /* a whole period ended in this frame */
    uint64_t period_cycles, pulse_cycles;

    /* ir: the level the harness drives */
    int ir_level;
};

struct pin_group {
    struct watched_pin pins[MAX_GROUP_PINS];
    int count;
};

/* Scripted events, sorted by cycle. */
enum event_kind { EV_IR, EV_UART, EV_RESET, EV_WAKE, EV_PIN };

struct event {
    uint64_t cycle;
    enum event_kind kind;
    int ir_ch, ir_level;      /* EV_IR; EV_PIN: ir_level is the level */
    char pin_port;            /* EV_PIN: the pin --pin-script drives */
    int pin_bit;
    uint8_t *bytes;           /* EV_UART */
    size_t len;
    unsigned order;           /* stable sort */
};

struct harness {
    avr_t *avr;
    const char *elf_path;
    const char *mcu;
    uint32_t freq_hz;
    double time_s; /* < 0: until killed (pty mode) */
    uint64_t end_cycle;
    uint32_t frame_cycles_nominal;

    struct pin_group groups[ROLE_COUNT];
    int ir_idle_level;
    int adc_scripted;          /* some ADC channel has a voltage script */

    struct event *events;
    size_t n_events, next_event;

    const char *eeprom_path;
    int pty_mode;
    int pty_master_fd;
    double pace;               /* --pace: simulated seconds per wall second (pty mode) */
    uint32_t baud;             /* --baud: the firmware's line rate (0: any client rate) */

    FILE *trace;

    /* frame clock for the motor duty aggregation */
    uint64_t frame_start_cycle;

    /* reset bookkeeping */
    int reset_pending;         /* a scripted reset is due */
    const char *reset_cause;   /* set by whoever calls avr_reset */
    int reset_happened;        /* set by the reset hook, cleared by the run loop */
    int in_reset;              /* outputs are being released by a reset */
    unsigned log_events, log_dropped;
    int isr_trace;             /* --isr-trace: an event per interrupt handler run */

    int control;               /* --control: commands on stdin (control.c) */
    volatile int quit_requested; /* `quit` while running paced */
};

extern struct harness H;

/* simavr's core state by name (running, sleeping, done, crashed, stopped, other). */
const char *sim_state_name(int state);

/* trace.c: JSON lines */
void trace_open(const char *path);
void trace_close(void);
void trace_printf(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
void trace_json_bytes(const uint8_t *bytes, size_t len); /* a JSON string, latin-1 */
void trace_logger_install(void);

/* pins.c: watching outputs, driving IR inputs */
int pins_parse_list(enum pin_role role, const char *list, char *err, size_t err_len);
int pins_attach(char *err, size_t err_len);
void pins_after_reset(void);
void pins_release_outputs(void);
void pins_finish(uint64_t end_cycle);
void ir_drive(int ch, int level);
int pins_pwm_on(const struct watched_pin *pin);
int ir_lookup(const char *token); /* index or pin name -> channel, -1 if unknown */
avr_irq_t *pin_input_irq(char port, int bit); /* NULL: the part has no such pin */
/* Drive an input pin from outside from now on (an encoder): kept through PORTx/DDRx writes. */
void pin_drive(char port, int bit, int level);
const char *role_name(enum pin_role role);

/* uart.c: script feed, output lines, pty bridge */
int uart_attach(char *err, size_t err_len);
void uart_queue(const uint8_t *bytes, size_t len, const char *source);
void uart_after_reset(void);
size_t uart_pending_bytes(void);
void uart_finish(void);
int pty_open(char *err, size_t err_len);
void pty_poll(int timeout_ms);
/* The line rate a client set on the pty (termios2: any rate, not only the Bnnn ones); 0 when
 * it cannot be read. In pty_baud.c: <asm/termbits.h> cannot share a unit with <termios.h>. */
uint32_t pty_client_baud(int slave_fd);

/* adc.c: analog inputs */
#define ADC_SUPPLY_MV 5000     /* AVCC and AREF (and VCC) */
int script_load_adc(const char *path, char *err, size_t err_len);
int adc_attach(char *err, size_t err_len);

/* script.c: input files */
int script_load_ir(const char *path, char *err, size_t err_len);
int script_load_pins(const char *path, char *err, size_t err_len);
/* The role of a pin the harness already watches (servo, motor, dir, ir, probe), or NULL. */
const char *watched_role(char port, int bit);

/* quad.c: quadrature edges delivered from outside (the control channel's `quad`) */
/* quad PA PB EDGES CYCLES: 0 and *pending (the pair's signed edges still to come), or -1 and
 * a message in err. */
int quad_command(char **arg, int n, long long *pending, char *err, size_t err_len);
void quad_after_reset(void);            /* avr_reset() emptied the cycle timer pool */

/* eeprom_time.c: a byte being written is durable only after its write time */
void eeprom_time_attach(avr_t *avr, uint16_t eecr);
void eeprom_time_after_reset(void);
void eeprom_time_finish(uint64_t end_cycle);
/* bytes the control channel wrote over: a write in flight there no longer tears them */
void eeprom_time_poked(uint32_t addr, uint32_t len);
int script_load_uart(const char *path, char *err, size_t err_len);
void events_add(struct event ev);
void events_sort(void);

/* mpu6050.c: an MPU-6050 on the TWI bus (--imu, --gyro-dps, --imu-stuck) */
int imu_parse_option(const char *opt, const char *arg, char *err, size_t err_len);
int imu_enabled(void);
int imu_attach(char *err, size_t err_len);
void imu_after_reset(int power);         /* an MCU reset; power: the supply was cut */
int imu_present(void);                   /* --imu: a part answers */
void imu_set_rate(const double dps[3]);  /* the control channel's `gyro` */

/* omnigen_sim.c: the run loop's parts the control channel drives */
int harness_step(void);                           /* one avr_run() and its bookkeeping */
void harness_reset(const char *cause, int power); /* reset pin (power 0) or power cut (1) */
uint8_t *harness_eeprom(uint32_t *size);          /* simavr's EEPROM bytes, NULL if none */

/* control.c: the control channel (docs/harness.md#control-channel) */
void control_open(const char *trace_copy_path); /* the trace goes to the channel's buffer */
void control_hello(void);
const char *control_serve(void);                /* driven run: returns the end reason */
void control_poll(void);                        /* paced run: commands that arrived */
void control_finish(void);
void control_note_tx_byte(uint8_t byte);        /* uart.c: every byte the firmware sent */
void control_note(int what);                    /* an event a `run ... until` may wait for */
enum { NOTE_TX_LINE = 1, NOTE_PWM = 2, NOTE_RESET = 4 };

#endif
