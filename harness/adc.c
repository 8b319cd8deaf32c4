/*
 * Analog inputs: the ADC channels' voltages over time (--adc-script), handed to simavr's ADC
 * when the firmware starts a conversion, corrected so the firmware reads the datasheet's code.
 */
#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "avr_adc.h"
#include "sim.h"

#define ADC_CHANNELS 8
#define ADC_MAX_CODE 1023

struct adc_point {
    uint64_t cycle;
    double mv;
    unsigned order; /* stable sort: equal times keep their file order */
};

static struct adc_point *points[ADC_CHANNELS];
static size_t n_points[ADC_CHANNELS], cap_points[ADC_CHANNELS];
static int last_code[ADC_CHANNELS];
static avr_adc_t *adc;
static avr_irq_t *adc_irq;

static int point_cmp(const void *a, const void *b)
{
    const struct adc_point *x = a, *y = b;
    if (x->cycle != y->cycle)
        return x->cycle < y->cycle ? -1 : 1;
    return x->order < y->order ? -1 : (x->order > y->order);
}

/* "3", "ADC3" or "PF3" (any case) -> 3; -1 if none of these. */
static int adc_channel(const char *token)
{
    const char *digits = token;
    if (strncasecmp(token, "adc", 3) == 0)
        digits = token + 3;
    else if (strncasecmp(token, "pf", 2) == 0)
        digits = token + 2;
    if (digits[0] < '0' || digits[0] >= '0' + ADC_CHANNELS || digits[1])
        return -1;
    return digits[0] - '0';
}

static void add_point(int ch, uint64_t cycle, double mv)
{
    static unsigned order;
    if (n_points[ch] == cap_points[ch]) {
        cap_points[ch] = cap_points[ch] ? 2 * cap_points[ch] : 16;
        points[ch] = realloc(points[ch], cap_points[ch] * sizeof *points[ch]);
        if (!points[ch]) {
            fprintf(stderr, "omnigen-sim: error: out of memory\n");
            exit(1);
        }
    }
    points[ch][n_points[ch]++] = (struct adc_point){cycle, mv, order++};
}

/* Lines "t_s channel millivolts"; '#' starts a comment. */
int script_load_adc(const char *path, char *err, size_t err_len)
{
    FILE *f = fopen(path, "r");
    if (!f) {
        snprintf(err, err_len, "%s: %s", path, strerror(errno));
        return -1;
    }
    char line[1024];
    int lineno = 0, rc = 0;
    while (rc == 0 && fgets(line, sizeof line, f)) {
        lineno++;
        char *hash = strchr(line, '#');
        if (hash)
            *hash = 0;
        char *tok[4];
        int n = 0;
        for (char *p = strtok(line, " \t\r\n"); p && n < 4; p = strtok(NULL, " \t\r\n"))
            tok[n++] = p;
        if (n == 0)
            continue;
        char *end;
        double t_s = n == 3 ? strtod(tok[0], &end) : 0;
        int ch = n == 3 ? adc_channel(tok[1]) : -1;
        if (n != 3) {
            snprintf(err, err_len, "%s:%d: expected 't_s channel millivolts'", path, lineno);
            rc = -1;
        } else if (end == tok[0] || *end || !isfinite(t_s) || t_s < 0) {
            snprintf(err, err_len, "%s:%d: bad time '%s' (seconds >= 0)", path, lineno, tok[0]);
            rc = -1;
        } else if (ch < 0) {
            snprintf(err, err_len, "%s:%d: unknown channel '%s' (0..7, ADC0..ADC7 or PF0..PF7)",
                     path, lineno, tok[1]);
            rc = -1;
        } else {
            errno = 0;
            double mv = strtod(tok[2], &end);
            if (end == tok[2] || *end || errno || !isfinite(mv) || mv < 0) {
                snprintf(err, err_len, "%s:%d: bad voltage '%s' (millivolts >= 0)", path,
                         lineno, tok[2]);
                rc = -1;
            } else {
                add_point(ch, (uint64_t)llround(t_s * H.freq_hz), mv);
            }
        }
    }
    fclose(f);
    for (int ch = 0; ch < ADC_CHANNELS; ch++) {
        qsort(points[ch], n_points[ch], sizeof *points[ch], point_cmp);
        H.adc_scripted |= n_points[ch] > 0;
    }
    return rc;
}

/* A channel's voltage at `cycle`: linear between its lines, its first line's before them, its
 * last line's after them; of lines at the same time the last in the file holds from then on. */
static double voltage_mv(int ch, uint64_t cycle)
{
    const struct adc_point *p = points[ch];
    size_t n = n_points[ch];
    if (cycle < p[0].cycle)
        return p[0].mv;
    size_t lo = 0, hi = n; /* the last point at or before `cycle` is in [lo, hi) */
    while (hi - lo > 1) {
        size_t mid = lo + (hi - lo) / 2;
        if (p[mid].cycle <= cycle)
            lo = mid;
        else
            hi = mid;
    }
    if (lo + 1 == n)
        return p[lo].mv;
    double frac = (double)(cycle - p[lo].cycle) / (double)(p[lo + 1].cycle - p[lo].cycle);
    return p[lo].mv + frac * (p[lo + 1].mv - p[lo].mv);
}

/* The reference the firmware selected, in mV, as simavr's ADC resolves it. */
static uint32_t reference_mv(void)
{
    uint8_t refi = avr_regbit_get_array(H.avr, adc->ref, ARRAY_SIZE(adc->ref));
    switch (adc->ref_values[refi]) {
    case ADC_VREF_VCC: return H.avr->vcc;
    case ADC_VREF_AREF: return H.avr->aref;
    case ADC_VREF_AVCC: return H.avr->avcc;
    default: return adc->ref_values[refi]; /* internal: 2560 on the ATmega128 */
    }
}

/*
 * A conversion starts (ADSC written): sample every scripted channel now, as the sample-and-hold
 * would. simavr 1.6 returns floor(mV * 1023 / Vref) where silicon gives floor(Vin * 1024 /
 * Vref) (up to two codes less near full scale), so each channel gets the whole millivolt value
 * for which simavr's formula yields the datasheet's code.
 */
static void adc_on_conversion(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    uint32_t vref = reference_mv();
    uint8_t muxi = avr_regbit_get_array(H.avr, adc->mux, ARRAY_SIZE(adc->mux));
    avr_adc_mux_t mux = adc->muxmode[muxi];
    for (int ch = 0; ch < ADC_CHANNELS; ch++) {
        if (!n_points[ch])
            continue;
        double mv = voltage_mv(ch, H.avr->cycle);
        int code = mv >= vref ? ADC_MAX_CODE : (int)floor(mv * 1024.0 / vref);
        uint32_t fed = ((uint32_t)code * vref + ADC_MAX_CODE - 1) / ADC_MAX_CODE;
        avr_raise_irq(adc_irq + ADC_IRQ_ADC0 + ch, fed);
        if (mux.kind == ADC_MUX_SINGLE && mux.src == (unsigned)ch && code != last_code[ch]) {
            last_code[ch] = code;
            trace_printf("{\"t\":%llu,\"ev\":\"adc\",\"ch\":%d,\"mv\":%.3f,\"vref_mv\":%u,"
                         "\"code\":%d}\n",
                         (unsigned long long)H.avr->cycle, ch, mv, vref, code);
        }
    }
}

int adc_attach(char *err, size_t err_len)
{
    /* The board: AVCC and AREF on the 5 V rail (docs/harness.md, ADC script). */
    H.avr->vcc = H.avr->avcc = H.avr->aref = ADC_SUPPLY_MV;
    for (int ch = 0; ch < ADC_CHANNELS; ch++)
        last_code[ch] = -1;
    for (avr_io_t *io = H.avr->io_port; io; io = io->next)
        if (strcmp(io->kind, "adc") == 0)
            adc = (avr_adc_t *)io;
    if (!H.adc_scripted)
        return 0;
    if (!adc) {
        snprintf(err, err_len, "--adc-script: %s has no ADC", H.mcu);
        return -1;
    }
    adc_irq = avr_io_getirq(H.avr, AVR_IOCTL_ADC_GETIRQ, 0);
    avr_irq_register_notify(adc_irq + ADC_IRQ_OUT_TRIGGER, adc_on_conversion, NULL);
    return 0;
}
