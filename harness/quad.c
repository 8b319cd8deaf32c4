/*
 * Quadrature edges from outside (the control channel's `quad`, docs/harness.md#control-channel):
 * a wheel encoder's two channels driven as the co-simulation's physics turns the wheel.
 *
 * `quad PA PB EDGES CYCLES [GAP]` delivers |EDGES| edges of channel A spread evenly over the next
 * CYCLES cycles: edge k (1..n) at k * CYCLES / n. With GAP, the span is stretched to at least GAP
 * cycles an edge: a paced run's host, late, may send several frames' edges at once, and edges
 * closer than the firmware's interrupt can count would be lost. Half an edge's interval before each A edge,
 * B is set so that, once A has toggled, A xor B is 1 for a positive EDGES and 0 for a negative
 * one: the Gray sequence of an encoder turning forward (00 -> 10 -> 11 -> 01) or back, which an
 * x2 decoder reading B in A's handler counts +1 or -1 per edge. The pins' levels are kept per
 * pair between commands; edges a new command finds still pending are added to its own (signed:
 * +3 pending and -1 new leave +2) and the sum is spread over the new CYCLES.
 *
 * The pins are driven through pin_drive(), so they are registered as externally driven and keep
 * their level through the firmware's PORTx/DDRx writes and through resets (item 12 of the simavr
 * list in docs/harness.md). No trace event per edge (thousands a second): one `quad` event per
 * command.
 */
#include <ctype.h>
#include <errno.h>
#include <stdlib.h>
#include <string.h>

#include "sim.h"

#define MAX_QUAD_PAIRS 4
#define MAX_QUAD_EDGES 1000000LL
#define MAX_QUAD_GAP 1000000LL

struct quad_pair {
    char a_port, b_port;
    int a_bit, b_bit;
    int a, b;               /* the levels the harness drives now */
    int armed;              /* a cycle timer is registered */
    uint64_t start;         /* the schedule: n edges over `span` cycles from `start` */
    uint64_t span;
    long long n, done;
    int sign;               /* +1: A xor B = 1 after each A edge; -1: 0 */
    int b_next;             /* the next event is B's set-up (else A's toggle) */
};

static struct quad_pair pairs[MAX_QUAD_PAIRS];
static int n_pairs;

static uint64_t event_cycle(const struct quad_pair *q)
{
    /* B half an interval before its A edge: A edge k at k*span/n, B at (2k-1)*span/(2n) */
    uint64_t k = (uint64_t)q->done + 1;
    if (q->b_next)
        return q->start + ((2 * k - 1) * q->span) / (2 * (uint64_t)q->n);
    return q->start + (k * q->span) / (uint64_t)q->n;
}

static avr_cycle_count_t quad_timer(avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)avr;
    (void)when;
    struct quad_pair *q = param;
    if (q->done >= q->n) {
        q->armed = 0;
        return 0;
    }
    if (q->b_next) {
        int b = q->sign > 0 ? q->a : !q->a; /* A toggles next: !a ^ b == (sign > 0) */
        if (b != q->b) {
            q->b = b;
            pin_drive(q->b_port, q->b_bit, b);
        }
        q->b_next = 0;
    } else {
        q->a = !q->a;
        pin_drive(q->a_port, q->a_bit, q->a);
        q->done++;
        q->b_next = 1;
        if (q->done >= q->n) {
            q->armed = 0;
            return 0;
        }
    }
    uint64_t next = event_cycle(q);
    return next > H.avr->cycle ? next : H.avr->cycle + 1;
}

static void arm(struct quad_pair *q)
{
    if (q->armed)
        avr_cycle_timer_cancel(H.avr, quad_timer, q);
    q->armed = 0;
    if (q->done >= q->n)
        return;
    uint64_t at = event_cycle(q);
    avr_cycle_timer_register(H.avr, at > H.avr->cycle ? at - H.avr->cycle : 1, quad_timer, q);
    q->armed = 1;
}

void quad_after_reset(void)
{
    for (int i = 0; i < n_pairs; i++) {
        pairs[i].armed = 0; /* the pool was emptied: nothing to cancel */
        arm(&pairs[i]);
    }
}

static int parse_pin(const char *s, char *port, int *bit)
{
    if (!s || strlen(s) != 3 || toupper((unsigned char)s[0]) != 'P' || !isalpha((unsigned char)s[1]) ||
        s[2] < '0' || s[2] > '7')
        return -1;
    *port = (char)toupper((unsigned char)s[1]);
    *bit = s[2] - '0';
    return 0;
}

static int parse_ll(const char *s, long long *out)
{
    if (!s || !*s)
        return -1;
    char *end;
    errno = 0;
    long long v = strtoll(s, &end, 10);
    if (*end || errno)
        return -1;
    *out = v;
    return 0;
}

int quad_command(char **arg, int n, long long *pending, char *err, size_t err_len)
{
    char ap, bp;
    int ab, bb;
    long long edges, cycles, gap = 0;
    const char *usage = "expected 'quad PA PB EDGES CYCLES [GAP]' (e.g. quad PE5 PC4 -12 320000: 12 edges "
                        "backwards over the next 320000 cycles; GAP: at least that many cycles an edge)";
    if ((n != 4 && n != 5) || parse_pin(arg[0], &ap, &ab) || parse_pin(arg[1], &bp, &bb) ||
        parse_ll(arg[2], &edges) || parse_ll(arg[3], &cycles) || (n == 5 && parse_ll(arg[4], &gap))) {
        snprintf(err, err_len, "quad: %s", usage);
        return -1;
    }
    if (ap == bp && ab == bb) {
        snprintf(err, err_len, "quad: A and B are one pin (%s); %s", arg[0], usage);
        return -1;
    }
    for (int k = 0; k < 2; k++) {
        char port = k ? bp : ap;
        int bit = k ? bb : ab;
        if (!pin_input_irq(port, bit)) {
            snprintf(err, err_len, "quad: %s has no pin P%c%d", H.mcu, port, bit);
            return -1;
        }
        const char *role = watched_role(port, bit);
        if (role) {
            snprintf(err, err_len, "quad: P%c%d is a --%s pin the harness watches", port, bit, role);
            return -1;
        }
    }
    if (edges < -MAX_QUAD_EDGES || edges > MAX_QUAD_EDGES || cycles < 1 || gap < 0 || gap > MAX_QUAD_GAP) {
        snprintf(err, err_len, "quad: EDGES within +-%lld, CYCLES >= 1 and GAP within 0..%lld (got %lld, %lld, %lld)",
                 MAX_QUAD_EDGES, MAX_QUAD_GAP, edges, cycles, gap);
        return -1;
    }
    struct quad_pair *q = NULL;
    for (int i = 0; i < n_pairs; i++) {
        struct quad_pair *p = &pairs[i];
        int same_a = p->a_port == ap && p->a_bit == ab, same_b = p->b_port == bp && p->b_bit == bb;
        int crossed = (p->a_port == bp && p->a_bit == bb) || (p->b_port == ap && p->b_bit == ab);
        if (same_a && same_b) {
            q = p;
            break;
        }
        if (same_a || same_b || crossed) {
            snprintf(err, err_len, "quad: %s or %s already belongs to the pair P%c%d P%c%d", arg[0], arg[1],
                     p->a_port, p->a_bit, p->b_port, p->b_bit);
            return -1;
        }
    }
    long long left = q ? (q->n - q->done) * q->sign : 0;
    long long total = left + edges, mag = total < 0 ? -total : total;
    if (cycles < gap * mag)
        cycles = gap * mag;
    if (mag && cycles < 2 * mag) {
        snprintf(err, err_len, "quad: %lld edges (%lld still pending) need at least %lld cycles (got %lld): "
                 "two cycles an edge, B's set-up and A's toggle", mag, left, 2 * mag, cycles);
        return -1;
    }
    if (!q) {
        if (n_pairs == MAX_QUAD_PAIRS) {
            snprintf(err, err_len, "quad: at most %d pin pairs", MAX_QUAD_PAIRS);
            return -1;
        }
        q = &pairs[n_pairs++];
        memset(q, 0, sizeof *q);
        q->a_port = ap, q->a_bit = ab, q->b_port = bp, q->b_bit = bb;
        /* start from both channels low, driven: the encoder is wired from now on */
        pin_drive(ap, ab, 0);
        pin_drive(bp, bb, 0);
    }
    trace_printf("{\"t\":%llu,\"ev\":\"quad\",\"a\":\"P%c%d\",\"b\":\"P%c%d\",\"edges\":%lld,\"cycles\":%lld,"
                 "\"pending\":%lld}\n",
                 (unsigned long long)H.avr->cycle, ap, ab, bp, bb, edges, cycles, left);
    q->start = H.avr->cycle;
    q->span = (uint64_t)cycles;
    q->n = mag;
    q->done = 0;
    q->sign = total < 0 ? -1 : 1;
    q->b_next = 1;
    arm(q);
    *pending = total;
    return 0;
}
