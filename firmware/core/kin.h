/* Curvature -> servo commands and wheel speed ratios, from the generated tables.
 * Hardware-free: integer only, no division, builds on the host (tests compare it bit for bit
 * with omnigen.tables' Python model). Formats: docs/fixedpoint.md, docs/tables.md. */
#ifndef CORE_KIN_H
#define CORE_KIN_H

#include <stdint.h>

enum { KIN_FL = 0, KIN_FR = 1, KIN_RL = 2, KIN_RR = 3, KIN_MODULES = 4 };
enum { KIN_LEFT = 0, KIN_RIGHT = 1 };

typedef struct {
    uint16_t servo_ocr[KIN_MODULES]; /* OCR values: trim, reversal and pulse clamp applied */
    uint16_t ratio_q14[2];           /* wheel speed / chassis speed, per side, Q2.14 */
} kin_cmd_t;

/* |kappa| beyond the table's range saturates at the table's end (radius_min). */
void kin_lookup(int32_t kappa_q32, kin_cmd_t *out);
/* Crab: every wheel parallel at phi (0.01 deg, CCW, relative to the chassis), all at the chassis
 * speed. A wheel's heading is its servo angle minus its straight-ahead angle, so each servo turns
 * by phi from straight ahead. |phi| beyond KIN_CRAB_MAX_CDEG saturates there. */
void kin_crab(int32_t phi_cdeg, kin_cmd_t *out);

#endif
