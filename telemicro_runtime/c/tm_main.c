/* telemicro_rt: the fixed-rate real-time loop around the generated controller.
 *
 * main = options -> start-up -> loop -> finish -> cleanup:
 *   startup()  allocates and opens everything (rig, controller, log, telemetry, tuning), each
 *              recorded in the run so that cleanup() -- the one cleanup path -- releases
 *              exactly what was opened, whatever step failed;
 *   loop()     waits for each deadline (clock_nanosleep, CLOCK_MONOTONIC, TIMER_ABSTIME) and
 *              runs one cycle; missed periods are skipped, never run in a burst, and counted;
 *   cycle()    rig read (one batch) -> validate -> controller step -> validate -> saturate
 *              -> rig write -> log ring; any fault latches the safe state (outputs to 0 V,
 *              reason, cycle and time recorded);
 *   finish()   outputs to 0 V, log flushed and closed, its sidecar and the summary written.
 * SIGINT/SIGTERM/SIGHUP stop the loop at a cycle boundary; with --parent-pid the loop also stops
 * when the launcher is gone (PR_SET_PDEATHSIG), outputs at 0 V.
 *
 * Run `telemicro_rt --help` for the options.  Exit status: 0 run completed or stopped by a
 * signal, 3 safe state latched by a fault, 2 bad command line, 1 start-up failure.
 */
#include <errno.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <time.h>
#include <unistd.h>

#include "tm_run.h"
#include "tm_seal.h"

const char *const tm_meas_names[TM_N_MEAS] = TM_MEAS_NAMES;
const char *const tm_out_names[TM_N_OUT] = TM_OUT_NAMES;
const char *const tm_fixed_columns[COL_STATE] = TM_LOG_COLUMNS;

#define NSEC 1000000000LL
#define EXIT_SAFE_STATE 3

static volatile sig_atomic_t g_stop_signal = 0;

static void on_signal(int sig)
{
    g_stop_signal = sig;
}

static long long now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * NSEC + ts.tv_nsec;
}

static struct timespec to_ts(long long ns)
{
    struct timespec ts = {(time_t)(ns / NSEC), (long)(ns % NSEC)};
    return ts;
}

/* ---- start-up and the one cleanup path ---------------------------------------------------- */

/* The integrity check before anything is opened (tm_seal.h): the generated sources as make
 * found them, the compiled-in tables, the manifest's tables when the launcher passes them. */
static int seal(tm_run *x, char *err, size_t errlen)
{
    if (tm_sources_modified[0] != 0) {
        snprintf(err, errlen,
                 "generated file(s) changed since generate: %s(sha256 differs from SHA256SUMS / manifest.json): "
                 "generated files must not be edited; change the design, run telemicro-runtime generate, then build",
                 tm_sources_modified);
        return -1;
    }
    if (tm_seal_check(x->o.expect_tables, x->tables_sha256, err, errlen) != 0)
        return -1;
    if (tm_forced)
        fprintf(stderr, "telemicro_rt: WARNING: FORCED build: the design failed the deployment gate (%s) and was "
                        "generated with --force\n", tm_gate_failed);
    return 0;
}

/* The record's columns: fixed, cmd_*, state_*, par_* (tunable parameters, with tuning), diag_*. */
static void log_columns(tm_run *x)
{
    int j = 0;
    for (; j < COL_STATE; j++)
        x->cols[j] = tm_fixed_columns[j];
    char (*nm)[96] = x->names;
    for (int i = 0; i < N_CMD_EXTRA; i++, j++, nm++) {
        snprintf(*nm, sizeof *nm, "cmd_%s", tm_cmd_extra_names[i]);
        x->cols[j] = *nm;
    }
    for (int i = 0; i < TM_N_STATE; i++, j++, nm++) {
        snprintf(*nm, sizeof *nm, "state_%s", tm_state_names[i]);
        x->cols[j] = *nm;
    }
    x->n_tuned = 0;
    for (int i = 0; i < TM_N_PAR && x->o.tune_port > 0; i++) {
        if (!(tm_tune_box_min[i] < tm_tune_box_max[i]))
            continue;
        x->tuned[x->n_tuned++] = i;
        snprintf(*nm, sizeof *nm, "par_%s", tm_par_names[i]);
        x->cols[j++] = *nm++;
    }
    x->col_diag = j;
    for (int i = 0; i < TM_N_DIAG; i++, j++, nm++) {
        snprintf(*nm, sizeof *nm, "diag_%s", tm_diag_names[i]);
        x->cols[j] = *nm;
    }
    x->width = j;
}

/* Releases what startup() opened, in reverse order; safe to call after any partial start-up. */
static void cleanup(tm_run *x)
{
    tm_watchdog_stop(x->wd);
    x->wd = NULL;
    if (x->rig_open) {
        x->ops->safe(&x->rig);
        x->ops->close(&x->rig);
        x->rig_open = 0;
    }
    tm_telemetry_close(x->tel);
    x->tel = NULL;
    tm_tuning_close(x->tun);
    x->tun = NULL;
#if TM_HAVE_STORAGE
    if (x->storage_open) {
        tm_storage_free(&x->storage);
        x->storage_open = 0;
    }
#endif
    if (x->log_open) {
        tm_log_free(&x->log);
        x->log_open = 0;
    }
    if (x->ctl_open) {
        tm_controller_free(&x->ctl);
        x->ctl_open = 0;
    }
    if (x->hist_open) {
        tm_hist_free(&x->lat);
        tm_hist_free(&x->comp);
        x->hist_open = 0;
    }
}

/* The watchdog thread, when the loop did not complete a cycle in time (tm_watchdog.h): outputs
 * to 0 V now, under the lock that keeps the loop's rig write out, and the reason for the loop
 * to latch when it gets back. */
static int fired(tm_run *x)
{
    return atomic_load_explicit(&x->wd_fired, memory_order_acquire);
}

static void watchdog_fired(void *ctx, long long now, long long alive_until)
{
    tm_run *x = ctx;
    const int n = x->o.limits.missed_periods_max;
    pthread_mutex_lock(&x->io);
    x->ops->safe(&x->rig);
    const long long late = now_ns() - (alive_until - (long long)n * x->period);
    x->wd_time = now;
    snprintf(x->wd_reason, sizeof x->wd_reason,
             "timing: no cycle completed for %d periods (%.6g ms) after the deadline of cycle %lld (limit "
             "missed_periods_max = %d); the watchdog zeroed the outputs %.3f ms after that deadline",
             n, n * tm_sample_time * 1e3, (long long)atomic_load(&x->done_cycles), n, (double)late * 1e-6);
    atomic_store_explicit(&x->wd_fired, 1, memory_order_release);
    pthread_mutex_unlock(&x->io);
}

/* The tuning hook's check at the cycle it would apply an update (tm_tuning.h): the controller's
 * stored energy at its current state may not rise by more than tuning_energy_max. */
static int admit_update(void *ctx, const double *par, const double *next, double *energy, char *why, size_t len)
{
    tm_run *x = ctx;
    *energy = 0.0;
#if TM_HAVE_STORAGE
    double before[TM_ALLOC(TM_N_STORAGE)], after[TM_ALLOC(TM_N_STORAGE)];
    if (tm_storage_eval(&x->storage, x->state, par, before) != 0 || tm_storage_eval(&x->storage, x->state, next, after)) {
        snprintf(why, len, "its energy could not be evaluated");
        return -1;
    }
    double added = 0.0;
    for (int i = 0; i < TM_N_STORAGE; i++)
        added += after[i] - before[i];
    *energy = added;
    if (!(added <= x->o.limits.tune_energy_max)) {
        snprintf(why, len, "it would add %.6g J to the controller at its current state (flywheels %+.6g J, shape "
                 "spring %+.6g J, locked spring %+.6g J; limit tuning_energy_max = %g J)", added,
                 after[0] - before[0], TM_N_STORAGE > 1 ? after[1] - before[1] : 0.0,
                 TM_N_STORAGE > 2 ? after[2] - before[2] : 0.0, x->o.limits.tune_energy_max);
        return -1;
    }
#else
    (void)x;
    (void)par;
    (void)next;
    (void)why;
    (void)len;
#endif
    return 0;
}

static int hexbyte(const char *h)
{
    int v = 0;
    for (int i = 0; i < 2; i++) {
        char c = h[i];
        v = v * 16 + (c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 : -1000);
    }
    return v;
}

static int tuning_start(tm_run *x, char *err, size_t errlen)
{
    static uint8_t design[32];
    int have_design = strlen(tm_design_sha256) == 64;
    for (int i = 0; i < 32 && have_design; i++) {
        int b = hexbyte(tm_design_sha256 + 2 * i);
        have_design = b >= 0;
        design[i] = (uint8_t)b;
    }
#if TM_HAVE_STORAGE
    if (tm_storage_init(&x->storage) != 0) {
        snprintf(err, errlen, "cannot allocate the storage function's work vectors");
        return -1;
    }
    x->storage_open = 1;
#endif
    tm_tuning_config cfg = {x->o.tune_bind, x->o.tune_port, NULL, 0, TM_N_PAR, x->par, tm_tune_box_min,
                            tm_tune_box_max, 200, have_design ? design : NULL, tm_par_names, admit_update, x};
    x->tun = tm_tuning_start(&cfg, x->o.tune_allow_remote, x->o.tune_key, err, errlen);
    return x->tun != NULL ? 0 : -1;
}

/* Everything is allocated and opened here, nothing in the loop.  0, or -1 with the reason in
 * err (the caller runs cleanup()). */
static int startup(tm_run *x, char *err, size_t errlen)
{
    x->stop_reason = "running";
    x->log_ok = 1;
    pthread_mutex_init(&x->io, NULL);
    tm_rt_kernel_info(&x->rt);
    tm_safety_init(&x->saf, &x->o.limits);
    if (tm_limits_check_controller(&x->o.limits, tm_controller_par, tm_par_names, TM_N_PAR, err, errlen) != 0)
        return -1;
    if (tm_hist_init(&x->lat, 10000.0, 0.1) != 0 || tm_hist_init(&x->comp, 10000.0, 0.1) != 0) {
        snprintf(err, errlen, "cannot allocate the histograms");
        return -1;
    }
    x->hist_open = 1;
    if (tm_controller_init(&x->ctl) != 0) {
        snprintf(err, errlen, "cannot allocate the controller's work vectors");
        return -1;
    }
    x->ctl_open = 1;
    memcpy(x->state, tm_controller_state0, sizeof(double) * TM_N_STATE);
    /* The running parameter vector: a copy, so that a gain update can swap it between two
     * controller steps without touching the design's constants. */
    memcpy(x->par, tm_controller_par, sizeof(double) * TM_N_PAR);

    x->rig.ops = x->ops;
    x->rig.sample_time = tm_sample_time;
    x->rig_open = 1;
    if (x->ops->open(&x->rig, x->o.n_rig_opts, x->o.rig_opts, err, errlen) != 0)
        return -1;
    x->ops->safe(&x->rig);

    log_columns(x);
    if (x->o.tel_port > 0 && (x->tel = tm_telemetry_start(x->o.tel_host, x->o.tel_port, x->o.tel_decimation, x->cols,
                                                          x->width, tm_sample_time, err, errlen)) == NULL)
        return -1;
    if (x->o.tune_port > 0 && tuning_start(x, err, errlen) != 0)
        return -1;
    if (x->o.log_path != NULL) {
        const size_t width = (size_t)(x->o.log_diag ? x->width : x->col_diag); /* diag columns come last */
        if (!x->o.overwrite_log && (access(x->o.log_path, F_OK) == 0 || tm_sidecar_exists(x->o.log_path, err, errlen))) {
            if (access(x->o.log_path, F_OK) == 0)
                snprintf(err, errlen, "log: %s exists; a log is never replaced: give another --log, remove it, or pass "
                                      "--overwrite-log", x->o.log_path);
            return -1;
        }
        x->log_open = 1;
        if (tm_log_open(&x->log, x->o.log_path, x->o.overwrite_log, (size_t)x->o.ring, width, x->cols, err,
                        errlen) != 0)
            return -1;
        /* the sidecar first, so that the log is an experiment from its first row on */
        if (tm_sidecar_write(x->o.log_path, x, 0) != 0) {
            snprintf(err, errlen, "log: cannot write the sidecar of %s: %s", x->o.log_path, strerror(errno));
            return -1;
        }
        if (tm_log_start(&x->log) != 0) {
            snprintf(err, errlen, "cannot start the log thread");
            return -1;
        }
    }

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGHUP, &sa, NULL);
    signal(SIGXFSZ, SIG_IGN); /* a file size limit is a write error (EFBIG) the loop reports, not a kill */
    signal(SIGPIPE, SIG_IGN);
    if (x->o.parent_pid > 0) { /* the launcher's death stops the loop (SIGHUP), outputs at 0 V */
        prctl(PR_SET_PDEATHSIG, SIGHUP);
        if (getppid() != (pid_t)x->o.parent_pid) {
            snprintf(err, errlen, "the launcher (pid %ld) is gone already", x->o.parent_pid);
            return -1;
        }
    }

    x->period = llround(tm_sample_time * 1e9);
    x->n_periods = llround(x->o.duration / tm_sample_time);
    if (!x->o.free_run && (x->wd = tm_watchdog_start(watchdog_fired, x, err, errlen)) == NULL)
        return -1;

    /* The logger and watchdog threads exist already, so they keep the default policy and CPU
     * set; the watchdog is then raised above the loop. */
    if (x->o.rt && !x->o.free_run) {
        tm_rt_setup(&x->rt, x->o.priority, x->o.cpu);
        if (strcmp(x->rt.sched_policy, "SCHED_FIFO") == 0)
            tm_watchdog_priority(x->wd, x->rt.sched_priority);
    }
    return 0;
}

/* ---- one cycle ------------------------------------------------------------------------------ */

static void latch(tm_run *x, const char *why, long long cycle, long long t)
{
    x->ops->safe(&x->rig);
    x->safe.latched = 1;
    snprintf(x->safe.reason, sizeof x->safe.reason, "%s", why);
    x->safe.cycle = cycle;
    x->safe.time = (double)cycle * tm_sample_time;
    x->safe.wall_time = (double)(t - x->t_start) * 1e-9;
    x->stop_reason = "safe_state";
}

static void fill_record(tm_run *x, const tm_sample *smp, const double *cmd, const double *applied, int sat,
                        long long cycle, long long k, double latency_us, double compute_us)
{
    double *rec = x->record;
    rec[COL_TIME] = (double)cycle * tm_sample_time;
    rec[COL_PERIOD] = (double)k;
    rec[COL_THETA] = smp->meas[TM_THETA];
    rec[COL_POSITION] = smp->meas[TM_Q2];
    rec[COL_F1] = smp->meas[TM_F1];
    rec[COL_FORCE] = smp->meas[TM_F2];
    rec[COL_T1] = cmd[TM_T1];
    rec[COL_T2] = cmd[TM_T2];
    rec[COL_CMD_VM] = cmd[TM_V_MASTER];
    rec[COL_CMD_VS] = cmd[TM_V_SLAVE];
    rec[COL_VM] = applied[0];
    rec[COL_VOLTAGE] = applied[1];
    rec[COL_SATURATED] = (double)sat;
    rec[COL_LATENCY] = latency_us;
    rec[COL_COMPUTE] = compute_us;
    for (int j = 0; j < N_CMD_EXTRA; j++)
        rec[COL_STATE + j] = cmd[TM_N_CMD + j];
    for (int j = 0; j < TM_N_STATE; j++)
        rec[COL_STATE0 + j] = x->state_next[j];
    for (int j = 0; j < x->n_tuned; j++) /* the gains this cycle ran with */
        rec[COL_PAR0 + j] = x->par[x->tuned[j]];
    for (int j = 0; j < TM_N_DIAG; j++)
        rec[x->col_diag + j] = x->diag[j];
}

/* One cycle at deadline index k: 0, or 1 when a fault latched the safe state (the faulting
 * cycle is not logged: its values are invalid by definition and are in the reason, and the
 * log stays an experiment telemicro-id loads). */
static int cycle(tm_run *x, long long cyc, long long k, long long deadline, long long t_wake)
{
    const double latency_us = x->o.free_run ? 0.0 : (double)(t_wake - deadline) * 1e-3;
    if (!x->o.free_run)
        tm_hist_add(&x->lat, latency_us);
    if (x->tun != NULL)
        tm_tuning_poll(x->tun, x->par, cyc); /* a validated gain update takes effect here, between two steps */

    char why[256] = {0};
    int fault = 0;
    tm_sample smp;
    int log_errno = x->log_open ? tm_log_failed(&x->log) : 0;
    if (log_errno != 0) { /* rows are being lost: an unrecorded experiment is not run */
        snprintf(why, sizeof why, "log: %s writing %s (%s)", log_errno == ENOSPC ? "disk full" : "write failed",
                 x->o.log_path, strerror(log_errno));
        fault = 1;
    }
    double cmd[TM_N_CMD_OUT] = {0.0}, volts[TM_N_OUT], applied[TM_N_OUT] = {0.0, 0.0};
    if (!fault && (x->ops->read(&x->rig, &smp, why, sizeof why) != 0 ||
                   tm_safety_check_sample(&x->saf, &smp, why, sizeof why) != 0))
        fault = 1;
    if (cyc == x->o.stall_cycle && !fault) { /* --inject-stall: the loop itself stalls (tests the watchdog) */
        struct timespec d = {x->o.stall_us / 1000000, (x->o.stall_us % 1000000) * 1000};
        while (nanosleep(&d, &d) != 0)
            ;
    }
    if (!fault) {
        int st = tm_controller_step(&x->ctl, smp.meas, x->state, x->par, cmd, x->state_next, x->diag);
        if (st != 0) {
            snprintf(why, sizeof why, "controller_step returned %d", st);
            fault = 1;
        } else if (tm_safety_check_finite("controller cmd", cmd, TM_N_CMD_OUT, why, sizeof why) != 0 ||
                   tm_safety_check_finite("controller state", x->state_next, TM_N_STATE, why, sizeof why) != 0) {
            fault = 1;
        }
    }
    int sat = 0;
    if (!fault) {
        volts[0] = cmd[TM_V_MASTER];
        volts[1] = cmd[TM_V_SLAVE];
        sat = tm_safety_saturate(&x->saf, volts, applied);
        pthread_mutex_lock(&x->io);
        if (fired(x)) { /* the watchdog zeroed the outputs during this cycle: nothing more goes out */
            snprintf(why, sizeof why, "%s", x->wd_reason);
            fault = 1;
        } else if (x->ops->write(&x->rig, applied, why, sizeof why) != 0) {
            fault = 1;
        }
        pthread_mutex_unlock(&x->io);
    }
    if (fault)
        latch(x, why, cyc, fired(x) ? x->wd_time : t_wake);
    const long long t_done = now_ns();
    const double compute_us = (double)(t_done - t_wake) * 1e-3;
    tm_hist_add(&x->comp, compute_us);

    if (!fault && (x->log_open || x->tel != NULL)) {
        fill_record(x, &smp, cmd, applied, sat, cyc, k, latency_us, compute_us);
        if (x->log_open)
            tm_log_push(&x->log, x->record, x->o.free_run);
    }
    if (x->tel != NULL) {
        if (fault)
            tm_telemetry_event(x->tel, cyc, x->safe.time, x->safe.reason);
        else
            tm_telemetry_cycle(x->tel, cyc, x->record[COL_TIME], 0, x->record);
    }
    if (fault)
        return 1;
    memcpy(x->state, x->state_next, sizeof(double) * TM_N_STATE);
    return 0;
}

/* ---- the loop --------------------------------------------------------------------------------- */

static void loop(tm_run *x)
{
    const int n_max = x->o.limits.missed_periods_max;
    x->t_start = now_ns() + 1000000; /* first deadline 1 ms from now */
    long long deadline = x->t_start;
    long long k = 0;   /* deadline (period) index */
    long long cyc = 0; /* executed cycles = controller steps */
    tm_watchdog_feed(x->wd, deadline + n_max * x->period);
    while (k < x->n_periods) {
        if (!x->o.free_run) {
            struct timespec ts = to_ts(deadline);
            while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR && !g_stop_signal)
                ;
        }
        if (g_stop_signal) /* a cycle boundary: nothing of this cycle has happened yet */
            break;
        if (cycle(x, cyc, k, deadline, now_ns()) != 0)
            break;
        cyc++;
        atomic_store_explicit(&x->done_cycles, cyc, memory_order_release);
        k++;
        deadline += x->period;
        if (x->o.free_run)
            continue;
        /* Skip, never burst: a deadline whose whole period has already passed is dropped. */
        const long long now = now_ns();
        long long skip = 0;
        if (now >= deadline + x->period) {
            skip = (now - deadline) / x->period;
            if (k + skip > x->n_periods) /* only deadlines inside the run count as missed */
                skip = x->n_periods - k;
            deadline += skip * x->period;
            k += skip;
            x->missed += skip;
        }
        tm_watchdog_feed(x->wd, deadline + n_max * x->period);
        if (fired(x)) { /* it fired after this cycle's write: latch before the next one */
            latch(x, x->wd_reason, cyc, x->wd_time);
            break;
        }
        if (skip >= n_max && k < x->n_periods) { /* the watchdog did not run (one CPU, a stopped process) */
            char why[256];
            snprintf(why, sizeof why, "timing: %lld consecutive periods missed after cycle %lld (limit "
                     "missed_periods_max = %d)", skip, cyc - 1, n_max);
            latch(x, why, cyc, now);
            break;
        }
    }
    if (fired(x) && !x->safe.latched) /* it fired in the last cycle */
        latch(x, x->wd_reason, cyc, x->wd_time);
    tm_watchdog_stop(x->wd); /* disarmed before anything of finish() can take time */
    x->wd = NULL;
    x->cycles = cyc;
    x->periods = k < x->n_periods ? k : x->n_periods;
    x->wall_s = (double)(now_ns() - x->t_start) * 1e-9;
}

/* ---- finish ----------------------------------------------------------------------------------- */

/* Outputs to 0 V, log flushed and closed, sidecar and summary written; returns the exit status. */
static int finish(tm_run *x)
{
    x->ops->safe(&x->rig);
    if (g_stop_signal && !x->safe.latched) {
        x->stop_signal = g_stop_signal;
        x->stop_reason = g_stop_signal == SIGINT ? "SIGINT" : g_stop_signal == SIGTERM ? "SIGTERM" : "SIGHUP";
        /* PR_SET_PDEATHSIG sends SIGHUP when the launcher's thread that started us exits (the
         * process may still be dying then): with --parent-pid, SIGHUP means the launcher is gone */
        if (x->o.parent_pid > 0 && g_stop_signal == SIGHUP)
            x->stop_reason = "launcher died";
    } else if (!x->safe.latched) {
        x->stop_reason = "duration";
    }
    tm_rt_release(&x->rt);
    int rc = x->safe.latched ? EXIT_SAFE_STATE : 0;
    if (x->log_open) {
        if (tm_log_finish(&x->log) != 0) {
            int e = tm_log_failed(&x->log);
            fprintf(stderr, "telemicro_rt: writing %s failed: %s; %llu complete rows are on disk\n", x->o.log_path,
                    e == ENOSPC ? "disk full" : strerror(e), (unsigned long long)atomic_load(&x->log.written));
            x->log_ok = 0;
            rc = rc ? rc : 1;
        }
        x->log_dropped = x->log.dropped;
        x->log_rows = atomic_load(&x->log.written);
        if (tm_sidecar_write(x->o.log_path, x, 1) != 0) {
            fprintf(stderr, "telemicro_rt: cannot finish the sidecar of %s: %s (the one written at start is kept)\n",
                    x->o.log_path, strerror(errno));
            x->log_ok = 0;
            rc = rc ? rc : 1;
        }
    }
    if (x->o.summary_path != NULL) {
        size_t n = strlen(x->o.summary_path);
        char *tmp = malloc(n + 8);
        if (tmp != NULL) {
            snprintf(tmp, n + 8, "%s.tmp", x->o.summary_path);
            FILE *f = fopen(tmp, "w");
            if (f != NULL) {
                tm_summary_json(f, x, 1);
                if (fclose(f) == 0)
                    rename(tmp, x->o.summary_path);
            } else {
                fprintf(stderr, "telemicro_rt: cannot write %s: %s\n", x->o.summary_path, strerror(errno));
                rc = rc ? rc : 1;
            }
            free(tmp);
        }
    } else {
        tm_summary_json(stdout, x, 1);
    }
    if (x->safe.latched)
        fprintf(stderr, "telemicro_rt: SAFE STATE at cycle %lld (t = %.4f s): %s; outputs at 0 V\n", x->safe.cycle,
                x->safe.time, x->safe.reason);
    return rc;
}

int main(int argc, char **argv)
{
    static tm_run x;
    int p = tm_options_parse(argc, argv, &x.o);
    if (p != 0)
        return p > 0 ? 0 : 2;
    x.ops = tm_rig_find(x.o.rig);
    if (x.ops == NULL) {
        fprintf(stderr, "telemicro_rt: unknown rig '%s'; compiled-in rigs:", x.o.rig);
        for (size_t k = 0; tm_rig_backends[k] != NULL; k++)
            fprintf(stderr, " %s", tm_rig_backends[k]->name);
        fputc('\n', stderr);
        return 2;
    }
    char err[768] = {0};
    const long long t_seal = now_ns();
    int sealed = seal(&x, err, sizeof err);
    x.seal_us = (double)(now_ns() - t_seal) * 1e-3;
    if (sealed != 0) { /* the binary bound to its gate: refuse, exit 2 */
        fprintf(stderr, "telemicro_rt: integrity: %s\n", err);
        return 2;
    }
    if (startup(&x, err, sizeof err) != 0) {
        fprintf(stderr, "telemicro_rt: %s\n", err);
        cleanup(&x);
        return 1;
    }
    loop(&x);
    int rc = finish(&x);
    cleanup(&x);
    return rc;
}
