/* The gyro (an MPU-6050 on TWI, docs/sensors.md): configured at boot, its yaw axis's rate
 * read once a tick. Compiled only with OMNIGEN_IMU. No TWI register here: all bus work goes through twi.h. */
#ifndef IMU_H
#define IMU_H

#include <stdint.h>

#ifndef IMU_ADDR
#define IMU_ADDR 0x68 /* AD0 low */
#endif
#ifndef IMU_FS_SEL
#define IMU_FS_SEL 1 /* GYRO_CONFIG full scale: ±500 °/s, 65.5 LSB per °/s */
#endif
#ifndef IMU_SMPLRT_DIV
#define IMU_SMPLRT_DIV 9 /* 1 kHz / (1 + 9) = 100 Hz, twice the tick's rate */
#endif
#ifndef IMU_YAW_AXIS
#define IMU_YAW_AXIS 2 /* the gyro axis read as the robot's yaw: 0 x, 1 y, 2 z */
#endif
#ifndef IMU_YAW_SIGN
#define IMU_YAW_SIGN 1 /* the robot's yaw rate (counter-clockwise from above) is this times the axis's */
#endif

enum {
    IMU_READY = 1,     /* configured and WHO_AM_I matched */
    IMU_FAULT = 2,     /* the last init or read failed: open loop */
    IMU_BAD_ID = 4,    /* WHO_AM_I answered something else */
};

void imu_init(void);
/* Once per control tick: takes the read the last tick asked for and decides the next one ... */
void imu_tick(void);
/* ... which this queues on the bus, called right after the tick (main loop). */
void imu_start(void);
uint8_t imu_flags(void);
uint8_t imu_who_am_i(void);
int16_t imu_gyro_z_raw(void); /* the last good Z sample, LSB as GYRO_CONFIG sets */
uint16_t imu_reads_ok(void);
uint16_t imu_reads_failed(void);
/* The bias (core/gyro.h): known after the first GYRO_BIAS_SAMPLES good reads (10.24 s at 50 Hz),
 * in LSB/256; the heading from then on, in LSB·tick/256, counter-clockwise positive. */
uint8_t imu_bias_ready(void);
int32_t imu_bias_q8(void);
int32_t imu_heading(void); /* scaled by imu.gyro_scale_ppm (imu_set_scale_ppm) */
/* The setting imu.gyro_scale_ppm: the heading read × (1 + ppm / 10^6). Outside the tick. */
void imu_set_scale_ppm(int16_t ppm);

#endif
