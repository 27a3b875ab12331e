/* tm_bench: the controller step alone, timed in batches (benchmarks/bench_runtime.py).
 * usage: tm_bench [CALLS [BATCH]]  -> one JSON line: median/min ns per call over the batches.
 * Also the program run under `valgrind --tool=callgrind` for the instruction count. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "telemicro_controller.h"
#include "tm_runtime.h"

static int cmp(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv)
{
    long calls = argc > 1 ? atol(argv[1]) : 1000000;
    long batch = argc > 2 ? atol(argv[2]) : 100;
    if (calls < 1 || batch < 1 || batch > calls) {
        fprintf(stderr, "usage: tm_bench [CALLS >= 1 [BATCH <= CALLS]]\n");
        return 2;
    }
    long n_batches = calls / batch;
    tm_controller c;
    if (tm_controller_init(&c) != 0)
        return 1;
    static double state[TM_ALLOC(TM_N_STATE)], next[TM_ALLOC(TM_N_STATE)], diag[TM_ALLOC(TM_N_DIAG)];
    double cmd[TM_N_CMD_OUT];
    double meas[TM_N_MEAS] = {0.35, 2e-6, 0.5, -0.05};
    memcpy(state, tm_controller_state0, sizeof(double) * TM_N_STATE);
    double *ns = malloc(sizeof(double) * (size_t)n_batches);
    if (ns == NULL)
        return 1;
    volatile double sink = 0.0;
    for (long b = 0; b < n_batches; b++) {
        struct timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (long i = 0; i < batch; i++) {
            meas[0] += 1e-9; /* the inputs change, so no call can be hoisted */
            tm_controller_step(&c, meas, state, tm_controller_par, cmd, next, diag);
            sink += cmd[0];
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        ns[b] = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / (double)batch;
    }
    qsort(ns, (size_t)n_batches, sizeof *ns, cmp);
    printf("{\"calls\": %ld, \"batch\": %ld, \"median_ns\": %.2f, \"min_ns\": %.2f, \"p99_ns\": %.2f}\n",
           n_batches * batch, batch, ns[n_batches / 2], ns[0], ns[(long)(0.99 * (double)(n_batches - 1))]);
    free(ns);
    tm_controller_free(&c);
    return sink == 12345.678 ? 1 : 0;
}
