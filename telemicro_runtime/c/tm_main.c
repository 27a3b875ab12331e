/* telemicro_rt: the fixed-rate real-time loop around the generated controller.
 *
 * One cycle (docs/runtime.md):
 *   wait for the deadline (clock_nanosleep, CLOCK_MONOTONIC, TIMER_ABSTIME)
 *   -> rig read (one batch) -> validate -> controller step -> validate -> saturate
 *   -> rig write -> log ring.
 * Missed periods are skipped, never run in a burst, and counted.  Any fault latches the safe
 * state: outputs to 0 V, reason, cycle and time recorded, clean exit.  SIGINT/SIGTERM stop
 * the loop at a cycle boundary; every exit path zeroes the outputs and flushes the log.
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
#include <time.h>
#include <unistd.h>

#include "telemicro_controller.h"
#include "tm_hist.h"
#include "tm_json.h"
#include "tm_log.h"
#include "tm_rig.h"
#include "tm_rt.h"
#include "tm_runtime.h"
#include "tm_safety.h"
#include "tm_telemetry.h"
#include "tm_tuning.h"

const char *const tm_meas_names[TM_N_MEAS] = TM_MEAS_NAMES;
const char *const tm_out_names[TM_N_OUT] = TM_OUT_NAMES;

#define MAX_OPTS 32
#define NSEC 1000000000LL

static volatile sig_atomic_t g_stop_signal = 0;

static void on_signal(int sig)
{
    g_stop_signal = sig;
}

typedef struct {
    const char *rig;
    double duration;
    const char *log_path;
    const char *summary_path;
    int free_run;
    int rt;
    int priority;
    int cpu;
    long ring;
    int log_diag;
    int tel_port, tel_decimation; /* live telemetry (0: off), tm_telemetry.h */
    const char *tel_host;
    int tune_port;                /* online tuning (0: off), tm_tuning.h */
    const char *tune_key, *tune_bind;
    int n_rig_opts;
    char *rig_opts[MAX_OPTS];
    tm_limits limits;
} options;

static void usage(FILE *f)
{
    fprintf(f,
            "usage: telemicro_rt [options]\n"
            "  --rig NAME           rig backend (default sim); --list-rigs lists them\n"
            "  --duration S         run time [s] (default: the design's scenario, %.6g s)\n"
            "  --log FILE.csv       cycle log, an experiment telemicro-id reads (+ FILE.json)\n"
            "  --summary FILE.json  run summary (default: stdout)\n"
            "  --clock realtime|free  realtime (default): one cycle per sample time;\n"
            "                       free: no waiting, as fast as possible (offline simulation)\n"
            "  --no-rt              do not ask for SCHED_FIFO, mlockall, affinity, cpu_dma_latency\n"
            "  --priority N         SCHED_FIFO priority (default 80)\n"
            "  --cpu N              pin the loop to CPU N (default: the last CPU; -1: no pinning)\n"
            "  --ring N             log ring capacity in cycles (default 65536)\n"
            "  --no-log-diag        leave the controller's diagnostic signals out of the log\n"
            "  --telemetry-port N   stream telemetry to N (telemicro-runtime watch); --telemetry-host A\n"
            "                       (default 127.0.0.1), --telemetry-decimation N (default 100)\n"
            "  --tune-port N        accept signed gain updates on N (telemicro-runtime tune), with\n"
            "                       --tune-key-file F (required), --tune-bind A (default 127.0.0.1)\n"
            "  --rig-opt KEY=VALUE  backend option (sim: inject=nan|range|stale@CYCLE[:CHANNEL], stall@CYCLE:US)\n"
            "  --set KEY=VALUE      override a limit: {theta,q2,F1,F2}_{min,max},\n"
            "                       {master,slave}_voltage_{min,max}, stale_cycles\n"
            "design %s (sha256 %.12s), sample time %.6g s, forced %s\n",
            tm_duration_default, tm_design_name, tm_design_sha256, tm_sample_time, tm_forced ? "yes" : "no");
}

static int set_limit(tm_limits *l, const char *kv)
{
    char key[64];
    const char *eq = strchr(kv, '=');
    if (eq == NULL || (size_t)(eq - kv) >= sizeof key)
        return -1;
    memcpy(key, kv, (size_t)(eq - kv));
    key[eq - kv] = 0;
    char *end;
    double v = strtod(eq + 1, &end);
    if (*end != 0 || end == eq + 1)
        return -1;
    if (strcmp(key, "stale_cycles") == 0) {
        if (v < 1)
            return -1;
        l->stale_cycles = (int)v;
        return 0;
    }
    for (int i = 0; i < TM_N_MEAS; i++) {
        char k[64];
        snprintf(k, sizeof k, "%s_min", tm_meas_names[i]);
        if (strcmp(key, k) == 0) {
            l->meas_min[i] = v;
            return 0;
        }
        snprintf(k, sizeof k, "%s_max", tm_meas_names[i]);
        if (strcmp(key, k) == 0) {
            l->meas_max[i] = v;
            return 0;
        }
    }
    for (int i = 0; i < TM_N_OUT; i++) {
        char k[64];
        snprintf(k, sizeof k, "%s_min", tm_out_names[i]);
        if (strcmp(key, k) == 0) {
            l->volt_min[i] = v;
            return 0;
        }
        snprintf(k, sizeof k, "%s_max", tm_out_names[i]);
        if (strcmp(key, k) == 0) {
            l->volt_max[i] = v;
            return 0;
        }
    }
    return -1;
}

static int parse_args(int argc, char **argv, options *o)
{
    memset(o, 0, sizeof *o);
    o->rig = "sim";
    o->duration = tm_duration_default;
    o->rt = 1;
    o->priority = 80;
    long ncpu = sysconf(_SC_NPROCESSORS_ONLN);
    o->cpu = ncpu > 0 ? (int)ncpu - 1 : -1;
    o->ring = 65536;
    o->log_diag = 1;
    o->tel_decimation = 100;
    o->tel_host = "127.0.0.1";
    o->tune_bind = "127.0.0.1";
    o->limits = tm_limits_default;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
#define NEED_VALUE                                                    \
    if (v == NULL) {                                                  \
        fprintf(stderr, "telemicro_rt: %s needs a value\n", a);       \
        return -1;                                                    \
    }                                                                 \
    i++
        if (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0) {
            usage(stdout);
            exit(0);
        } else if (strcmp(a, "--list-rigs") == 0) {
            for (size_t k = 0; tm_rig_backends[k] != NULL; k++)
                printf("%s\t%s\n", tm_rig_backends[k]->name, tm_rig_backends[k]->description);
            exit(0);
        } else if (strcmp(a, "--rig") == 0) {
            NEED_VALUE;
            o->rig = v;
        } else if (strcmp(a, "--duration") == 0) {
            NEED_VALUE;
            char *end;
            o->duration = strtod(v, &end);
            if (*end != 0 || !(o->duration > 0)) {
                fprintf(stderr, "telemicro_rt: --duration %s: expected a positive number of seconds\n", v);
                return -1;
            }
        } else if (strcmp(a, "--log") == 0) {
            NEED_VALUE;
            o->log_path = v;
        } else if (strcmp(a, "--summary") == 0) {
            NEED_VALUE;
            o->summary_path = v;
        } else if (strcmp(a, "--clock") == 0) {
            NEED_VALUE;
            if (strcmp(v, "free") == 0)
                o->free_run = 1;
            else if (strcmp(v, "realtime") != 0) {
                fprintf(stderr, "telemicro_rt: --clock %s: use realtime or free\n", v);
                return -1;
            }
        } else if (strcmp(a, "--no-log-diag") == 0) {
            o->log_diag = 0;
        } else if (strcmp(a, "--telemetry-port") == 0) {
            NEED_VALUE;
            o->tel_port = atoi(v);
        } else if (strcmp(a, "--telemetry-host") == 0) {
            NEED_VALUE;
            o->tel_host = v;
        } else if (strcmp(a, "--telemetry-decimation") == 0) {
            NEED_VALUE;
            o->tel_decimation = atoi(v);
        } else if (strcmp(a, "--tune-port") == 0) {
            NEED_VALUE;
            o->tune_port = atoi(v);
        } else if (strcmp(a, "--tune-key-file") == 0) {
            NEED_VALUE;
            o->tune_key = v;
        } else if (strcmp(a, "--tune-bind") == 0) {
            NEED_VALUE;
            o->tune_bind = v;
        } else if (strcmp(a, "--no-rt") == 0) {
            o->rt = 0;
        } else if (strcmp(a, "--priority") == 0) {
            NEED_VALUE;
            o->priority = atoi(v);
            if (o->priority < 1 || o->priority > 99) {
                fprintf(stderr, "telemicro_rt: --priority %s: expected 1..99\n", v);
                return -1;
            }
        } else if (strcmp(a, "--cpu") == 0) {
            NEED_VALUE;
            o->cpu = atoi(v);
        } else if (strcmp(a, "--ring") == 0) {
            NEED_VALUE;
            o->ring = atol(v);
            if (o->ring < 16) {
                fprintf(stderr, "telemicro_rt: --ring %s: expected at least 16 records\n", v);
                return -1;
            }
        } else if (strcmp(a, "--rig-opt") == 0) {
            NEED_VALUE;
            if (o->n_rig_opts >= MAX_OPTS) {
                fprintf(stderr, "telemicro_rt: at most %d --rig-opt\n", MAX_OPTS);
                return -1;
            }
            o->rig_opts[o->n_rig_opts++] = argv[i];
        } else if (strcmp(a, "--set") == 0) {
            NEED_VALUE;
            if (set_limit(&o->limits, v) != 0) {
                fprintf(stderr, "telemicro_rt: --set %s: expected KEY=NUMBER with KEY one of "
                                "{theta,q2,F1,F2}_{min,max}, {master,slave}_voltage_{min,max}, stale_cycles\n", v);
                return -1;
            }
        } else {
            fprintf(stderr, "telemicro_rt: unknown option '%s' (see --help)\n", a);
            return -1;
        }
#undef NEED_VALUE
    }
    return 0;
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

/* Log record layout: the fixed columns COL_TIME .. COL_STATE of tm_contract.h, then these. */
#define N_CMD_EXTRA (TM_N_CMD_OUT - TM_N_CMD)
#define LOG_WIDTH (COL_STATE + N_CMD_EXTRA + TM_N_STATE + TM_N_DIAG)
#define COL_STATE0 (COL_STATE + N_CMD_EXTRA)

static const char *const fixed_columns[COL_STATE] = TM_LOG_COLUMNS;

typedef struct {
    int latched;
    char reason[256];
    long long cycle;
    double time;       /* controller time of the faulting cycle [s] */
    double wall_time;  /* since the loop started [s] */
} safe_state;

static void hist_json(FILE *f, const tm_hist *h, int with_p999)
{
    if (h->count == 0) {
        fputs("null", f);
        return;
    }
    fprintf(f, "{\"p50\": %.1f, \"p99\": %.1f, ", tm_hist_quantile(h, 0.5), tm_hist_quantile(h, 0.99));
    if (with_p999)
        fprintf(f, "\"p999\": %.1f, ", tm_hist_quantile(h, 0.999));
    fprintf(f, "\"max\": %.3f, \"min\": %.3f, \"mean\": %.3f, \"overflow\": %llu, \"bin_us\": %.1f}",
            h->max_us, h->min_us, h->sum_us / (double)h->count, h->overflow, h->bin_us);
}

typedef struct {
    const options *o;
    long long cycles, periods, missed;
    tm_hist lat, comp;
    tm_rt rt;
    safe_state safe;
    int stop_signal;
    const char *stop_reason;
    double wall_s;
    unsigned long long log_dropped, log_rows;
    int log_ok;
    const tm_safety *saf;
    const tm_rig *rig;
    tm_telemetry *tel;
    tm_tuning *tun;
} run_result;

static void summary_json(FILE *f, const run_result *r)
{
    const options *o = r->o;
    fputs("{\n", f);
    fprintf(f, "  \"tool\": \"telemicro_rt\",\n  \"design\": ");
    tm_json_str(f, tm_design_name);
    fprintf(f, ",\n  \"design_sha256\": \"%s\",\n  \"forced\": %s,\n", tm_design_sha256, tm_forced ? "true" : "false");
    fprintf(f, "  \"rig\": ");
    tm_json_str(f, o->rig);
    fprintf(f, ",\n  \"clock\": \"%s\",\n  \"sample_time\": %.17g,\n  \"duration\": %.17g,\n",
            o->free_run ? "free" : "realtime", tm_sample_time, o->duration);
    fprintf(f, "  \"cycles\": %lld,\n  \"periods\": %lld,\n  \"missed_deadlines\": %lld,\n", r->cycles, r->periods,
            r->missed);
    fputs("  \"latency_us\": ", f);
    hist_json(f, &r->lat, 1);
    fputs(",\n  \"compute_us\": ", f);
    hist_json(f, &r->comp, 0);
    fprintf(f, ",\n  \"log_dropped\": %llu,\n  \"log_rows\": %llu,\n  \"log\": ", r->log_dropped, r->log_rows);
    if (o->log_path)
        tm_json_str(f, o->log_path);
    else
        fputs("null", f);
    fprintf(f, ",\n  \"log_ok\": %s,\n  \"realtime\": ", r->log_ok ? "true" : "false");
    tm_rt_json(f, &r->rt);
    fputs(",\n  \"safe_state\": ", f);
    if (r->safe.latched) {
        fputs("{\"reason\": ", f);
        tm_json_str(f, r->safe.reason);
        fprintf(f, ", \"cycle\": %lld, \"time\": %.17g, \"wall_time\": %.6f}", r->safe.cycle, r->safe.time,
                r->safe.wall_time);
    } else {
        fputs("null", f);
    }
    fputs(",\n  \"stop_reason\": ", f);
    tm_json_str(f, r->stop_reason);
    fprintf(f, ",\n  \"saturated_cycles\": %llu,\n  \"saturated\": {\"master_voltage\": %llu, \"slave_voltage\": %llu},\n",
            r->saf->saturated_cycles, r->saf->saturated[0], r->saf->saturated[1]);
    fprintf(f, "  \"outputs_at_exit\": [%.17g, %.17g],\n", r->rig->last_out[0], r->rig->last_out[1]);
    const tm_limits *l = &r->saf->limits;
    fputs("  \"limits\": {", f);
    for (int i = 0; i < TM_N_MEAS; i++)
        fprintf(f, "\"%s_min\": %.17g, \"%s_max\": %.17g, ", tm_meas_names[i], l->meas_min[i], tm_meas_names[i],
                l->meas_max[i]);
    for (int i = 0; i < TM_N_OUT; i++)
        fprintf(f, "\"%s_min\": %.17g, \"%s_max\": %.17g, ", tm_out_names[i], l->volt_min[i], tm_out_names[i],
                l->volt_max[i]);
    fprintf(f, "\"stale_cycles\": %d},\n", l->stale_cycles);
    fputs("  \"telemetry\": ", f);
    tm_telemetry_json(f, r->tel);
    fputs(",\n  \"tuning\": ", f);
    tm_tuning_json(f, r->tun);
    fprintf(f, ",\n  \"wall_seconds\": %.6f\n}\n", r->wall_s);
}

/* The experiment sidecar NAME.json (kind, sample_time + the run's metadata). */
static int write_sidecar(const char *csv_path, const run_result *r)
{
    size_t n = strlen(csv_path);
    char *json = malloc(n + 16), *tmp = malloc(n + 16);
    if (json == NULL || tmp == NULL) {
        free(json);
        free(tmp);
        return -1;
    }
    strcpy(json, csv_path);
    if (n > 4 && strcmp(json + n - 4, ".csv") == 0)
        json[n - 4] = 0;
    strcat(json, ".json");
    strcpy(tmp, json);
    strcat(tmp, ".tmp");
    FILE *f = fopen(tmp, "w");
    int ok = f != NULL;
    if (ok) {
        fprintf(f, "{\n  \"kind\": \"" TM_LOG_KIND "\",\n  \"sample_time\": %.17g,\n", tm_sample_time);
        fputs("  \"source\": \"telemicro_rt\",\n  \"notes\": \"closed-loop run: voltage and position are the "
              "slave's; theta, F1, master_voltage the master's; T1, T2, state_*, diag_* the controller's\",\n",
              f);
        fputs("  \"units\": " TM_LOG_UNITS_JSON ",\n", f);
        fputs("  \"run\": ", f);
        summary_json(f, r);
        fputs("}\n", f);
        ok = fflush(f) == 0;
        ok = (fclose(f) == 0) && ok;
        ok = ok && rename(tmp, json) == 0;
    }
    free(json);
    free(tmp);
    return ok ? 0 : -1;
}

int main(int argc, char **argv)
{
    options o;
    if (parse_args(argc, argv, &o) != 0)
        return 2;
    if (o.log_path != NULL && o.summary_path != NULL) {
        size_t n = strlen(o.log_path);
        int same = n > 4 && strlen(o.summary_path) == n + 1 && strcmp(o.log_path + n - 4, ".csv") == 0 &&
                   strncmp(o.log_path, o.summary_path, n - 4) == 0 &&
                   strcmp(o.summary_path + n - 4, ".json") == 0;
        if (same) {
            fprintf(stderr, "telemicro_rt: --summary %s is the log's sidecar; give the summary another name\n",
                    o.summary_path);
            return 2;
        }
    }
    const tm_rig_ops *ops = tm_rig_find(o.rig);
    if (ops == NULL) {
        fprintf(stderr, "telemicro_rt: unknown rig '%s'; compiled-in rigs:", o.rig);
        for (size_t k = 0; tm_rig_backends[k] != NULL; k++)
            fprintf(stderr, " %s", tm_rig_backends[k]->name);
        fputc('\n', stderr);
        return 2;
    }

    /* ---- start-up: everything is allocated here, nothing in the loop ---- */
    static run_result r;
    static tm_safety saf;
    static tm_rig rig;
    static tm_log log;
    char err[512] = {0};
    r.o = &o;
    r.saf = &saf;
    r.rig = &rig;
    r.stop_reason = "duration";
    r.log_ok = 1;
    tm_rt_kernel_info(&r.rt);
    tm_safety_init(&saf, &o.limits);
    if (tm_hist_init(&r.lat, 10000.0, 0.1) != 0 || tm_hist_init(&r.comp, 10000.0, 0.1) != 0) {
        fprintf(stderr, "telemicro_rt: cannot allocate the histograms\n");
        return 1;
    }
    tm_controller ctl;
    if (tm_controller_init(&ctl) != 0) {
        fprintf(stderr, "telemicro_rt: cannot allocate the controller's work vectors\n");
        return 1;
    }
    static double state[TM_ALLOC(TM_N_STATE)], state_next[TM_ALLOC(TM_N_STATE)], diag[TM_ALLOC(TM_N_DIAG)];
    static double record[LOG_WIDTH];
    /* The running parameter vector: a copy, so that a gain update (issue 7's tuning hook) can
     * swap it between two controller steps without touching the design's constants. */
    static double par[TM_ALLOC(TM_N_PAR)];
    memcpy(state, tm_controller_state0, sizeof(double) * TM_N_STATE);
    memcpy(par, tm_controller_par, sizeof(double) * TM_N_PAR);

    rig.ops = ops;
    rig.sample_time = tm_sample_time;
    if (ops->open(&rig, o.n_rig_opts, o.rig_opts, err, sizeof err) != 0) {
        fprintf(stderr, "telemicro_rt: %s\n", err);
        ops->safe(&rig);
        ops->close(&rig);
        return 1;
    }
    ops->safe(&rig);

    int logging = o.log_path != NULL;
    const char *cols[LOG_WIDTH];
    static char names[TM_ALLOC(LOG_WIDTH - COL_STATE)][96];
    for (int j = 0; j < COL_STATE; j++)
        cols[j] = fixed_columns[j];
    for (int j = 0; j < LOG_WIDTH - COL_STATE; j++) {
        if (j < N_CMD_EXTRA)
            snprintf(names[j], sizeof names[j], "cmd_%s", tm_cmd_extra_names[j]);
        else if (j < N_CMD_EXTRA + TM_N_STATE)
            snprintf(names[j], sizeof names[j], "state_%s", tm_state_names[j - N_CMD_EXTRA]);
        else
            snprintf(names[j], sizeof names[j], "diag_%s", tm_diag_names[j - N_CMD_EXTRA - TM_N_STATE]);
        cols[COL_STATE + j] = names[j];
    }
    /* Telemetry and tuning (issue 7): opened here, before the log thread and the loop. */
    if ((o.tel_port > 0 && (r.tel = tm_telemetry_start(o.tel_host, o.tel_port, o.tel_decimation, cols, LOG_WIDTH,
                                                       tm_sample_time, err, sizeof err)) == NULL) ||
        (o.tune_port > 0 && (r.tun = tm_tuning_start(o.tune_bind, o.tune_port, o.tune_key, TM_N_PAR, par, err,
                                                     sizeof err)) == NULL)) {
        fprintf(stderr, "telemicro_rt: %s\n", err);
        tm_telemetry_close(r.tel);
        ops->safe(&rig);
        ops->close(&rig);
        return 1;
    }
    if (logging) {
        const size_t width = o.log_diag ? LOG_WIDTH : LOG_WIDTH - TM_N_DIAG; /* diag columns come last */
        if (tm_log_open(&log, o.log_path, (size_t)o.ring, width, cols, err, sizeof err) != 0 ||
            tm_log_start(&log) != 0) {
            fprintf(stderr, "telemicro_rt: %s\n", err[0] ? err : "cannot start the log thread");
            ops->safe(&rig);
            ops->close(&rig);
            return 1;
        }
    }

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);

    /* The logger thread exists already, so it keeps the default policy and CPU set. */
    if (o.rt && !o.free_run)
        tm_rt_setup(&r.rt, o.priority, o.cpu);

    /* ---- the loop ---- */
    const long long period = llround(tm_sample_time * 1e9);
    const long long n_periods = llround(o.duration / tm_sample_time);
    const long long t_start = now_ns() + 1000000; /* first deadline 1 ms from now */
    long long deadline = t_start;
    long long k = 0;     /* deadline (period) index */
    long long cycle = 0; /* executed cycles = controller steps */
    tm_sample smp;
    double volts[TM_N_OUT], applied[TM_N_OUT];
    while (k < n_periods) {
        if (!o.free_run) {
            struct timespec ts = to_ts(deadline);
            int e;
            while ((e = clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL)) == EINTR && !g_stop_signal)
                ;
        }
        if (g_stop_signal) /* a cycle boundary: nothing of this cycle has happened yet */
            break;
        const long long t_wake = now_ns();
        if (!o.free_run)
            tm_hist_add(&r.lat, (double)(t_wake - deadline) * 1e-3);
        if (r.tun != NULL)
            tm_tuning_poll(r.tun, par, cycle); /* a validated gain update takes effect here, between two steps */

        char why[256] = {0};
        int fault = 0;
        if (ops->read(&rig, &smp, why, sizeof why) != 0 || tm_safety_check_sample(&saf, &smp, why, sizeof why) != 0)
            fault = 1;
        double cmd[TM_N_CMD_OUT] = {0.0};
        if (!fault) {
            int st = tm_controller_step(&ctl, smp.meas, state, par, cmd, state_next, diag);
            if (st != 0) {
                snprintf(why, sizeof why, "controller_step returned %d", st);
                fault = 1;
            } else if (tm_safety_check_finite("controller cmd", cmd, TM_N_CMD_OUT, why, sizeof why) != 0 ||
                       tm_safety_check_finite("controller state", state_next, TM_N_STATE, why, sizeof why) != 0) {
                fault = 1;
            }
        }
        int sat = 0;
        if (!fault) {
            volts[0] = cmd[TM_V_MASTER];
            volts[1] = cmd[TM_V_SLAVE];
            sat = tm_safety_saturate(&saf, volts, applied);
            if (ops->write(&rig, applied, why, sizeof why) != 0)
                fault = 1;
        }
        if (fault) {
            ops->safe(&rig);
            applied[0] = applied[1] = 0.0;
            r.safe.latched = 1;
            snprintf(r.safe.reason, sizeof r.safe.reason, "%s", why);
            r.safe.cycle = cycle;
            r.safe.time = (double)cycle * tm_sample_time;
            r.safe.wall_time = (double)(t_wake - t_start) * 1e-9;
            r.stop_reason = "safe_state";
        }
        const long long t_done = now_ns();
        const double compute_us = (double)(t_done - t_wake) * 1e-3;
        tm_hist_add(&r.comp, compute_us);

        /* The faulting cycle is not logged: its values are invalid by definition (they are in
         * safe_state.reason), and the log stays an experiment telemicro-id loads. */
        if ((logging || r.tel != NULL) && !fault) {
            record[COL_TIME] = (double)cycle * tm_sample_time;
            record[COL_PERIOD] = (double)k;
            record[COL_THETA] = smp.meas[TM_THETA];
            record[COL_POSITION] = smp.meas[TM_Q2];
            record[COL_F1] = smp.meas[TM_F1];
            record[COL_FORCE] = smp.meas[TM_F2];
            record[COL_T1] = cmd[TM_T1];
            record[COL_T2] = cmd[TM_T2];
            record[COL_CMD_VM] = cmd[TM_V_MASTER];
            record[COL_CMD_VS] = cmd[TM_V_SLAVE];
            record[COL_VM] = applied[0];
            record[COL_VOLTAGE] = applied[1];
            record[COL_SATURATED] = (double)sat;
            record[COL_LATENCY] = o.free_run ? 0.0 : (double)(t_wake - deadline) * 1e-3;
            record[COL_COMPUTE] = compute_us;
            for (int j = 0; j < N_CMD_EXTRA; j++)
                record[COL_STATE + j] = cmd[TM_N_CMD + j];
            for (int j = 0; j < TM_N_STATE; j++)
                record[COL_STATE0 + j] = state_next[j];
            for (int j = 0; j < TM_N_DIAG; j++)
                record[COL_STATE0 + TM_N_STATE + j] = diag[j];
            if (logging)
                tm_log_push(&log, record, o.free_run);
        }
        if (r.tel != NULL) {
            if (fault)
                tm_telemetry_event(r.tel, cycle, r.safe.time, r.safe.reason);
            else
                tm_telemetry_cycle(r.tel, cycle, record[COL_TIME], 0, record);
        }
        if (fault)
            break;
        cycle++;
        memcpy(state, state_next, sizeof(double) * TM_N_STATE);

        k++;
        deadline += period;
        if (!o.free_run) {
            /* Skip, never burst: a deadline whose whole period has already passed is dropped. */
            const long long now = now_ns();
            if (now >= deadline + period) {
                long long skip = (now - deadline) / period;
                if (k + skip > n_periods) /* only deadlines inside the run count as missed */
                    skip = n_periods - k;
                deadline += skip * period;
                k += skip;
                r.missed += skip;
            }
        }
    }
    const long long t_end = now_ns();

    /* ---- every exit path: outputs to 0 V, log flushed ---- */
    ops->safe(&rig);
    if (g_stop_signal && !r.safe.latched) {
        r.stop_signal = g_stop_signal;
        r.stop_reason = g_stop_signal == SIGINT ? "SIGINT" : g_stop_signal == SIGTERM ? "SIGTERM" : "signal";
    }
    tm_rt_release(&r.rt);
    r.cycles = cycle;
    r.periods = k < n_periods ? k : n_periods;
    r.wall_s = (double)(t_end - t_start) * 1e-9;
    int rc = r.safe.latched ? 3 : 0;
    if (logging) {
        if (tm_log_finish(&log) != 0) {
            fprintf(stderr, "telemicro_rt: writing %s failed: %s\n", log.tmp_path, strerror(log.io_error));
            r.log_ok = 0;
            rc = rc ? rc : 1;
        }
        r.log_dropped = log.dropped;
        r.log_rows = log.written;
        if (r.log_ok && (write_sidecar(o.log_path, &r) != 0 || tm_log_commit(&log) != 0)) {
            fprintf(stderr, "telemicro_rt: cannot finish the log %s: %s\n", o.log_path, strerror(errno));
            r.log_ok = 0;
            rc = rc ? rc : 1;
        }
    }
    if (o.summary_path != NULL) {
        size_t n = strlen(o.summary_path);
        char *tmp = malloc(n + 8);
        if (tmp != NULL) {
            snprintf(tmp, n + 8, "%s.tmp", o.summary_path);
            FILE *f = fopen(tmp, "w");
            if (f != NULL) {
                summary_json(f, &r);
                if (fclose(f) == 0)
                    rename(tmp, o.summary_path);
            } else {
                fprintf(stderr, "telemicro_rt: cannot write %s: %s\n", o.summary_path, strerror(errno));
                rc = rc ? rc : 1;
            }
            free(tmp);
        }
    } else {
        summary_json(stdout, &r);
    }
    if (r.safe.latched)
        fprintf(stderr, "telemicro_rt: SAFE STATE at cycle %lld (t = %.4f s): %s; outputs at 0 V\n", r.safe.cycle,
                r.safe.time, r.safe.reason);
    ops->close(&rig);
    tm_telemetry_close(r.tel);
    tm_tuning_close(r.tun);
    if (logging)
        tm_log_free(&log);
    tm_controller_free(&ctl);
    tm_hist_free(&r.lat);
    tm_hist_free(&r.comp);
    return rc;
}
