/* The `sim` rig: the plant (master + slave from telemicro_id.models, the human operator and
 * the wall of the design's scenario) exported from CasADi and stepped in process, one sample
 * period per write.  No hardware needed: the demo and the tests run on it.
 *
 * Options (--rig-opt KEY=VALUE):
 *   inject=KIND@CYCLE[:CHANNEL]   fault injection for testing the safety chain, KIND one of
 *                                 nan | range | stale; CHANNEL one of theta q2 F1 F2 (default q2).
 *                                 From read number CYCLE on, the channel reads NaN, reads 1e6
 *                                 times its value plus 1, or the batch stops updating.
 *   inject=stall@CYCLE:MICROSECONDS  read number CYCLE takes that long (a late rig: tests that
 *                                 the loop skips the missed periods instead of bursting).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "telemicro_controller.h"
#include "tm_rig.h"

#if TM_HAVE_PLANT /* generated with the plant (telemicro-runtime generate without --no-plant) */

enum { INJ_NONE = 0, INJ_NAN, INJ_RANGE, INJ_STALE, INJ_STALL };

typedef struct {
    tm_plant plant;
    double x[TM_ALLOC(TM_N_PLANT_X)];
    double x_next[TM_ALLOC(TM_N_PLANT_X)];
    double t;
    uint64_t steps;
    uint64_t reads;
    tm_sample last;
    int inject_kind;
    long long inject_cycle;
    int inject_channel;
    long stall_us;
} sim_rig;

static int parse_inject(sim_rig *s, const char *spec, char *err, size_t errlen)
{
    char kind[16] = {0}, chan[16] = "q2";
    long long cycle = -1;
    int n = sscanf(spec, "%15[a-z]@%lld:%15s", kind, &cycle, chan);
    if (n < 2 || cycle < 0) {
        snprintf(err, errlen, "sim rig: bad inject=%s: expected KIND@CYCLE[:CHANNEL], e.g. nan@100:F1", spec);
        return -1;
    }
    if (strcmp(kind, "nan") == 0)
        s->inject_kind = INJ_NAN;
    else if (strcmp(kind, "range") == 0)
        s->inject_kind = INJ_RANGE;
    else if (strcmp(kind, "stale") == 0)
        s->inject_kind = INJ_STALE;
    else if (strcmp(kind, "stall") == 0) {
        char *end;
        s->inject_kind = INJ_STALL;
        s->stall_us = strtol(chan, &end, 10);
        if (n < 3 || *end != 0 || s->stall_us <= 0 || s->stall_us > 10000000) {
            snprintf(err, errlen, "sim rig: bad inject=%s: expected stall@CYCLE:MICROSECONDS (1 .. 1e7)", spec);
            return -1;
        }
        s->inject_cycle = cycle;
        return 0;
    } else {
        snprintf(err, errlen, "sim rig: unknown fault '%s' in inject=%s: use nan, range, stale or stall", kind, spec);
        return -1;
    }
    s->inject_channel = -1;
    for (int i = 0; i < TM_N_MEAS; i++)
        if (strcmp(chan, tm_meas_names[i]) == 0)
            s->inject_channel = i;
    if (s->inject_channel < 0) {
        snprintf(err, errlen, "sim rig: unknown channel '%s' in inject=%s: use theta, q2, F1 or F2", chan, spec);
        return -1;
    }
    s->inject_cycle = cycle;
    return 0;
}

static int sim_open(tm_rig *rig, int n_opts, char *const *opts, char *err, size_t errlen)
{
    sim_rig *s = calloc(1, sizeof *s);
    if (s == NULL) {
        snprintf(err, errlen, "sim rig: out of memory");
        return -1;
    }
    rig->impl = s;
    for (int i = 0; i < n_opts; i++) {
        if (strncmp(opts[i], "inject=", 7) == 0) {
            if (parse_inject(s, opts[i] + 7, err, errlen) != 0)
                return -1;
        } else {
            snprintf(err, errlen, "sim rig: unknown option '%s': the sim rig takes inject=KIND@CYCLE[:CHANNEL]",
                     opts[i]);
            return -1;
        }
    }
    if (tm_plant_init(&s->plant) != 0) {
        snprintf(err, errlen, "sim rig: cannot allocate the plant's work vectors");
        return -1;
    }
    memcpy(s->x, tm_plant_x0, sizeof(double) * TM_N_PLANT_X);
    s->t = 0.0;
    return 0;
}

static int sim_read(tm_rig *rig, tm_sample *out, char *err, size_t errlen)
{
    sim_rig *s = rig->impl;
    long long k = (long long)s->reads++;
    if (s->inject_kind == INJ_STALL && k == s->inject_cycle) {
        struct timespec d = {s->stall_us / 1000000, (s->stall_us % 1000000) * 1000};
        while (nanosleep(&d, &d) != 0)
            ;
    }
    if (s->inject_kind == INJ_STALE && k >= s->inject_cycle) {
        *out = s->last; /* the batch stops updating: same values, same sequence number */
        return 0;
    }
    if (tm_plant_output(&s->plant, s->x, s->t, out->meas) != 0) {
        snprintf(err, errlen, "sim rig: plant_output failed at t = %.6f s", s->t);
        return -1;
    }
    out->seq = (uint64_t)k + 1;
    if ((s->inject_kind == INJ_NAN || s->inject_kind == INJ_RANGE) && k >= s->inject_cycle) {
        if (s->inject_kind == INJ_NAN)
            out->meas[s->inject_channel] = NAN;
        else if (s->inject_kind == INJ_RANGE)
            out->meas[s->inject_channel] = 1e6 * (fabs(out->meas[s->inject_channel]) + 1.0);
    }
    s->last = *out;
    return 0;
}

static int sim_write(tm_rig *rig, const double volts[TM_N_OUT], char *err, size_t errlen)
{
    sim_rig *s = rig->impl;
    if (tm_plant_step(&s->plant, s->x, volts, s->t, s->x_next) != 0) {
        snprintf(err, errlen, "sim rig: plant_step failed at t = %.6f s", s->t);
        return -1;
    }
    memcpy(s->x, s->x_next, sizeof(double) * TM_N_PLANT_X);
    s->steps++;
    s->t = (double)s->steps * rig->sample_time; /* k*Ts, as the Python simulation */
    memcpy(rig->last_out, volts, sizeof(double) * TM_N_OUT);
    return 0;
}

static void sim_safe(tm_rig *rig)
{
    /* A simulated amplifier at 0 V: nothing to drive, but record it like a real rig would. */
    for (int i = 0; i < TM_N_OUT; i++)
        rig->last_out[i] = 0.0;
}

static void sim_close(tm_rig *rig)
{
    sim_rig *s = rig->impl;
    if (s != NULL) {
        tm_plant_free(&s->plant);
        free(s);
    }
    rig->impl = NULL;
}

const tm_rig_ops tm_rig_sim_ops = {
    "sim",
    "plant exported from the CasADi model, stepped in process",
    sim_open,
    sim_read,
    sim_write,
    sim_safe,
    sim_close,
};
#endif
