/* Curvature -> servo commands and wheel speed ratios, from the generated tables.
 * Hardware-free: integer only, no division, builds on the host (tests compare it bit for bit
 * with omnigen.plan.tables' Python model). Formats: docs/fixedpoint.md, docs/tables.md. */
#ifndef CORE_KIN_H
#define CORE_KIN_H

#include <stdint.h>

enum { KIN_FL = 0, KIN_FR = 1, KIN_RL = 2, KIN_RR = 3, KIN_MODULES = 4 };
enum { KIN_LEFT = 0, KIN_RIGHT = 1 };

typedef struct {
    uint16_t servo_ocr[KIN_MODULES]; /* OCR values: trim, reversal and pulse clamp applied */
    uint16_t ratio_q14[2];           /* wheel speed / chassis speed, per side, Q2.14 */
} kin_cmd_t;

/* Each module's calibration (the settings' trim and reversal, set by kin_set_module outside the
 * tick): BASE (the straight-ahead OCR in 1/256 tick, +128) and whether its servo is reversed. */
typedef struct {
    int32_t base_q8[KIN_MODULES];
    uint8_t reversed; /* bit m: module m's servo is mounted reversed */
    uint8_t flipped;  /* bit m: ... unlike in the robot file the tables were built from */
} kin_modules_t;
extern kin_modules_t kin_modules;

/* The robot file's calibration (the tables' defaults). */
void kin_init(void);
/* Module m's trim (1/256 tick, within ±KIN_TRIM_MAX_Q8: the caller checks) and reversal. */
void kin_set_module(uint8_t m, int16_t trim_q8, uint8_t reversed);

/* The lookup with the robot file's reversals built in (on the AVR: assembly), and the portable
 * one (every sign at run time); both give the same results. */
void kin_lookup_fast(int32_t kappa_q32, kin_cmd_t *out);
void kin_lookup_portable(int32_t kappa_q32, kin_cmd_t *out);

/* |kappa| beyond the table's range saturates at the table's end (radius_min). With the robot
 * file's reversals (any trims) the fast path; a reversal set otherwise at run time takes the
 * portable C (the same results, about twice the cycles on the AVR), until the robot file says
 * so too and the firmware is rebuilt. */
static inline void kin_lookup(int32_t kappa_q32, kin_cmd_t *out)
{
    if (kin_modules.flipped)
        kin_lookup_portable(kappa_q32, out);
    else
        kin_lookup_fast(kappa_q32, out);
}
/* Crab: every wheel parallel at phi (0.01 deg, CCW, relative to the chassis), all at the chassis
 * speed. A wheel's heading is its servo angle minus its straight-ahead angle, so each servo turns
 * by phi from straight ahead. |phi| beyond KIN_CRAB_MAX_CDEG saturates there. */
void kin_crab(int32_t phi_cdeg, kin_cmd_t *out);

#endif
