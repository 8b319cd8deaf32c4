/* The pose estimate (pose.h): one core/odom.h step a tick, outside the tick. */
#include "config.h" /* OMNIGEN_ENCODERS, the odometry's constants; OMNIGEN_IMU */
#ifdef OMNIGEN_ENCODERS
#include "pose.h"

#include "control.h"
#include "encoders.h"
#ifdef OMNIGEN_IMU
#include "imu.h"
#endif
#include "kin.h"
#include "odom.h"
#include "speed.h"

#ifdef OMNIGEN_IMU
/* A binary angle per core/gyro.h heading unit (LSB·tick/256), Q16: a turn is 360 · 256 · tick rate
 * · LSB per °/s units (MPU-6050: 131, 65.5, 32.8, 16.4 at FS_SEL 0..3); omnigen.twin.odom.gyro_bam_q16. */
#define POSE_LSB_X10 (IMU_FS_SEL == 0 ? 1310ULL : IMU_FS_SEL == 1 ? 655ULL : IMU_FS_SEL == 2 ? 328ULL : 164ULL)
#define POSE_GYRO_DEN (92160ULL * CONFIG_TICK_HZ * POSE_LSB_X10)
#define POSE_GYRO_BAM_Q16 ((uint32_t)((10ULL * (1ULL << 48) + POSE_GYRO_DEN / 2u) / POSE_GYRO_DEN))
_Static_assert(POSE_GYRO_BAM_Q16 > 0 && 10ULL * (1ULL << 48) / POSE_GYRO_DEN < (1ULL << 32), "the gyro's angle unit");
#endif

/* The counts a step takes were driven by the steering two ticks older than the control state:
 * tick k stages frame k + 1, and the step after tick k takes the counts of frame k − 1. */
enum { LAG = 2 };

static odom_pose_t pose;
static uint32_t last_ticks;
static int32_t last_left, last_right; /* the counts the last step took */
static uint8_t last_source;
static int32_t last_ds_q16; /* the last step's distance: the cross-track estimate's (control.c) */
static uint32_t gain_q24[LAG + 1], dir_bam[LAG + 1]; /* [0] the oldest, [LAG] the staged one */
static uint8_t seen_steer = 0xff;
static int32_t seen_value;
static uint8_t seen_mode;
static uint32_t seen_s_q8; /* a run's position: it only goes back when a `run` starts it again */
#ifdef OMNIGEN_IMU
static int32_t last_heading;
static uint8_t gyro_was_ok;
#endif

void pose_init(void)
{
    odom_reset(&pose);
    const uint32_t straight = odom_gain_q24(ENC_MM_Q24_PER_COUNT, 1u << 14, 1u << 14);
    for (uint8_t i = 0; i <= LAG; i++) {
        gain_q24[i] = straight;
        dir_bam[i] = 0;
    }
}

void pose_update(void)
{
    const control_state_t *c = control_state();
    /* the staged steering's side ratios and direction, looked up again only when it changes */
    if (c->steer != seen_steer || c->steer_value != seen_value) {
        kin_cmd_t k;
        if (c->steer == CONTROL_STEER_CRAB)
            kin_crab(c->steer_value, &k);
        else
            kin_lookup(c->steer_value, &k);
        seen_steer = c->steer;
        seen_value = c->steer_value;
        gain_q24[LAG] = odom_gain_q24(ENC_MM_Q24_PER_COUNT, k.ratio_q14[KIN_LEFT], k.ratio_q14[KIN_RIGHT]);
        dir_bam[LAG] = c->steer == CONTROL_STEER_CRAB ? odom_crab_dir(c->steer_value) : 0;
    }
    int32_t left, right;
    encoders_read(&left, &right);
    const int32_t dl = (int32_t)((uint32_t)left - (uint32_t)last_left);
    const int32_t dr = (int32_t)((uint32_t)right - (uint32_t)last_right);
    int32_t dth = odom_encoder_dth(dl, dr, ENC_BAM_PER_DCOUNT);
    uint8_t source = POSE_SRC_ENCODERS;
#ifdef OMNIGEN_IMU
    /* the gyro's heading once its bias is known and while it reads: its change since the last
     * step, both ends good (a fault holds the gyro's heading: the encoders stand in) */
    const int32_t h = imu_heading();
    const uint8_t ok = imu_bias_ready() && !(imu_flags() & IMU_FAULT);
    if (ok && gyro_was_ok) {
        dth = odom_gyro_dth((int32_t)((uint32_t)h - (uint32_t)last_heading), POSE_GYRO_BAM_Q16);
        source = POSE_SRC_GYRO;
    }
    last_heading = h;
    gyro_was_ok = ok;
#endif
    /* a run's start (a `run` in any mode, a running one's too) is the plan's origin */
    const uint8_t resumed = seen_mode == CONTROL_RUN || seen_mode == CONTROL_PAUSE || seen_mode == CONTROL_ABORT;
    if (c->mode == CONTROL_RUN && (!resumed || c->s_q8 < seen_s_q8)) {
        odom_reset(&pose);
        last_ds_q16 = 0;
    } else {
        last_ds_q16 = odom_step(&pose, (int32_t)((uint32_t)dl + (uint32_t)dr), gain_q24[0], dth, dir_bam[0]);
    }
    speed_update(dl, dr); /* the same frame's counts for the wheel-speed loop */
    seen_mode = c->mode;
    seen_s_q8 = c->s_q8;
    for (uint8_t i = 0; i < LAG; i++) {
        gain_q24[i] = gain_q24[i + 1];
        dir_bam[i] = dir_bam[i + 1];
    }
    last_ticks = c->ticks;
    last_left = left;
    last_right = right;
    last_source = source;
}

int32_t pose_ds_q16(void)
{
    return last_ds_q16;
}

void pose_read(pose_report_t *out)
{
    out->ticks = last_ticks;
    out->left = last_left;
    out->right = last_right;
    out->source = last_source;
    out->x_mm = odom_mm(pose.x_q16);
    out->y_mm = odom_mm(pose.y_q16);
    out->th_cdeg = odom_cdeg(pose.th);
}

#endif
