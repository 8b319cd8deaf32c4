/* The gyro's bring-up and periodic read (imu.h): a state machine the tick steps, so nothing here
 * waits on the bus. A failure sets IMU_FAULT and the init is retried after IMU_RETRY_TICKS. */
#include "config.h" /* OMNIGEN_IMU and the gyro's settings, from the robot file's [imu] */
#ifdef OMNIGEN_IMU
#include "imu.h"

#include "gyro.h"
#include "gyro_scale.h"
#include "twi.h"

enum {
    REG_SMPLRT_DIV = 0x19,
    REG_CONFIG = 0x1A,
    REG_GYRO_CONFIG = 0x1B,
    REG_GYRO_XOUT_H = 0x43, /* then Y at 0x45, Z at 0x47: two bytes each, high first */
    REG_PWR_MGMT_1 = 0x6B,
    REG_WHO_AM_I = 0x75,
    WHO_AM_I_VALUE = 0x68,
};
enum { IMU_RETRY_TICKS = 50 }; /* 1 s between attempts at an absent or failed device */

/* The configuration, in order: awake on the X gyro's clock; DLPF 44 Hz (1 kHz sampling); the
 * sample rate (1 kHz / (1 + IMU_SMPLRT_DIV)); the full scale. */
static const uint8_t CONFIG_WRITES[][2] = {
    {REG_PWR_MGMT_1, 0x01},
    {REG_CONFIG, 0x03},
    {REG_SMPLRT_DIV, IMU_SMPLRT_DIV},
    {REG_GYRO_CONFIG, (uint8_t)(IMU_FS_SEL << 3)},
};
_Static_assert(sizeof CONFIG_WRITES / sizeof CONFIG_WRITES[0] <= TWI_QUEUE, "the writes queue at once");
enum { N_WRITES = sizeof CONFIG_WRITES / sizeof CONFIG_WRITES[0] };

enum { S_START, S_CONFIG, S_ID, S_RUN, S_WAIT };
static uint8_t stage; /* S_*; a byte, not an int: the tick switches on it */
static twi_xfer_t xfers[N_WRITES];
static uint8_t buf[2];
static uint8_t flags, who, wait_ticks;
static int16_t gyro_z;
static uint16_t reads_ok, reads_failed;
/* The band around the bias a sample at a stop must fall in to refine it: 1 °/s, in LSB/256
 * (131 LSB per °/s at FS_SEL 0, halved per step). */
#define IMU_REST_BAND_Q8 ((int32_t)(131 >> IMU_FS_SEL) * 256)

static gyro_est_t est; /* the bias from the first good samples at boot, then the heading */
static uint8_t fresh;  /* gyro_z is a good read the estimate has not taken yet */
/* The stop the bias is refined at: ticks still in a row, and the steering they were still at (a
 * new servo target, even arc to arc, starts the count again). */
static uint8_t still_ticks;
static uint8_t still_steer;
static int32_t still_value;

void imu_init(void)
{
    twi_init();
    stage = S_START;
    gyro_est_reset(&est);
}

static void fail(void)
{
    flags = (uint8_t)((flags & (uint8_t)~IMU_READY) | IMU_FAULT);
    if (reads_failed != 0xffffu)
        reads_failed++;
    stage = S_WAIT;
    wait_ticks = IMU_RETRY_TICKS;
}

/* What imu_start queues next: the tick only decides, so the bus's first interrupt (the START,
 * at once) lands after the tick, not inside it. */
enum { P_NONE, P_CONFIG, P_ID, P_GYRO };
static uint8_t pending; /* P_* */

/* Field by field: a whole-struct assignment costs the tick a copy through the stack. */
static void start_read(uint8_t reg, uint8_t n)
{
    twi_xfer_t *x = &xfers[0];
    x->addr = IMU_ADDR;
    x->reg = reg;
    x->wn = 0;
    x->rn = n;
    x->rbuf = buf;
    x->state = TWI_QUEUED;
    pending = reg == REG_WHO_AM_I ? P_ID : P_GYRO;
}

/* Right after the tick: is the chassis at a stop? The read taken now left the bus after the
 * last tick, so the settle covers that lag, the motors' coast and a servo's last movement. */
static uint8_t at_stop(uint8_t still, uint8_t steer, int32_t steer_value)
{
    if (!still || steer != still_steer || steer_value != still_value) {
        still_ticks = 0;
        still_steer = steer;
        still_value = steer_value;
        return 0;
    }
    if (still_ticks < GYRO_REST_SETTLE_TICKS)
        still_ticks++;
    return still_ticks == GYRO_REST_SETTLE_TICKS;
}

void imu_start(uint8_t still, uint8_t steer, int32_t steer_value)
{
    const uint8_t stop = at_stop(still, steer, steer_value);
    if (fresh) { /* here, not in the tick: its 32-bit sums cost the tick ~40 cycles */
        fresh = 0;
        gyro_est_step(&est, gyro_z, IMU_YAW_SIGN);
        if (stop) /* the crab switch yaws the chassis while the servos swing: never those */
            gyro_est_rest(&est, gyro_z, IMU_REST_BAND_Q8);
    }
    if (pending == P_CONFIG) {
        /* set up here, not in the tick: four struct writes would take a run's tick past its
         * 1,000 cycles at every retry of an absent gyro */
        for (uint8_t i = 0; i < N_WRITES; i++) {
            xfers[i] = (twi_xfer_t){.addr = IMU_ADDR, .reg = CONFIG_WRITES[i][0], .wdata = CONFIG_WRITES[i][1],
                                    .wn = 1, .state = TWI_QUEUED};
            if (!twi_submit(&xfers[i])) /* the queue is empty here: it takes all four */
                xfers[i].state = TWI_NACK;
        }
    } else if (pending != P_NONE && !twi_submit(&xfers[0])) {
        xfers[0].state = TWI_NACK;
    }
    pending = P_NONE;
}

void imu_tick(void)
{
    twi_tick();
    switch (stage) {
    case S_START:
        for (uint8_t i = 0; i < N_WRITES; i++)
            xfers[i].state = TWI_QUEUED; /* S_CONFIG waits for imu_start to send them */
        pending = P_CONFIG;
        stage = S_CONFIG;
        break;
    case S_CONFIG:
        for (uint8_t i = 0; i < N_WRITES; i++) {
            if (xfers[i].state == TWI_QUEUED)
                return; /* next tick */
            if (xfers[i].state != TWI_OK) {
                fail();
                return;
            }
        }
        start_read(REG_WHO_AM_I, 1);
        stage = S_ID;
        break;
    case S_ID:
        if (xfers[0].state == TWI_QUEUED)
            break;
        if (xfers[0].state != TWI_OK) {
            fail();
            break;
        }
        who = buf[0];
        if (who != WHO_AM_I_VALUE) {
            flags |= IMU_BAD_ID;
            fail();
            break;
        }
        flags = (uint8_t)((flags & (uint8_t)~IMU_BAD_ID) | IMU_READY);
        start_read(REG_GYRO_XOUT_H + 2 * IMU_YAW_AXIS, 2);
        stage = S_RUN;
        break;
    case S_RUN: /* the read the last tick started: one tick late */
        if (xfers[0].state == TWI_QUEUED)
            break; /* still on the bus: the timeout decides */
        if (xfers[0].state != TWI_OK) {
            fail();
            break;
        }
        gyro_z = (int16_t)(((uint16_t)buf[0] << 8) | buf[1]); /* big-endian two's complement */
        fresh = 1; /* into the estimate by imu_start, outside the tick; a failed read adds nothing */
        flags &= (uint8_t)~IMU_FAULT;
        if (reads_ok != 0xffffu)
            reads_ok++;
        xfers[0].state = TWI_QUEUED; /* the same read again (start_read set it up) */
        pending = P_GYRO;
        break;
    case S_WAIT:
        if (--wait_ticks == 0)
            stage = S_START;
        break;
    }
}

uint8_t imu_flags(void) { return flags; }
uint8_t imu_who_am_i(void) { return who; }
int16_t imu_gyro_z_raw(void) { return gyro_z; }
uint16_t imu_reads_ok(void) { return reads_ok; }
uint16_t imu_reads_failed(void) { return reads_failed; }
uint8_t imu_bias_ready(void) { return gyro_est_ready(&est); }
int32_t imu_bias_q8(void) { return est.bias_q8; }

/* imu.gyro_scale_ppm (a setting), as core/gyro_scale.h's Q20 factor: applied where the heading
 * is read, so the integration (and the tick) never pays for it. */
static int32_t scale_q20;
static gyro_unwrap_t unwrap;

void imu_set_scale_ppm(int16_t ppm) { scale_q20 = gyro_scale_q20(ppm); }
int32_t imu_heading(void) { return gyro_scaled(&unwrap, est.heading, scale_q20); }
#endif
