/*
 * omnigen-sim: runs an AVR ELF in simavr and writes what its pins and UART do as a JSON-lines
 * trace (docs/harness.md). Unpaced by default; --pty bridges USART0 to a pseudo-terminal
 * and runs paced to real time until killed.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <signal.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#ifdef __linux__
#include <sys/prctl.h>
#endif
#include <time.h>
#include <unistd.h>

#include "avr_eeprom.h"
#include "avr_extint.h"
#include "avr_watchdog.h"
#include "sim.h"
#include "sim_elf.h"

/* The reset flags register (MCUCSR, MCUSR): simavr's cores do not declare it, so the harness
 * sets PORF and EXTRF itself, at the data address --reset-flags gives (omnigen.run.harness passes
 * the part module's; the ATmega128's when --mcu is atmega128 and nothing is given). */
#define RESET_FLAG_PORF 0
#define RESET_FLAG_EXTRF 1
#define M128_RESET_FLAGS 0x54
#define M128_EECR 0x3C

#define PACE_INTERVAL_US 1000 /* pty mode: pty polled and clock compared every 1 ms sim */
#define TRACE_FLUSH_INTERVAL_S 0.2
#define MAX_JUMP0_EVENTS 100 /* a firmware caught in a loop of them would flood the trace */

struct harness H = {.pty_master_fd = -1};

static volatile sig_atomic_t stop_requested;
static avr_watchdog_t *watchdog;
static unsigned reset_flags_addr; /* 0: none */
static unsigned eecr_addr;        /* 0: simavr's EEPROM timing as it is */

static void usage(FILE *out)
{
    fputs("usage: omnigen-sim --elf FILE (--time-s T | --pty) [options]\n"
          "  --elf FILE          firmware ELF\n"
          "  --mcu NAME          simavr core, default atmega128\n"
          "  --reset-flags ADDR  data address of MCUCSR/MCUSR (atmega128: 0x54)\n"
          "  --eecr ADDR         data address of EECR: EEPROM write time (atmega128: 0x3C)\n"
          "  --freq HZ           default 16000000\n"
          "  --time-s T          simulated seconds to run (unpaced)\n"
          "  --servo PINS        default PB5,PB6,PE3,PE4 ('none' for no pins)\n"
          "  --motor PINS        default PB4,PB7\n"
          "  --dir PINS          default PC0,PC1,PC2,PC3\n"
          "  --ir PINS           default PA0,PA1,PA2,PA3 (driven inputs)\n"
          "  --probe PINS        default none (raw edges)\n"
          "  --frame-us US       motor duty window when servo 0 is silent, default 20000\n"
          "  --ir-scenario FILE  lines 't_s sensor level'\n"
          "  --ir-idle 0|1       IR input level when not driven by the scenario, default 1\n"
          "  --uart-script FILE  lines 't_s<TAB>text' (C escapes: \\n \\r \\t \\0 \\\\ \\xNN)\n"
          "  --adc-script FILE   lines 't_s channel millivolts' (ADC0..7, linear between lines)\n"
          "  --pin-script FILE   lines 't_s PXn 0|1': input pins driven from outside (encoders)\n"
          "  --eeprom FILE       raw EEPROM image: loaded if present, saved at exit\n"
          "  --reset-at T        reset the MCU (reset pin) at T seconds; repeatable\n"
          "  --trace FILE        JSON-lines trace, default stdout ('-')\n"
          "  --pty               bridge USART0 to a new pty (path printed first), paced\n"
          "  --pace X            pty: simulated seconds per wall second, default 1 (a client\n"
          "                      that times against the simulated clock can run faster)\n"
          "  --baud N            pty: the firmware's line rate; input from a client that set\n"
          "                      another rate on the pty is dropped, with a warning\n"
          "  --isr-trace         an 'isr' event per interrupt: vector, first and last cycle\n"
          "  --control           take commands on stdin, answer on stdout (docs/harness.md)\n"
          "  --imu ADDR          an MPU-6050 on the TWI bus at ADDR (e.g. 0x68)\n"
          "  --gyro-dps R        its measured rate: Z, or X,Y,Z in deg/s (default 0)\n"
          "  --imu-stuck         the TWI bus stuck (SDA low): no START completes\n",
          out);
}

static void die_usage(const char *fmt, ...) __attribute__((format(printf, 1, 2), noreturn));
static void die_usage(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    fputs("omnigen-sim: error: ", stderr);
    vfprintf(stderr, fmt, ap);
    fputc('\n', stderr);
    va_end(ap);
    exit(2);
}

/* Interrupt handlers as they run: simavr keeps the vectors being served on a stack (entered
 * when it vectors, left at reti). One event per handler, from the cycle of the instruction before
 * the vectoring to the cycle after its reti: what a timed window may subtract. */
static void isr_watch(uint64_t before)
{
    static uint8_t depth;
    static uint8_t vector[8];
    static uint64_t start[8];
    const uint8_t now = H.avr->interrupts.running_ptr;
    while (depth < now && depth < 8) {
        vector[depth] = H.avr->interrupts.running[depth]->vector;
        start[depth] = before;
        depth++;
    }
    while (depth > now) {
        depth--;
        trace_printf("{\"t\":%llu,\"ev\":\"isr\",\"v\":%u,\"end\":%llu}\n",
                     (unsigned long long)start[depth], (unsigned)vector[depth], (unsigned long long)H.avr->cycle);
    }
}

static double parse_number(const char *opt, const char *s, double min)
{
    char *end;
    errno = 0;
    double v = strtod(s, &end);
    if (end == s || *end || errno || !isfinite(v) || v < min)
        die_usage("bad value '%s' for --%s", s, opt);
    return v;
}

/* A data address (0x.. or decimal) in the I/O space: 1 .. 0x1ff. */
static long parse_address(const char *opt, const char *s)
{
    char *end;
    errno = 0;
    long v = strtol(s, &end, 0);
    if (end == s || *end || errno || v < 1 || v > 0x1ff)
        die_usage("bad value '%s' for --%s (a data address, e.g. 0x54)", s, opt);
    return v;
}

static double monotonic_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

/* simavr's default sleep callback usleeps to pace idle firmware to real time; the core
 * itself advances avr->cycle past the sleep, so doing nothing here runs unpaced. */
static void sleep_unpaced(avr_t *avr, avr_cycle_count_t how_long)
{
    (void)avr;
    (void)how_long;
}

/* simavr 1.6 models 16-bit mode 14 as phase-correct PWM (fixed upstream in 1.8). */
static void fix_timer_mode14(void)
{
    for (avr_io_t *io = H.avr->io_port; io; io = io->next) {
        if (strcmp(io->kind, "timer") != 0)
            continue;
        avr_timer_t *t = (avr_timer_t *)io;
        if (t->name == '1' || t->name == '3')
            t->wgm_op[14].kind = avr_timer_wgm_fast_pwm;
    }
}

/*
 * simavr polls a level-triggered external interrupt (ISC = 00, the reset default) every
 * cycle while its pin is low, interrupt enabled or not; INT4 is PE4, a servo output, so
 * that would cost a poll per cycle for most of every frame. Level-triggered INTs behave as
 * falling-edge ones instead. simavr re-enables the polling on every reset.
 */
static void disable_level_int_polling(void)
{
    for (int i = 0; i < EXTINT_COUNT; i++)
        avr_extint_set_strict_lvl_trig(H.avr, (uint8_t)i, 0);
}

static avr_watchdog_t *find_watchdog(void)
{
    for (avr_io_t *io = H.avr->io_port; io; io = io->next)
        if (strcmp(io->kind, "watchdog") == 0)
            return (avr_watchdog_t *)io;
    return NULL;
}

/* ---- events ------------------------------------------------------------------------------ */

static avr_cycle_count_t events_timer(avr_t *avr, avr_cycle_count_t when, void *param);

static void events_arm(void)
{
    if (H.next_event >= H.n_events)
        return;
    uint64_t at = H.events[H.next_event].cycle;
    avr_cycle_timer_register(H.avr, at > H.avr->cycle ? at - H.avr->cycle : 0, events_timer,
                             NULL);
}

static avr_cycle_count_t events_timer(avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)when;
    (void)param;
    while (H.next_event < H.n_events && H.events[H.next_event].cycle <= avr->cycle) {
        struct event *ev = &H.events[H.next_event++];
        switch (ev->kind) {
        case EV_IR: {
            struct watched_pin *pin = &H.groups[ROLE_IR].pins[ev->ir_ch];
            trace_printf("{\"t\":%llu,\"ev\":\"ir\",\"ch\":%d,\"pin\":\"%s\",\"level\":%d}\n",
                         (unsigned long long)avr->cycle, ev->ir_ch, pin->name, ev->ir_level);
            ir_drive(ev->ir_ch, ev->ir_level);
            break;
        }
        case EV_UART:
            uart_queue(ev->bytes, ev->len, "script");
            break;
        case EV_RESET:
            /* avr_reset() must not run inside the timer pool walk: the run loop does it. */
            H.reset_pending = 1;
            return 0;
        case EV_PIN:
            trace_printf("{\"t\":%llu,\"ev\":\"pin\",\"pin\":\"P%c%d\",\"level\":%d}\n",
                         (unsigned long long)avr->cycle, ev->pin_port, ev->pin_bit, ev->ir_level);
            pin_drive(ev->pin_port, ev->pin_bit, ev->ir_level);
            break;
        case EV_WAKE:
            break;
        }
    }
    return H.next_event < H.n_events ? H.events[H.next_event].cycle : 0;
}

/* ---- resets ------------------------------------------------------------------------------ */

/* Registered as an IO module so simavr calls it from every avr_reset(), the watchdog's
 * included; it is first in the module list, so the watchdog has not yet cleared its flag. */
static void harness_reset_hook(avr_io_t *io)
{
    (void)io;
    const char *cause = H.reset_cause;
    if (!cause)
        cause = (watchdog && watchdog->reset_context.wdrf) ? "watchdog" : "other";
    H.reset_cause = NULL;
    H.reset_happened = 1;
    trace_printf("{\"t\":%llu,\"ev\":\"reset\",\"cause\":\"%s\"}\n",
                 (unsigned long long)H.avr->cycle, cause);
    pins_release_outputs();
    pins_after_reset();
    uart_after_reset();
    eeprom_time_after_reset();
    events_arm(); /* avr_reset() emptied the cycle timer pool */
    quad_after_reset();
    if (H.control)
        control_note(NOTE_RESET);
}

static avr_io_t harness_io = {.kind = "omnigen-harness", .reset = harness_reset_hook};

static void scripted_reset(void)
{
    H.reset_pending = 0;
    harness_reset("script", 0);
}

/* A reset from outside the core: the reset pin (EXTRF), or a power cut and its return (PORF;
 * SRAM does not keep its contents without supply). */
void harness_reset(const char *cause, int power)
{
    H.reset_cause = cause;
    avr_reset(H.avr);
    disable_level_int_polling();
    if (imu_enabled())
        imu_after_reset(power);
    if (power)
        memset(H.avr->data + H.avr->ioend + 1, 0, H.avr->ramend - H.avr->ioend);
    if (reset_flags_addr)
        H.avr->data[reset_flags_addr] = power ? 1 << RESET_FLAG_PORF
                                              : H.avr->data[reset_flags_addr] | 1 << RESET_FLAG_EXTRF;
}

/* ---- EEPROM ------------------------------------------------------------------------------ */

static uint8_t *eeprom_bytes(uint32_t *size)
{
    avr_eeprom_desc_t desc = {.ee = NULL, .offset = 0, .size = 0};
    avr_ioctl(H.avr, AVR_IOCTL_EEPROM_GET, &desc); /* ee == NULL: hands out its buffer */
    *size = H.avr->e2end + 1;
    return desc.ee;
}

uint8_t *harness_eeprom(uint32_t *size) { return eeprom_bytes(size); }

static void eeprom_load(void)
{
    struct stat st;
    if (!H.eeprom_path || stat(H.eeprom_path, &st) != 0 || st.st_size == 0)
        return; /* absent or empty: keep the ELF's .eeprom (or erased 0xFF) */
    uint32_t size;
    uint8_t *ee = eeprom_bytes(&size);
    if (!ee)
        die_usage("%s has no EEPROM", H.mcu);
    if ((uint64_t)st.st_size != size)
        die_usage("%s: %lld bytes, expected a raw %u-byte EEPROM image", H.eeprom_path,
                  (long long)st.st_size, size);
    FILE *f = fopen(H.eeprom_path, "rb");
    if (!f || fread(ee, 1, size, f) != size)
        die_usage("%s: cannot read: %s", H.eeprom_path, strerror(errno));
    fclose(f);
}

static int eeprom_save(void)
{
    if (!H.eeprom_path)
        return 0;
    uint32_t size;
    uint8_t *ee = eeprom_bytes(&size);
    if (!ee)
        return 0;
    char tmp[4096];
    snprintf(tmp, sizeof tmp, "%s.tmp.%d", H.eeprom_path, (int)getpid());
    FILE *f = fopen(tmp, "wb");
    int ok = f && fwrite(ee, 1, size, f) == size;
    if (f && fclose(f) != 0)
        ok = 0;
    if (ok && rename(tmp, H.eeprom_path) != 0)
        ok = 0;
    if (!ok) {
        fprintf(stderr, "omnigen-sim: error: cannot save EEPROM to %s: %s\n", H.eeprom_path,
                strerror(errno));
        unlink(tmp);
        return -1;
    }
    return 0;
}

/* ---- run ----------------------------------------------------------------------------------- */

const char *sim_state_name(int state)
{
    switch (state) {
    case cpu_Running: return "running";
    case cpu_Sleeping: return "sleeping";
    case cpu_Done: return "done";
    case cpu_Crashed: return "crashed";
    case cpu_Stopped: return "stopped";
    default: return "other";
    }
}

/* Options that are resolved after parsing (they need --freq and the pins). */
struct cli {
    const char *trace_path;
    const char *ir_scenario_path;
    const char *uart_script_path;
    const char *adc_script_path;
    const char *pin_script_path;
    double *reset_at_s;
    int n_resets;
};

static void parse_args(int argc, char **argv, struct cli *cli)
{
    enum { OPT_FRAME_US = 256, OPT_IR_SCENARIO, OPT_IR_IDLE, OPT_UART_SCRIPT, OPT_RESET_AT,
           OPT_ADC_SCRIPT, OPT_ISR_TRACE, OPT_BAUD, OPT_CONTROL, OPT_PACE, OPT_RESET_FLAGS, OPT_EECR,
           OPT_IMU, OPT_GYRO_DPS, OPT_IMU_STUCK, OPT_PIN_SCRIPT };
    static const int role_opt[ROLE_COUNT] = {'S', 'M', 'D', 'I', 'P'};
    static const struct option opts[] = {
        {"elf", required_argument, 0, 'e'},
        {"mcu", required_argument, 0, 'm'},
        {"reset-flags", required_argument, 0, OPT_RESET_FLAGS},
        {"eecr", required_argument, 0, OPT_EECR},
        {"freq", required_argument, 0, 'f'},
        {"time-s", required_argument, 0, 't'},
        {"servo", required_argument, 0, 'S'},
        {"motor", required_argument, 0, 'M'},
        {"dir", required_argument, 0, 'D'},
        {"ir", required_argument, 0, 'I'},
        {"probe", required_argument, 0, 'P'},
        {"frame-us", required_argument, 0, OPT_FRAME_US},
        {"ir-scenario", required_argument, 0, OPT_IR_SCENARIO},
        {"ir-idle", required_argument, 0, OPT_IR_IDLE},
        {"uart-script", required_argument, 0, OPT_UART_SCRIPT},
        {"adc-script", required_argument, 0, OPT_ADC_SCRIPT},
        {"pin-script", required_argument, 0, OPT_PIN_SCRIPT},
        {"eeprom", required_argument, 0, 'E'},
        {"reset-at", required_argument, 0, OPT_RESET_AT},
        {"trace", required_argument, 0, 'o'},
        {"pty", no_argument, 0, 'p'},
        {"isr-trace", no_argument, 0, OPT_ISR_TRACE},
        {"baud", required_argument, 0, OPT_BAUD},
        {"pace", required_argument, 0, OPT_PACE},
        {"control", no_argument, 0, OPT_CONTROL},
        {"imu", required_argument, 0, OPT_IMU},
        {"gyro-dps", required_argument, 0, OPT_GYRO_DPS},
        {"imu-stuck", no_argument, 0, OPT_IMU_STUCK},
        {"help", no_argument, 0, 'h'},
        {0, 0, 0, 0},
    };
    const char *pins[ROLE_COUNT] = {"PB5,PB6,PE3,PE4", "PB4,PB7", "PC0,PC1,PC2,PC3",
                                    "PA0,PA1,PA2,PA3", "none"};
    double frame_us = 20000;
    long reset_flags = -1, eecr = -1;
    H.mcu = "atmega128";
    H.freq_hz = 16000000;
    H.time_s = -1;
    H.pace = 1.0;
    H.ir_idle_level = 1;
    cli->trace_path = "-";
    cli->reset_at_s = calloc((size_t)argc, sizeof *cli->reset_at_s);
    opterr = 0;
    int c;
    while ((c = getopt_long(argc, argv, "", opts, NULL)) != -1) {
        switch (c) {
        case 'e': H.elf_path = optarg; break;
        case 'm': H.mcu = optarg; break;
        case OPT_RESET_FLAGS: reset_flags = parse_address("reset-flags", optarg); break;
        case OPT_EECR: eecr = parse_address("eecr", optarg); break;
        case 'f': {
            double freq_hz = parse_number("freq", optarg, 1);
            if (freq_hz > UINT32_MAX)
                die_usage("bad value '%s' for --freq", optarg);
            H.freq_hz = (uint32_t)freq_hz;
            break;
        }
        case 't': H.time_s = parse_number("time-s", optarg, 0); break;
        case OPT_FRAME_US: frame_us = parse_number("frame-us", optarg, 1); break;
        case OPT_IR_SCENARIO: cli->ir_scenario_path = optarg; break;
        case OPT_IR_IDLE:
            if (strcmp(optarg, "0") != 0 && strcmp(optarg, "1") != 0)
                die_usage("bad value '%s' for --ir-idle (0 or 1)", optarg);
            H.ir_idle_level = optarg[0] - '0';
            break;
        case OPT_UART_SCRIPT: cli->uart_script_path = optarg; break;
        case OPT_ADC_SCRIPT: cli->adc_script_path = optarg; break;
        case OPT_PIN_SCRIPT: cli->pin_script_path = optarg; break;
        case 'E': H.eeprom_path = optarg; break;
        case OPT_RESET_AT:
            cli->reset_at_s[cli->n_resets++] = parse_number("reset-at", optarg, 0);
            break;
        case 'o': cli->trace_path = optarg; break;
        case 'p': H.pty_mode = 1; break;
        case OPT_ISR_TRACE: H.isr_trace = 1; break;
        case OPT_CONTROL: H.control = 1; break;
        case OPT_IMU:
        case OPT_GYRO_DPS:
        case OPT_IMU_STUCK: {
            char err[160];
            const char *name = c == OPT_IMU ? "imu" : c == OPT_GYRO_DPS ? "gyro-dps" : "imu-stuck";
            if (imu_parse_option(name, optarg, err, sizeof err) != 0)
                die_usage("%s", err);
            break;
        }
        case OPT_BAUD: {
            double baud = parse_number("baud", optarg, 1);
            if (baud > UINT32_MAX)
                die_usage("bad value '%s' for --baud", optarg);
            H.baud = (uint32_t)baud;
            break;
        }
        case OPT_PACE: {
            double pace = parse_number("pace", optarg, 0);
            if (!(pace > 0 && pace <= 1000))
                die_usage("bad value '%s' for --pace (0 < X <= 1000)", optarg);
            H.pace = pace;
            break;
        }
        case 'h': usage(stdout); exit(0);
        case '?':
            if (!optopt)
                die_usage("unknown option '%s' (see --help)", argv[optind - 1]);
            if (strchr(argv[optind - 1], '='))
                die_usage("option '%s' takes no value", argv[optind - 1]);
            die_usage("option '%s' needs a value", argv[optind - 1]);
        default:
            for (int r = 0; r < ROLE_COUNT; r++)
                if (c == role_opt[r])
                    pins[r] = optarg;
            break;
        }
    }
    if (optind < argc)
        die_usage("unexpected argument '%s'", argv[optind]);
    const int m128 = strcmp(H.mcu, "atmega128") == 0;
    reset_flags_addr = (unsigned)(reset_flags >= 0 ? reset_flags : m128 ? M128_RESET_FLAGS : 0);
    eecr_addr = (unsigned)(eecr >= 0 ? eecr : m128 ? M128_EECR : 0);
    if (!H.elf_path)
        die_usage("--elf FILE is required");
    if (H.time_s < 0 && !H.pty_mode && !H.control)
        die_usage("--time-s T is required (or --pty to run until killed, --control to be driven)");
    char err[256];
    for (int r = 0; r < ROLE_COUNT; r++)
        if (pins_parse_list((enum pin_role)r, pins[r], err, sizeof err) != 0)
            die_usage("%s", err);
    H.frame_cycles_nominal = (uint32_t)llround(frame_us * 1e-6 * H.freq_hz);
}

/* The device avr-gcc linked the ELF for: the last name in its .note.gnu.avr.deviceinfo (after
 * the owner "AVR"). 0 with the name in `out`, -1 when the file has no such note. */
static int elf_device(const char *path, char *out, size_t out_len)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return -1;
    static unsigned char buf[1 << 21]; /* an AVR ELF is far smaller; a larger file has no note read */
    const size_t n = fread(buf, 1, sizeof buf, f);
    fclose(f);
    if (n < 0x34 || memcmp(buf, "\x7f" "ELF", 4) != 0 || buf[4] != 1 || buf[5] != 1)
        return -1;
#define U16(o) ((uint32_t)buf[o] | (uint32_t)buf[(o) + 1] << 8)
#define U32(o) (U16(o) | U16((o) + 2) << 16)
    const uint32_t shoff = U32(0x20), shentsize = U16(0x2E), shnum = U16(0x30), shstrndx = U16(0x32);
    if (shentsize < 40 || shstrndx >= shnum || shoff + (uint64_t)shnum * shentsize > n)
        return -1;
    const uint32_t names = U32(shoff + shstrndx * shentsize + 16);
    for (uint32_t i = 0; i < shnum; i++) {
        const uint32_t h = shoff + i * shentsize, name = names + U32(h), off = U32(h + 16), size = U32(h + 20);
        static const char want[] = ".note.gnu.avr.deviceinfo";
        if (name + sizeof want > n || memcmp(buf + name, want, sizeof want) != 0 || (uint64_t)off + size > n)
            continue;
        int found = 0;
        uint32_t len = 0;
        for (uint32_t k = 0; k < size; k++) { /* the last run of printable bytes */
            const unsigned char c = buf[off + k];
            if (c > 0x20 && c < 0x7f) {
                len++;
                continue;
            }
            if (len >= 2) {
                snprintf(out, out_len, "%.*s", (int)len, (const char *)buf + off + k - len);
                found = 1;
            }
            len = 0;
        }
        return found ? 0 : -1;
    }
#undef U16
#undef U32
    return -1;
}

static avr_t *load_firmware(void)
{
    if (access(H.elf_path, R_OK) != 0)
        die_usage("cannot read ELF '%s': %s", H.elf_path, strerror(errno));
    char device[64];
    if (elf_device(H.elf_path, device, sizeof device) == 0 && strcmp(device, H.mcu) != 0)
        die_usage("'%s' was linked for %s, not %s: pass --mcu %s with its --reset-flags and --eecr "
                  "(omnigen.run.harness.part_args does)", H.elf_path, device, H.mcu, device);
    static elf_firmware_t fw; /* large; simavr keeps pointers into it */
    if (elf_read_firmware(H.elf_path, &fw) != 0 || !fw.flashsize)
        die_usage("'%s' is not an AVR ELF file", H.elf_path);
    avr_t *avr = avr_make_mcu_by_name(H.mcu);
    if (!avr)
        die_usage("unknown --mcu '%s'", H.mcu);
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    avr->frequency = H.freq_hz; /* the command line wins over the ELF's .mmcu section */
    return avr;
}

static void write_start_event(void)
{
    trace_printf("{\"t\":0,\"ev\":\"start\",\"mcu\":");
    trace_json_bytes((const uint8_t *)H.mcu, strlen(H.mcu));
    trace_printf(",\"freq_hz\":%u,\"elf\":", H.freq_hz);
    trace_json_bytes((const uint8_t *)H.elf_path, strlen(H.elf_path));
    for (int r = 0; r < ROLE_COUNT; r++) {
        trace_printf(",\"%s\":[", role_name((enum pin_role)r));
        for (int i = 0; i < H.groups[r].count; i++)
            trace_printf("%s\"%s\"", i ? "," : "", H.groups[r].pins[i].name);
        trace_printf("]");
    }
    trace_printf(",\"ir_idle\":%d,\"frame_cycles\":%u,\"avcc_mv\":%u,\"aref_mv\":%u,\"pty\":%s}\n",
                 H.ir_idle_level, H.frame_cycles_nominal, H.avr->avcc, H.avr->aref,
                 H.pty_mode ? "true" : "false");
}

/* Sleep (while listening to the pty) until wall time catches up with simulated time. The
 * trace is flushed now and then so that it can be followed while the run goes on. */
static void pace(double wall_start_s)
{
    static double last_flush_s;
    double now_s = monotonic_s();
    if (H.trace && now_s - last_flush_s > TRACE_FLUSH_INTERVAL_S) {
        fflush(H.trace);
        last_flush_s = now_s;
    }
    double sim_s = (double)H.avr->cycle / H.freq_hz;
    double ahead_s = (sim_s - (now_s - wall_start_s) * H.pace) / H.pace;
    int timeout_ms = ahead_s > 0.001 ? (int)(ahead_s * 1000) : 0;
    if (H.control)
        control_poll(); /* commands act at once: the run is not theirs to step */
    pty_poll(timeout_ms);
}

/* One avr_run() and what the run loop does after it: the interrupt trace, jump-to-0 events,
 * the level-interrupt fix after a watchdog reset, a scripted reset that fell due. */
static unsigned long jump0_count;

int harness_step(void)
{
    const uint64_t before = H.avr->cycle;
    int state = avr_run(H.avr);
    if (H.isr_trace)
        isr_watch(before);
    if (state == cpu_Done || state == cpu_Crashed)
        return state;
    /* A jump to address 0 that was no reset: avr-libc's handler for an interrupt
     * without an ISR does this, and so does a return through a smashed stack. */
    if (H.avr->pc == 0 && !H.reset_happened && jump0_count++ < MAX_JUMP0_EVENTS)
        trace_printf("{\"t\":%llu,\"ev\":\"reset\",\"cause\":\"jump0\"}\n",
                     (unsigned long long)H.avr->cycle);
    if (H.reset_happened) /* by the watchdog, inside avr_run() */
        disable_level_int_polling();
    H.reset_happened = 0;
    if (H.reset_pending)
        scripted_reset();
    return state;
}

int main(int argc, char **argv)
{
    struct cli cli = {0};
    parse_args(argc, argv, &cli);

    signal(SIGPIPE, SIG_IGN);
    struct sigaction sa = {.sa_handler = on_signal};
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    /* The terminal of a pty session closing (SIGHUP to its whole process group) ends it as
     * SIGTERM does, the EEPROM saved: by default SIGHUP killed the simulator before it saved. */
    if (H.pty_mode)
        sigaction(SIGHUP, &sa, NULL);
#ifdef __linux__
    /* A pty session ends with whoever started it: its parent dying is a SIGTERM (EEPROM saved,
     * then exit), never a simulator left running for nobody. */
    if (H.pty_mode) {
        pid_t parent = getppid();
        prctl(PR_SET_PDEATHSIG, SIGTERM);
        if (getppid() != parent)
            stop_requested = 1;
    }
#endif

    trace_logger_install(); /* stderr only until the trace is open */

    H.avr = load_firmware();
    if (reset_flags_addr > H.avr->ioend || eecr_addr + 3 > H.avr->ioend)
        die_usage("--reset-flags/--eecr: 0x%x/0x%x is not an I/O address of %s", reset_flags_addr, eecr_addr,
                  H.mcu);
    H.avr->sleep = sleep_unpaced;
    fix_timer_mode14();
    disable_level_int_polling();
    watchdog = find_watchdog();
    if (reset_flags_addr)
        H.avr->data[reset_flags_addr] = 1 << RESET_FLAG_PORF; /* power-on reset, as silicon reports */

    char err[512];
    if (pins_attach(err, sizeof err) != 0 || uart_attach(err, sizeof err) != 0)
        die_usage("%s", err);
    if (cli.ir_scenario_path && script_load_ir(cli.ir_scenario_path, err, sizeof err) != 0)
        die_usage("%s", err);
    if (cli.uart_script_path && script_load_uart(cli.uart_script_path, err, sizeof err) != 0)
        die_usage("%s", err);
    if (cli.adc_script_path && script_load_adc(cli.adc_script_path, err, sizeof err) != 0)
        die_usage("%s", err);
    if (cli.pin_script_path && script_load_pins(cli.pin_script_path, err, sizeof err) != 0)
        die_usage("%s", err);
    if (adc_attach(err, sizeof err) != 0)
        die_usage("%s", err);
    if (imu_attach(err, sizeof err) != 0)
        die_usage("%s", err);
    for (int i = 0; i < cli.n_resets; i++)
        events_add((struct event){.kind = EV_RESET,
                                  .cycle = (uint64_t)llround(cli.reset_at_s[i] * H.freq_hz)});
    H.end_cycle = H.time_s >= 0 ? (uint64_t)llround(H.time_s * H.freq_hz) : UINT64_MAX;
    if (H.time_s >= 0)
        events_add((struct event){.kind = EV_WAKE, .cycle = H.end_cycle}); /* stop on time */
    events_sort();
    eeprom_load();
    if (eecr_addr)
        eeprom_time_attach(H.avr, (uint16_t)eecr_addr);

    /* In pty mode stdout carries the pty path alone; the trace needs --trace there. Under
     * --control stdout is the channel's: the trace is read with `events` (and copied to
     * --trace FILE when given). */
    if ((H.pty_mode || H.control) && strcmp(cli.trace_path, "-") == 0)
        cli.trace_path = NULL;
    if (H.control)
        control_open(cli.trace_path);
    else if (cli.trace_path)
        trace_open(cli.trace_path);

    /* Registered last, so simavr calls it first on every reset. */
    avr_register_io(H.avr, &harness_io);
    events_arm();

    if (H.pty_mode && pty_open(err, sizeof err) != 0) {
        fprintf(stderr, "omnigen-sim: error: %s\n", err);
        return 1;
    }
    write_start_event();
    if (H.control)
        control_hello();

    const uint64_t pace_cycles = (uint64_t)H.freq_hz * PACE_INTERVAL_US / 1000000;
    uint64_t next_pace_cycle = pace_cycles;
    const char *reason = "time";
    double wall_start_s = monotonic_s();
    int state = cpu_Running;
    if (H.control && !H.pty_mode) {
        /* Driven: the run advances only as the commands say (harness/control.c). */
        reason = control_serve();
        state = H.avr->state;
    } else {
        while (H.avr->cycle < H.end_cycle) {
            if (stop_requested || H.quit_requested) {
                reason = H.quit_requested ? "quit" : "signal";
                break;
            }
            state = harness_step();
            if (state == cpu_Done || state == cpu_Crashed) {
                reason = "core";
                break;
            }
            if (H.pty_mode && H.avr->cycle >= next_pace_cycle) {
                next_pace_cycle = H.avr->cycle + pace_cycles;
                pace(wall_start_s);
            }
        }
    }
    double wall_s = monotonic_s() - wall_start_s;
    uint64_t end_cycle = H.avr->cycle;

    pins_finish(end_cycle);
    uart_finish();
    eeprom_time_finish(end_cycle); /* the end of the run is a power cut */
    int rc = eeprom_save() != 0 ? 1 : 0;
    double sim_s = (double)end_cycle / H.freq_hz;
    trace_printf("{\"t\":%llu,\"ev\":\"end\",\"reason\":\"%s\",\"state\":\"%s\",\"pc\":%u,"
                 "\"sim_s\":%.6f,\"wall_s\":%.6f,\"speed\":%.3f,\"uart_rx_pending\":%zu,"
                 "\"log_dropped\":%u,\"jump0_count\":%lu}\n",
                 (unsigned long long)end_cycle, reason, sim_state_name(state),
                 (unsigned)H.avr->pc, sim_s, wall_s, wall_s > 0 ? sim_s / wall_s : 0.0,
                 uart_pending_bytes(), H.log_dropped, jump0_count);
    control_finish();
    trace_close();
    return rc;
}
