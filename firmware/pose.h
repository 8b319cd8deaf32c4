/* The pose estimate (docs/sensors.md): x, y and the heading from the wheel encoders, the heading
 * from the gyro where one is built in and ready. Compiled only with OMNIGEN_ENCODERS (the
 * distance is the encoders'); the arithmetic is core/odom.h's. */
#ifndef POSE_H
#define POSE_H

#include <stdint.h>

enum { POSE_SRC_ENCODERS = 0, POSE_SRC_GYRO = 1 }; /* where the last step's heading came from */

typedef struct {
    uint32_t ticks;     /* control ticks at the last step */
    int32_t x_mm, y_mm; /* from the pose's start: x along its heading, y to its left */
    int32_t th_cdeg;    /* heading, 0.01°, counter-clockwise, [-18000, 18000] */
    int32_t left, right; /* the encoder counts the last step took */
    uint8_t source;     /* POSE_SRC_* */
} pose_report_t;

void pose_init(void);
/* Once a tick, after it (main loop, after imu_start): takes the counts and the gyro's heading
 * since the last call. A run's start restarts the pose at (0, 0, 0). */
void pose_update(void);
void pose_read(pose_report_t *out);
/* The distance the last pose_update moved (mm·2^16, signed: reverse < 0; 0 at a run's start). */
int32_t pose_ds_q16(void);

#endif
