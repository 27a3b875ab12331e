#include <stdlib.h>
#include <string.h>

#include "tm_hist.h"

int tm_hist_init(tm_hist *h, double range_us, double bin_us)
{
    memset(h, 0, sizeof *h);
    h->bin_us = bin_us;
    h->n_bins = (int)(range_us / bin_us);
    h->bins = calloc((size_t)h->n_bins, sizeof *h->bins);
    if (h->bins == NULL)
        return -1;
    memset(h->bins, 0, (size_t)h->n_bins * sizeof *h->bins); /* fault the pages in now */
    h->min_us = 1e300;
    return 0;
}

void tm_hist_add(tm_hist *h, double us)
{
    if (us < 0.0)
        us = 0.0;
    int i = (int)(us / h->bin_us);
    if (i < h->n_bins)
        h->bins[i]++;
    else
        h->overflow++;
    h->count++;
    h->sum_us += us;
    if (us > h->max_us)
        h->max_us = us;
    if (us < h->min_us)
        h->min_us = us;
}

double tm_hist_quantile(const tm_hist *h, double q)
{
    if (h->count == 0)
        return 0.0;
    unsigned long long need = (unsigned long long)(q * (double)h->count + 0.5);
    if (need < 1)
        need = 1;
    unsigned long long acc = 0;
    for (int i = 0; i < h->n_bins; i++) {
        acc += h->bins[i];
        if (acc >= need) {
            double edge = (i + 1) * h->bin_us;
            return edge < h->max_us ? edge : h->max_us;
        }
    }
    return h->max_us;
}

void tm_hist_free(tm_hist *h)
{
    free(h->bins);
    h->bins = NULL;
}
