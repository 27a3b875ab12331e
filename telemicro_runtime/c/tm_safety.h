/* Safety chain, every cycle (docs/runtime.md): sensor validation (NaN/inf, range,
 * staleness), controller output validation, command saturation.  A fault returns a reason
 * the loop latches into the safe state (outputs 0 V, reason, cycle and time recorded). */
#ifndef TM_SAFETY_H
#define TM_SAFETY_H

#include <stddef.h>

#include "tm_runtime.h"

typedef struct {
    tm_limits limits;
    uint64_t last_seq;
    int have_seq;
    int stale_run;        /* consecutive cycles without a fresh batch */
    unsigned long long saturated_cycles;
    unsigned long long saturated[TM_N_OUT];
} tm_safety;

void tm_safety_init(tm_safety *s, const tm_limits *limits);
/* 0 when the batch may be used; -1 with the reason in why. */
int tm_safety_check_sample(tm_safety *s, const tm_sample *smp, char *why, size_t len);
/* 0 when every value is finite; -1 with the reason. */
int tm_safety_check_finite(const char *what, const double *v, int n, char *why, size_t len);
/* Clamps cmd voltages into [volt_min, volt_max]; returns a bit mask of the clamped outputs. */
int tm_safety_saturate(tm_safety *s, const double in[TM_N_OUT], double out[TM_N_OUT]);

#endif
