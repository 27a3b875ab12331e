#include <math.h>
#include <stdio.h>

#include "tm_safety.h"

void tm_safety_init(tm_safety *s, const tm_limits *limits)
{
    s->limits = *limits;
    s->last_seq = 0;
    s->have_seq = 0;
    s->stale_run = 0;
    s->saturated_cycles = 0;
    for (int i = 0; i < TM_N_OUT; i++)
        s->saturated[i] = 0;
}

int tm_safety_check_sample(tm_safety *s, const tm_sample *smp, char *why, size_t len)
{
    for (int i = 0; i < TM_N_MEAS; i++) {
        double v = smp->meas[i];
        if (!isfinite(v)) {
            snprintf(why, len, "sensor %s is not finite (%g)", tm_meas_names[i], v);
            return -1;
        }
        if (v < s->limits.meas_min[i] || v > s->limits.meas_max[i]) {
            snprintf(why, len, "sensor %s = %.6g out of range [%.6g, %.6g]", tm_meas_names[i], v,
                     s->limits.meas_min[i], s->limits.meas_max[i]);
            return -1;
        }
    }
    if (s->have_seq && smp->seq == s->last_seq) {
        if (++s->stale_run >= s->limits.stale_cycles) {
            snprintf(why, len, "sensors not updated for %d cycles (sequence %llu)", s->stale_run,
                     (unsigned long long)smp->seq);
            return -1;
        }
    } else {
        s->stale_run = 0;
    }
    s->last_seq = smp->seq;
    s->have_seq = 1;
    return 0;
}

int tm_safety_check_finite(const char *what, const double *v, int n, char *why, size_t len)
{
    for (int i = 0; i < n; i++)
        if (!isfinite(v[i])) {
            snprintf(why, len, "%s[%d] is not finite (%g)", what, i, v[i]);
            return -1;
        }
    return 0;
}

int tm_safety_saturate(tm_safety *s, const double in[TM_N_OUT], double out[TM_N_OUT])
{
    int mask = 0;
    for (int i = 0; i < TM_N_OUT; i++) {
        double v = in[i];
        if (v > s->limits.volt_max[i]) {
            v = s->limits.volt_max[i];
            mask |= 1 << i;
        } else if (v < s->limits.volt_min[i]) {
            v = s->limits.volt_min[i];
            mask |= 1 << i;
        }
        if (mask & (1 << i))
            s->saturated[i]++;
        out[i] = v;
    }
    if (mask)
        s->saturated_cycles++;
    return mask;
}
