/* Schedules, formats 2 and 3; see sched.h and docs/schedule.md. Integer only, no division in the tick. */
#include "sched.h"

#include "bytes.h"
/* OMNIGEN_IMU (a firmware with a gyro reads a crab's heading): the robot's config.h in a
 * firmware build; a host test of the core alone has none and passes -DOMNIGEN_IMU itself. */
#if defined(__has_include)
#if __has_include("config.h")
#include "config.h"
#endif
#endif
#include "fixmul.h"
#include "kin.h"

/* The flags a segment may carry: a crab's heading flag only where the heading hold reads it. */
#ifdef OMNIGEN_IMU
#define SCHED_FLAGS_READ (SCHED_FLAGS_KNOWN | SCHED_FLAG_HEADING)
#else
#define SCHED_FLAGS_READ SCHED_FLAGS_KNOWN
#endif

void sched_decode(struct sched_seg *g, const uint8_t b[SCHED_SEGMENT_BYTES])
{
    g->flags = b[SCHED_AT_SEG_FLAGS];
    g->settle = b[SCHED_AT_SEG_SETTLE];
    const uint16_t length_u = rd16(b + SCHED_AT_SEG_LENGTH);
    g->len_q16 = (uint32_t)length_u << (g->flags & SCHED_FLAG_COARSE ? SCHED_COARSE_SHIFT : SCHED_FINE_SHIFT);
    g->step_q16 = (uint32_t)rd16(b + SCHED_AT_SEG_STEP) << 4;
    g->a = (int32_t)rd32(b + SCHED_AT_SEG_A);
    g->b = (int32_t)rd32(b + SCHED_AT_SEG_B);
}

/* d >> 8 or d >> 12 as 16 bits: byte moves and a 4-bit shift of 16 bits, not a 32-bit shift
 * loop (what avr-gcc makes of a shift by 12 at -Os). */
static inline uint16_t seg_units(uint8_t flags, uint32_t d)
{
    _Static_assert(SCHED_FINE_SHIFT == 8 && SCHED_COARSE_SHIFT == 12, "unit shifts");
    const uint16_t fine = (uint16_t)(d >> 8);
    if (!(flags & SCHED_FLAG_COARSE))
        return fine;
    return (uint16_t)((uint16_t)(fine >> 4) | (uint16_t)((uint16_t)(uint8_t)(d >> 24) << 12));
}

int32_t sched_value_at(const struct sched_seg *g, uint32_t d)
{
    if ((g->flags & SCHED_KIND_MASK) != SCHED_KIND_ARC)
        return g->a;
    const uint16_t u = seg_units(g->flags, d);
    /* a + floor(b * u / 2^16) for a signed b: the tick's one multiply on b's two's complement
     * (floor(b_u * u / 2^16)), less 2^16 * u when b < 0 (b_u = b + 2^32); the sum wraps like
     * the int32 it ends in (the check keeps the result in range). */
    uint32_t v = (uint32_t)g->a + fixmul_u32_u16_shr16((uint32_t)g->b, u);
    if (g->b < 0)
        v -= (uint32_t)u << 16;
    return (int32_t)v;
}

static uint32_t abs32(int32_t v)
{
    return v < 0 ? 0u - (uint32_t)v : (uint32_t)v;
}

/* The faster side's wheel step at curvature kappa for a chassis step: floor(step * ratio / 2^14),
 * as the control tick computes it. */
static uint32_t wheel_step_q16(uint32_t step_q16, int32_t kappa_q32)
{
    kin_cmd_t cmd;
    kin_lookup(kappa_q32, &cmd);
    const uint16_t r = cmd.ratio_q14[KIN_LEFT] > cmd.ratio_q14[KIN_RIGHT] ? cmd.ratio_q14[KIN_LEFT]
                                                                          : cmd.ratio_q14[KIN_RIGHT];
    return fixmul_u32_u16_shr16(step_q16 << 2, r);
}

uint8_t sched_segment_ok(const struct sched_seg *g, const sched_limits_t *lim)
{
    if ((g->flags & (uint8_t)~SCHED_FLAGS_READ) || g->len_q16 == 0 || g->step_q16 == 0
        || g->step_q16 > lim->max_step_q16 || ((g->flags & SCHED_FLAG_CUSP) && g->settle == 0))
        return 0;
    switch (g->flags & SCHED_KIND_MASK) {
    case SCHED_KIND_ARC: {
#ifdef OMNIGEN_IMU
        if (g->flags & SCHED_FLAG_HEADING)
            return 0;
#endif
        const int32_t end = sched_value_at(g, g->len_q16);
        if (abs32(g->a) > (uint32_t)lim->kappa_max_q32 || abs32(end) > (uint32_t)lim->kappa_max_q32)
            return 0;
        /* The speed ratio grows with |kappa| (tables.py checks it of every table), and kappa is
         * linear along the segment: its ends bound the wheel speed. */
        return wheel_step_q16(g->step_q16, g->a) <= lim->max_wheel_step_q16
               && wheel_step_q16(g->step_q16, end) <= lim->max_wheel_step_q16;
    }
    case SCHED_KIND_CRAB: /* all wheels at the chassis speed */
#ifdef OMNIGEN_IMU
        if (g->flags & SCHED_FLAG_HEADING) /* b: the plan's heading, any int32 */
            return abs32(g->a) <= (uint32_t)lim->crab_max_cdeg && g->step_q16 <= lim->max_wheel_step_q16;
#endif
        return g->b == 0 && abs32(g->a) <= (uint32_t)lim->crab_max_cdeg && g->step_q16 <= lim->max_wheel_step_q16;
    default:
        return 0;
    }
}

/* ---- the check ---------------------------------------------------------------------------- */
void sched_check_begin(sched_check_t *c, uint16_t size_bytes)
{
    c->size = size_bytes;
    c->at = 0;
    c->crc = CRC16_INIT;
    c->prev_flags = 0;
    c->seg_byte = 0;
    c->count = 0;
    c->version = 0;
    c->plain = 0;
    c->status = SCHED_PENDING;
    if (size_bytes < SCHED_MIN_BYTES
        || (uint16_t)(size_bytes - SCHED_HEADER_BYTES - SCHED_CRC_BYTES) % SCHED_SEGMENT_BYTES != 0u)
        c->status = SCHED_ERR_SIZE;
    else
        c->count = (uint16_t)((uint16_t)(size_bytes - SCHED_HEADER_BYTES - SCHED_CRC_BYTES) / SCHED_SEGMENT_BYTES);
}

/* Header byte `at` (0..63): SCHED_OK, or why it is wrong. The 16-bit fields are checked at their
 * high byte (buf[0] holds the low one). An image planned for other robot parameters is foreign
 * before anything else it says is beyond this robot's limits: a limit found before the plan hash
 * (the acceleration) is held in prev_flags (unused until the segments) and reported after it. */
static uint8_t header_byte(sched_check_t *c, const sched_limits_t *lim, uint16_t at, uint8_t byte)
{
    const uint16_t word = (uint16_t)(c->buf[0] | (uint16_t)byte << 8);
    switch (at) {
    case SCHED_AT_MAGIC: return byte == (uint8_t)SCHED_MAGIC0 ? SCHED_OK : SCHED_ERR_VERSION;
    case SCHED_AT_MAGIC + 1: return byte == (uint8_t)SCHED_MAGIC1 ? SCHED_OK : SCHED_ERR_VERSION;
    case SCHED_AT_VERSION:
        c->version = byte;
        return byte == SCHED_FORMAT_PLAIN || byte == SCHED_FORMAT_VERSION ? SCHED_OK : SCHED_ERR_VERSION;
    case SCHED_AT_HEADER_BYTES: return byte == SCHED_HEADER_BYTES ? SCHED_OK : SCHED_ERR_VERSION;
    case SCHED_AT_SEGMENT_BYTES: return byte == SCHED_SEGMENT_BYTES ? SCHED_OK : SCHED_ERR_VERSION;
    case SCHED_AT_RESERVED: return byte == 0 ? SCHED_OK : SCHED_ERR_VERSION;
    case SCHED_AT_COUNT + 1: return word == c->count ? SCHED_OK : SCHED_ERR_SIZE;
    case SCHED_AT_IMAGE_BYTES + 1: return word == c->size ? SCHED_OK : SCHED_ERR_SIZE;
    case SCHED_AT_ACCEL + 1:
        c->prev_flags = word != 0 && word <= lim->accel_max_q16 ? 0 : 1;
        return SCHED_OK;
    default:
        if (at >= SCHED_AT_PLAN_HASH && at < SCHED_AT_PLAN_HASH + SCHED_PLAN_HASH_BYTES) {
            if (byte != lim->plan_hash[at - SCHED_AT_PLAN_HASH])
                return SCHED_ERR_FOREIGN;
            if (at == SCHED_AT_PLAN_HASH + SCHED_PLAN_HASH_BYTES - 1 && c->prev_flags) {
                c->prev_flags = 0;
                return SCHED_ERR_LIMITS;
            }
        }
        return SCHED_OK;
    }
}

/* The segment in c->buf on its own and after its predecessor. */
static uint8_t segment_done(sched_check_t *c, const sched_limits_t *lim, uint8_t first)
{
    struct sched_seg g;
    sched_decode(&g, c->buf);
    if ((g.flags & SCHED_KIND_MASK) == SCHED_KIND_REPEAT) {
        /* the period: segments since the last REPEAT, ending where the motors have stopped (so the
         * pass after it may start with any kind); prev_flags stays the period's last, which is
         * what the record after this one follows */
        const uint16_t period = rd16(c->buf + SCHED_AT_SEG_LENGTH), passes = rd16(c->buf + SCHED_AT_SEG_STEP);
        if (c->version != SCHED_FORMAT_VERSION || g.flags != SCHED_KIND_REPEAT || g.settle != 0 || g.a != 0
            || g.b != 0 || period == 0 || passes == 0 || period > c->plain || !(c->prev_flags & SCHED_FLAG_CUSP))
            return SCHED_ERR_LIMITS;
        c->plain = 0;
        return SCHED_OK;
    }
    c->plain++;
    if (!sched_segment_ok(&g, lim))
        return SCHED_ERR_LIMITS;
    /* kind and direction change only where the motors have stopped */
    const uint8_t mode = (uint8_t)(g.flags & (SCHED_KIND_MASK | SCHED_FLAG_REVERSE));
    if (!first && !(c->prev_flags & SCHED_FLAG_CUSP)
        && mode != (uint8_t)(c->prev_flags & (SCHED_KIND_MASK | SCHED_FLAG_REVERSE)))
        return SCHED_ERR_LIMITS;
    c->prev_flags = g.flags;
    return SCHED_OK;
}

uint8_t sched_check_feed(sched_check_t *c, const sched_limits_t *lim, uint8_t byte)
{
    if (c->at >= c->size)
        return c->status;
    const uint16_t at = c->at++;
    if (c->count == 0) { /* a size no image has (sched_check_begin): nothing to look at */
    } else if (at < (uint16_t)(c->size - SCHED_CRC_BYTES)) {
        c->crc = crc16_update(c->crc, byte);
        if (c->status == SCHED_PENDING) {
            uint8_t verdict;
            if (at < SCHED_HEADER_BYTES) {
                verdict = header_byte(c, lim, at, byte);
                c->buf[0] = byte;
            } else {
                c->buf[c->seg_byte++] = byte;
                verdict = SCHED_OK;
                if (c->seg_byte == SCHED_SEGMENT_BYTES) {
                    verdict = segment_done(c, lim, at == SCHED_HEADER_BYTES + SCHED_SEGMENT_BYTES - 1u);
                    c->seg_byte = 0;
                }
            }
            if (verdict != SCHED_OK)
                c->status = verdict;
        }
    } else if (at == (uint16_t)(c->size - SCHED_CRC_BYTES)) { /* the CRC, low byte first */
        c->buf[0] = byte;
    } else if (c->status == SCHED_PENDING) {
        c->status = (uint16_t)(c->buf[0] | (uint16_t)byte << 8) == c->crc ? SCHED_OK : SCHED_ERR_CRC;
    }
    return c->at == c->size ? c->status : SCHED_PENDING;
}

uint8_t sched_check_step(sched_check_t *c, const sched_limits_t *lim, sched_read_fn read, uint16_t budget)
{
    while (c->at < c->size && budget--)
        (void)sched_check_feed(c, lim, read(c->at));
    return c->at < c->size ? SCHED_PENDING : c->status;
}

/* ---- the executor ---------------------------------------------------------------------------- */
static uint16_t record_at(uint16_t rec)
{
    return (uint16_t)(SCHED_HEADER_BYTES + rec * SCHED_SEGMENT_BYTES);
}

static uint16_t read16(const sched_t *s, uint16_t at)
{
    return (uint16_t)(s->read(at) | (uint16_t)s->read((uint16_t)(at + 1u)) << 8);
}

/* s->rec onto the next segment's record: a REPEAT record sends it back over its period while
 * passes are left, then on past it. At most two turns: a REPEAT never follows a REPEAT, and a
 * period starts at a segment (the check). */
static void cursor_resolve(sched_t *s)
{
    while (s->rec < s->count && (s->read(record_at(s->rec)) & SCHED_KIND_MASK) == SCHED_KIND_REPEAT) {
        const uint16_t at = record_at(s->rec);
        if (s->rep_at != s->rec) { /* arrived at it from its period's first pass */
            s->rep_at = s->rec;
            s->rep_left = read16(s, (uint16_t)(at + SCHED_AT_SEG_STEP));
        }
        if (s->rep_left) {
            s->rep_left--;
            s->rec = (uint16_t)(s->rec - read16(s, (uint16_t)(at + SCHED_AT_SEG_LENGTH)));
        } else {
            s->rep_at = SCHED_NO_REPEAT;
            s->rec++;
        }
    }
}

/* The segment at the cursor, and the cursor on to the one after it. */
static void read_next(sched_t *s, struct sched_seg *g)
{
    uint8_t b[SCHED_SEGMENT_BYTES];
    const uint16_t at = record_at(s->rec);
    for (uint8_t k = 0; k < SCHED_SEGMENT_BYTES; k++)
        b[k] = s->read((uint16_t)(at + k));
    sched_decode(g, b);
    s->rec++;
    cursor_resolve(s);
}

/* A segment follows the current one (decoded already, or at the cursor). */
static uint8_t has_next(const sched_t *s)
{
    return s->nxt_ready || s->rec < s->count;
}

void sched_open(sched_t *s, sched_read_fn read)
{
    s->read = read;
    s->count = (uint16_t)(read(SCHED_AT_COUNT) | (uint16_t)read(SCHED_AT_COUNT + 1) << 8);
    s->accel_q16 = (uint16_t)(read(SCHED_AT_ACCEL) | (uint16_t)read(SCHED_AT_ACCEL + 1) << 8);
    sched_start(s, 0);
}

void sched_start(sched_t *s, uint8_t settle_ticks)
{
    s->index = 0;
    s->pos_q16 = s->lead_q16 = s->step_q16 = s->done_q8 = 0;
    s->lead_d_q16 = s->lead_step_q16 = 0; /* fixmul(0, lead) = 0: consistent */
    s->lead_of_q8 = 0;
    s->nxt_ready = 0;
    s->seg = &s->buf[0];
    s->nxt = &s->buf[1];
    s->rec = 0;
    s->rep_at = SCHED_NO_REPEAT;
    s->rep_left = 0;
    read_next(s, s->seg);
    s->settle = settle_ticks;
    s->state = settle_ticks ? SCHED_SETTLE : SCHED_DRIVE;
}

uint8_t sched_prefetch(sched_t *s)
{
    if (s->nxt_ready || s->state == SCHED_END || s->rec >= s->count)
        return 0;
    read_next(s, s->nxt);
    s->nxt_ready = 1;
    return 1;
}

/* Leave the current segment for the next one (decoded ahead by sched_prefetch between ticks,
 * or now): the two buffers swap, nothing is copied. */
static void enter_next(sched_t *s)
{
    s->done_q8 += s->seg->len_q16 >> 8; /* lengths are whole 1/256 mm */
    if (!s->nxt_ready)
        read_next(s, s->nxt);
    struct sched_seg *const was = s->seg;
    s->seg = s->nxt;
    s->nxt = was;
    s->nxt_ready = 0;
    s->index++;
}

/* The segment chain ends with the current segment: a cusp or the last one. */
static uint8_t chain_ends(const sched_t *s)
{
    return (s->seg->flags & SCHED_FLAG_CUSP) || !has_next(s);
}

static int32_t lead_value(sched_t *s, uint32_t at)
{
    if (at < s->seg->len_q16)
        return sched_value_at(s->seg, at);
    if (chain_ends(s))
        return sched_value_at(s->seg, s->seg->len_q16);
    (void)sched_prefetch(s);
    uint32_t d = at - s->seg->len_q16;
    if (d > s->nxt->len_q16)
        d = s->nxt->len_q16; /* held at the next segment's end */
    return sched_value_at(s->nxt, d);
}

/* Every tick but the common one (below): settling, the end, and a step or a lead position that
 * reaches the segment's end. */
static uint8_t sched_tick_full(sched_t *s, uint16_t lead_q8, sched_out_t *out)
{
    out->ds_q16 = 0;
    out->flags = s->seg->flags;
    if (s->state == SCHED_END) {
        out->a = sched_value_at(s->seg, s->seg->len_q16);
        return SCHED_END;
    }
    if (s->state == SCHED_SETTLE) { /* steer first, then drive: a wheel swinging as it rolls slips */
        out->a = sched_value_at(s->seg, 0);
        if (--s->settle == 0)
            s->state = SCHED_DRIVE;
        return s->state;
    }
    /* the speed: toward the segment's by the image's acceleration */
    uint32_t step = s->step_q16;
    const uint32_t target = s->seg->step_q16, accel = s->accel_q16;
    if (step < target)
        step = target - step > accel ? step + accel : target;
    else
        step = step - target > accel ? step - accel : target;
    s->step_q16 = step;
    /* the servos: the value at the frame's middle plus the pre-steer */
    uint32_t at = s->pos_q16 + fixmul_u32_u16_shr16(step << 8, lead_q8);
    if (at < s->lead_q16)
        at = s->lead_q16;
    s->lead_q16 = at;
    out->a = lead_value(s, at);
    /* the advance: within the segment, or on across its end (several short ones if need be);
     * a cusp or the last segment stops it at the end exactly */
    if (step < s->seg->len_q16 - s->pos_q16) {
        s->pos_q16 += step;
        out->ds_q16 = step;
        return SCHED_DRIVE;
    }
    uint32_t left = step;
    for (;;) {
        const uint32_t room = s->seg->len_q16 - s->pos_q16;
        if (left < room) {
            s->pos_q16 += left;
            break;
        }
        if (chain_ends(s)) {
            out->ds_q16 = step - left + room;
            s->pos_q16 = s->seg->len_q16;
            if (!has_next(s)) {
                s->state = SCHED_END;
            } else { /* a cusp: stop, steer to the next segment, then go on from rest */
                const uint8_t settle = s->seg->settle;
                enter_next(s);
                s->pos_q16 = s->lead_q16 = s->step_q16 = 0;
                s->settle = settle;
                s->state = SCHED_SETTLE;
            }
            return s->state;
        }
        left -= room;
        s->lead_q16 = s->lead_q16 > s->seg->len_q16 ? s->lead_q16 - s->seg->len_q16 : 0;
        enter_next(s);
        s->pos_q16 = 0;
    }
    out->ds_q16 = step;
    return SCHED_DRIVE;
}

/* The common tick: driving, the step and its lead position both inside the current segment. The
 * same arithmetic as sched_tick_full, on locals: the ramp, the lead distance (recomputed only when
 * the step changed: it is a function of it), the value, the advance. */
uint8_t sched_tick(sched_t *s, uint16_t lead_q8, sched_out_t *out)
{
    if (s->state != SCHED_DRIVE)
        return sched_tick_full(s, lead_q8, out);
    const struct sched_seg *const g = s->seg;
    uint32_t step = s->step_q16;
    const uint32_t target = g->step_q16;
    if (step != target) {
        const uint32_t accel = s->accel_q16;
        if (step < target)
            step = target - step > accel ? step + accel : target;
        else
            step = step - target > accel ? step - accel : target;
    }
    if (step != s->lead_step_q16 || lead_q8 != s->lead_of_q8) {
        s->lead_step_q16 = step;
        s->lead_of_q8 = lead_q8;
        s->lead_d_q16 = fixmul_u32_u16_shr16(step << 8, lead_q8);
    }
    const uint32_t pos = s->pos_q16, len = g->len_q16;
    uint32_t at = pos + s->lead_d_q16;
    if (at < s->lead_q16)
        at = s->lead_q16;
    if (at >= len || step >= len - pos)
        return sched_tick_full(s, lead_q8, out); /* it reaches the segment's end: the full tick */
    s->step_q16 = step;
    s->lead_q16 = at;
    s->pos_q16 = pos + step;
    out->ds_q16 = step;
    out->flags = g->flags;
    out->a = sched_value_at(g, at);
    return SCHED_DRIVE;
}

void sched_copy(sched_t *dst, const sched_t *src)
{
    *dst = *src;
    dst->seg = &dst->buf[src->seg == &src->buf[0] ? 0 : 1];
    dst->nxt = &dst->buf[src->nxt == &src->buf[0] ? 0 : 1];
}
