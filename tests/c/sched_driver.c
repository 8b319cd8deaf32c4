/* Host driver of firmware/core/sched.c (tests/test_sched.py): the check and the executor, command
 * by command, printing what the Python twin (omnigen/twin/sched.py) must print too.
 *
 *   sched_driver IMAGE < commands
 *   limits HASH16 MAX_STEP MAX_WHEEL KAPPA_MAX CRAB_MAX ACCEL_MAX   the sched_limits_t
 *   check BUDGET          check the whole image, BUDGET bytes per step: "check STATUS STEPS"
 *   feed                  the same through sched_check_feed byte by byte: "feed STATUS"
 *   start SETTLE          sched_open + sched_start
 *   tick LEAD_Q8          "t STATE DS A FLAGS POS_Q8 STEP INDEX"
 *   hold                  sched_hold
 *   prefetch              "p 0|1"
 *   run LEAD_Q8 PREFETCH  tick until SCHED_END, PREFETCH prefetch calls before each tick: one
 *                         "t ..." line per tick
 *   runn LEAD_Q8 PREFETCH N   the same, at most N ticks */
#include "io.h"
#include "sched.h"

static uint8_t image[65536];
static uint8_t read_image(uint16_t offset)
{
    return image[offset];
}

static void print_tick(const sched_t *s, uint8_t state, const sched_out_t *o)
{
    printf("t %u %lu %ld %u %lu %lu %u\n", state, (unsigned long)o->ds_q16, (long)o->a, o->flags,
           (unsigned long)sched_position_q8(s), (unsigned long)s->step_q16, s->index);
}

int main(int argc, char **argv)
{
    if (argc < 2)
        return 2;
    const long n = io_read_file(argv[1], image, sizeof image);
    if (n < 0)
        return 2;
    sched_limits_t lim = {.max_step_q16 = 0};
    sched_t s;
    char w[32];
    while (io_word(w, sizeof w)) {
        if (strcmp(w, "limits") == 0) {
            char hash[17];
            if (!io_word(hash, sizeof hash))
                return 3;
            for (int i = 0; i < SCHED_PLAN_HASH_BYTES; i++) {
                char byte[3] = {hash[2 * i], hash[2 * i + 1], 0};
                lim.plan_hash[i] = (uint8_t)strtoul(byte, NULL, 16);
            }
            lim.max_step_q16 = (uint32_t)io_ulong();
            lim.max_wheel_step_q16 = (uint32_t)io_ulong();
            lim.kappa_max_q32 = (int32_t)io_long();
            lim.crab_max_cdeg = (int16_t)io_long();
            lim.accel_max_q16 = (uint16_t)io_ulong();
        } else if (strcmp(w, "check") == 0) {
            const uint16_t budget = (uint16_t)io_ulong();
            sched_check_t c;
            sched_check_begin(&c, (uint16_t)n);
            unsigned steps = 0;
            uint8_t st;
            do {
                st = sched_check_step(&c, &lim, read_image, budget);
                steps++;
            } while (st == SCHED_PENDING && steps < 100000u);
            printf("check %u %u\n", st, steps);
        } else if (strcmp(w, "feed") == 0) {
            sched_check_t c;
            sched_check_begin(&c, (uint16_t)n);
            uint8_t st = SCHED_PENDING;
            for (long i = 0; i < n; i++)
                st = sched_check_feed(&c, &lim, image[i]);
            printf("feed %u\n", n ? st : c.status);
        } else if (strcmp(w, "start") == 0) {
            sched_open(&s, read_image);
            sched_start(&s, (uint8_t)io_ulong());
        } else if (strcmp(w, "tick") == 0) {
            sched_out_t o;
            const uint8_t st = sched_tick(&s, (uint16_t)io_ulong(), &o);
            print_tick(&s, st, &o);
        } else if (strcmp(w, "hold") == 0) {
            sched_hold(&s);
        } else if (strcmp(w, "prefetch") == 0) {
            printf("p %u\n", sched_prefetch(&s));
        } else if (strcmp(w, "run") == 0 || strcmp(w, "runn") == 0) {
            const uint16_t lead = (uint16_t)io_ulong();
            const unsigned long prefetch = io_ulong();
            unsigned long left = w[3] == 'n' ? io_ulong() : 0xFFFFFFFFul;
            uint8_t st;
            do {
                for (unsigned long k = 0; k < prefetch; k++)
                    (void)sched_prefetch(&s);
                sched_out_t o;
                st = sched_tick(&s, lead, &o);
                print_tick(&s, st, &o);
            } while (st != SCHED_END && --left);
        } else {
            return 3;
        }
    }
    return 0;
}
