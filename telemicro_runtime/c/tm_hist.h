/* Fixed-bin histograms of per-cycle times (as cyclictest's -h): 0.1 us bins up to a range,
 * an overflow count beyond it, and the exact maximum. */
#ifndef TM_HIST_H
#define TM_HIST_H

#include <stdint.h>

typedef struct {
    uint32_t *bins;
    int n_bins;
    double bin_us;
    unsigned long long overflow;
    unsigned long long count;
    double max_us;
    double min_us;
    double sum_us;
} tm_hist;

int tm_hist_init(tm_hist *h, double range_us, double bin_us);
void tm_hist_add(tm_hist *h, double us);
/* Upper edge of the bin holding the q-quantile (q in (0, 1]); the maximum beyond the range. */
double tm_hist_quantile(const tm_hist *h, double q);
void tm_hist_free(tm_hist *h);

#endif
