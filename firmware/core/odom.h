/* The pose estimate (x, y, heading) from the wheel encoders and the gyro, in fixed point
 * (docs/sensors.md). Header-only and hardware-free: firmware/odom.c includes it (so a build
 * without OMNIGEN_ENCODERS compiles none of it) and the host tests compile it against its twin,
 * omnigen/twin/odom.py.
 *
 * Units: x and y in mm·2^16, kept modulo 2^32 and read as int32 (±32.7 m); the heading a binary
 * angle, 2^32 a turn, counter-clockwise from the pose's start (it wraps by itself). A step takes
 * the two sides' counts since the last step (their sum: the distance), the heading's change
 * (from the gyro or the encoders' difference, the caller's choice) and the direction the chassis
 * moves in relative to its heading (the crab angle; 0 on arcs). The step moves the position by
 * the distance along heading + half the change + that direction (the chord of an arc). */
#ifndef CORE_ODOM_H
#define CORE_ODOM_H

#include <stdint.h>

#include "progmem.h"

/* sin over a quarter turn, Q15: round(32768 · sin(i · 90° / 256)), i = 0..256. Written by
 * omnigen/twin/odom.py's sin_table() (tests/test_odom.py checks every entry). */
static const uint16_t ODOM_SIN_Q15[257] CORE_CONST_DATA = {
    0, 201, 402, 603, 804, 1005, 1206, 1407, 1608, 1809, 2009, 2210, 2411, 2611, 2811, 3012,
    3212, 3412, 3612, 3812, 4011, 4211, 4410, 4609, 4808, 5007, 5205, 5404, 5602, 5800, 5998, 6195,
    6393, 6590, 6787, 6983, 7180, 7376, 7571, 7767, 7962, 8157, 8351, 8546, 8740, 8933, 9127, 9319,
    9512, 9704, 9896, 10088, 10279, 10469, 10660, 10850, 11039, 11228, 11417, 11605, 11793, 11980, 12167, 12354,
    12540, 12725, 12910, 13095, 13279, 13463, 13646, 13828, 14010, 14192, 14373, 14553, 14733, 14912, 15091, 15269,
    15447, 15624, 15800, 15976, 16151, 16326, 16500, 16673, 16846, 17018, 17190, 17361, 17531, 17700, 17869, 18037,
    18205, 18372, 18538, 18703, 18868, 19032, 19195, 19358, 19520, 19681, 19841, 20001, 20160, 20318, 20475, 20632,
    20788, 20943, 21097, 21251, 21403, 21555, 21706, 21856, 22006, 22154, 22302, 22449, 22595, 22740, 22884, 23028,
    23170, 23312, 23453, 23593, 23732, 23870, 24008, 24144, 24279, 24414, 24548, 24680, 24812, 24943, 25073, 25202,
    25330, 25457, 25583, 25708, 25833, 25956, 26078, 26199, 26320, 26439, 26557, 26674, 26791, 26906, 27020, 27133,
    27246, 27357, 27467, 27576, 27684, 27791, 27897, 28002, 28106, 28209, 28311, 28411, 28511, 28610, 28707, 28803,
    28899, 28993, 29086, 29178, 29269, 29359, 29448, 29535, 29622, 29707, 29792, 29875, 29957, 30038, 30118, 30196,
    30274, 30350, 30425, 30499, 30572, 30644, 30715, 30784, 30853, 30920, 30986, 31050, 31114, 31177, 31238, 31298,
    31357, 31415, 31471, 31527, 31581, 31634, 31686, 31737, 31786, 31834, 31881, 31927, 31972, 32015, 32058, 32099,
    32138, 32177, 32214, 32251, 32286, 32319, 32352, 32383, 32413, 32442, 32470, 32496, 32522, 32546, 32568, 32590,
    32610, 32629, 32647, 32664, 32679, 32693, 32706, 32718, 32729, 32738, 32746, 32753, 32758, 32762, 32766, 32767,
    32768,
};

typedef struct {
    uint32_t x_q16, y_q16; /* mm·2^16, modulo 2^32 */
    uint32_t th;           /* 2^32 a turn, counter-clockwise */
} odom_pose_t;

static inline void odom_reset(odom_pose_t *p)
{
    p->x_q16 = 0;
    p->y_q16 = 0;
    p->th = 0;
}

/* sin of a binary angle in Q15 (|result| <= 32768): the quarter table, its 256 steps each
 * interpolated linearly over the angle's next 16 bits (the error stays under 2^-15 of the
 * table's own rounding plus 5e-6). */
static inline int32_t odom_sin_q15(uint32_t a)
{
    uint32_t q = a & 0x3fffffffu; /* the angle within its quarter */
    if (a & 0x40000000u)          /* the second and fourth quarters run the table backwards */
        q = 0x40000000u - q;      /* 1..2^30 */
    const uint16_t i = (uint16_t)(q >> 22);
    const uint16_t f = (uint16_t)(q >> 6); /* the fraction between entries i and i + 1, Q16 */
    int32_t s = (int32_t)CORE_READ_U16(&ODOM_SIN_Q15[i]);
    if (f) /* i < 256 here: q = 2^30 has no fraction */
        s += (int32_t)(((uint32_t)(CORE_READ_U16(&ODOM_SIN_Q15[i + 1]) - CORE_READ_U16(&ODOM_SIN_Q15[i])) * f) >> 16);
    return a & 0x80000000u ? -s : s;
}

static inline int32_t odom_cos_q15(uint32_t a) { return odom_sin_q15(a + 0x40000000u); }

/* mm (Q24) of the chassis centre's path per count of the two sides' sum, at the steering's
 * wheel speed ratios (kin.h ratio_q14: side wheel speed / chassis speed): the sides roll
 * ratio_left·s and ratio_right·s where the centre rolls s. Straight, ratio 1 and 1: half a
 * count's mm. Computed when the steering changes (one division). */
static inline uint32_t odom_gain_q24(uint32_t mm_q24_per_count, uint16_t ratio_left_q14, uint16_t ratio_right_q14)
{
    const uint32_t sum = (uint32_t)ratio_left_q14 + ratio_right_q14;
    if (sum == 0)
        return 0;
    return (uint32_t)((((uint64_t)mm_q24_per_count << 14) + sum / 2u) / sum);
}

/* The heading's change from the gyro's (core/gyro.h: LSB·tick/256): times bam_q16, the binary
 * angle per unit in Q16, floored. */
static inline int32_t odom_gyro_dth(int32_t dh, uint32_t bam_q16)
{
    return (int32_t)(((int64_t)dh * (int64_t)bam_q16) >> 16);
}

/* The heading's change from the encoders' difference (right − left counts, counter-clockwise
 * positive): times the binary angle a count of difference turns, modulo a turn. */
static inline int32_t odom_encoder_dth(int32_t d_left, int32_t d_right, uint32_t bam_per_count)
{
    return (int32_t)(((uint32_t)d_right - (uint32_t)d_left) * bam_per_count);
}

/* One step: d_sum the two sides' counts since the last step (left + right), gain_q24 from
 * odom_gain_q24, dth the heading's change, dir the direction of motion off the heading. Returns
 * the distance it moved, mm·2^16, signed (the cross-track estimate's, core/track.h). */
static inline int32_t odom_step(odom_pose_t *p, int32_t d_sum, uint32_t gain_q24, int32_t dth, uint32_t dir)
{
    const int32_t ds_q16 = (int32_t)(((int64_t)d_sum * (int64_t)gain_q24) >> 8);
    const uint32_t along = p->th + (uint32_t)(dth >> 1) + dir; /* the arc's chord */
    p->th += (uint32_t)dth;
    p->x_q16 += (uint32_t)(int32_t)(((int64_t)ds_q16 * odom_cos_q15(along)) >> 15);
    p->y_q16 += (uint32_t)(int32_t)(((int64_t)ds_q16 * odom_sin_q15(along)) >> 15);
    return ds_q16;
}

/* Whole mm, rounded half up; the heading in 0.01°, rounded, in [-18000, 18000]. */
static inline int32_t odom_mm(uint32_t q16)
{
    return (int32_t)(((int64_t)(int32_t)q16 + 0x8000) >> 16);
}

static inline int32_t odom_cdeg(uint32_t th)
{
    return (int32_t)(((int64_t)(int32_t)th * 36000 + 0x80000000LL) >> 32);
}

/* A crab angle (0.01°, |phi| <= 9000) as a binary angle: 2^32 / 36000 = 119,304.6 per 0.01°. */
static inline uint32_t odom_crab_dir(int32_t phi_cdeg)
{
    return (uint32_t)(phi_cdeg * (int32_t)119305);
}

#endif
