/* telemicro runtime: shared types of the real-time loop (C11 + POSIX).
 *
 * Data flow of one cycle (docs/runtime.md):
 *   rig read (one batch) -> validate (NaN, range, staleness) -> controller step
 *   -> saturate -> rig write -> log ring.
 * The generated tm_design.h supplies the sizes and the design's numbers.
 */
#ifndef TM_RUNTIME_H
#define TM_RUNTIME_H

#include <stddef.h>
#include <stdint.h>

#include "tm_contract.h" /* channels TM_THETA.., TM_T1.., TM_N_OUT and their names (generated) */
#include "tm_design.h"

#define TM_ALLOC(n) ((n) > 0 ? (n) : 1)

extern const char *const tm_meas_names[TM_N_MEAS];
extern const char *const tm_out_names[TM_N_OUT];
/* Names of the controller's parameters (tm_design.c), in the order of its `par` input. */
extern const char *const tm_par_names[];

/* Limits enforced by the safety chain every cycle (design [runtime] section). */
typedef struct {
    double meas_min[TM_N_MEAS];
    double meas_max[TM_N_MEAS];
    double volt_min[TM_N_OUT];
    double volt_max[TM_N_OUT];
    int stale_cycles; /* a sensor batch not updated for this many cycles is a fault */
    int missed_periods_max; /* this many periods in a row without a completed cycle is a fault */
    double tune_energy_max; /* [J] an online update may add at most this to the controller's energy */
} tm_limits;

extern const tm_limits tm_limits_default;

/* One batch of sensor samples as the rig delivered it. */
typedef struct {
    double meas[TM_N_MEAS];
    uint64_t seq; /* advances on every fresh batch; equal to the last one = not updated */
} tm_sample;

#endif
