/* The benchmark's callees besides kin_lookup (core/kin.h). Each lives in its own translation
 * unit, so the caller's probe writes cannot be moved into or out of the call (docs/benchmark.md). */
#ifndef BENCH_H
#define BENCH_H

#include <stdint.h>

#include "kin.h"

/* The on-MCU float baseline (generated float_kin.c, omnigen/dev/baseline.py): same contract as
 * kin_lookup, computed with avr-libc float math from the float model's expressions. */
void float_kin_lookup(int32_t kappa_q32, kin_cmd_t *out);

/* Does nothing: a window around it measures the cost of a call and its return alone. */
void bench_nop(int32_t kappa_q32, kin_cmd_t *out);

#endif
