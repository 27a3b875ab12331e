/* The command line of telemicro_rt (tm_options.h). */
#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "tm_options.h"
#include "tm_rig.h"

/* Limits of the counts a run may set (cycles at the design's rate). */
#define TM_COUNT_MAX 10000

int tm_parse_double(const char *s, double lo, double hi, double *out)
{
    char *end;
    if (s == NULL || *s == 0)
        return -1;
    errno = 0;
    double v = strtod(s, &end);
    if (*end != 0 || errno == ERANGE || !isfinite(v) || v < lo || v > hi)
        return -1;
    *out = v;
    return 0;
}

int tm_parse_long(const char *s, long lo, long hi, long *out)
{
    char *end;
    if (s == NULL || *s == 0)
        return -1;
    errno = 0;
    long v = strtol(s, &end, 10);
    if (*end != 0 || errno == ERANGE || v < lo || v > hi)
        return -1;
    *out = v;
    return 0;
}

void tm_options_usage(FILE *f)
{
    fprintf(f,
            "usage: telemicro_rt [options]\n"
            "  --rig NAME           rig backend (default sim); --list-rigs lists them\n"
            "  --duration S         run time [s] (default: the design's scenario, %.6g s; at most %.0e)\n"
            "  --log FILE.csv       cycle log, an experiment telemicro-id reads (+ FILE.json, written at start);\n"
            "                       an existing log is refused unless --overwrite-log\n"
            "  --summary FILE.json  run summary (default: stdout)\n"
            "  --clock realtime|free  realtime (default): one cycle per sample time;\n"
            "                       free: no waiting, as fast as possible (offline simulation)\n"
            "  --no-rt              do not ask for SCHED_FIFO, mlockall, affinity, cpu_dma_latency\n"
            "  --priority N         SCHED_FIFO priority 1..99 (default 80)\n"
            "  --cpu N              pin the loop to CPU N (default: the last CPU; -1: no pinning)\n"
            "  --ring N             log ring capacity in cycles, 16..2^24 (default 65536)\n"
            "  --no-log-diag        leave the controller's diagnostic signals out of the log\n"
            "  --telemetry-port N   stream telemetry to port N (1..65535; telemicro-runtime watch);\n"
            "                       --telemetry-host A (default 127.0.0.1), --telemetry-decimation N (default 100)\n"
            "  --tune-port N        accept signed gain updates on port N (1..65535; telemicro-runtime tune),\n"
            "                       with --tune-key-file F (required, not readable by others),\n"
            "                       --tune-bind A (default 127.0.0.1; another address needs --tune-allow-remote)\n"
            "  --rig-opt KEY=VALUE  backend option (sim: inject=nan|range|stale@CYCLE[:CHANNEL], stall@CYCLE:US)\n"
            "  --set KEY=VALUE      narrow a limit: {theta,q2,F1,F2}_{min,max}, {master,slave}_voltage_{min,max}\n"
            "                       (inside the design's [runtime] range), stale_cycles, missed_periods_max (1..%d),\n"
            "                       tuning_energy_max [J] (at most the design's)\n"
            "  --inject-stall C:US  stall cycle C for US microseconds in the loop itself (tests the timing watchdog)\n"
            "  --expect-tables HEX  refuse to run unless the compiled-in tables hash to HEX (manifest.json)\n"
            "  --parent-pid PID     stop with zero outputs when process PID (the launcher) is gone\n"
            "design %s (sha256 %.12s), sample time %.6g s, forced %s\n",
            tm_duration_default, TM_DURATION_MAX, TM_COUNT_MAX, tm_design_name, tm_design_sha256, tm_sample_time,
            tm_forced ? "YES" : "no");
}

/* The address of the limit KEY (a [runtime] key) in l, and whether it is a count. */
static double *limit_slot(tm_limits *l, const char *key)
{
    char k[64];
    for (int i = 0; i < TM_N_MEAS; i++) {
        snprintf(k, sizeof k, "%s_min", tm_meas_names[i]);
        if (strcmp(key, k) == 0)
            return &l->meas_min[i];
        snprintf(k, sizeof k, "%s_max", tm_meas_names[i]);
        if (strcmp(key, k) == 0)
            return &l->meas_max[i];
    }
    for (int i = 0; i < TM_N_OUT; i++) {
        snprintf(k, sizeof k, "%s_min", tm_out_names[i]);
        if (strcmp(key, k) == 0)
            return &l->volt_min[i];
        snprintf(k, sizeof k, "%s_max", tm_out_names[i]);
        if (strcmp(key, k) == 0)
            return &l->volt_max[i];
    }
    return NULL;
}

static int *count_slot(tm_limits *l, const char *key);

static double *energy_slot(tm_limits *l, const char *key)
{
    return strcmp(key, "tuning_energy_max") == 0 ? &l->tune_energy_max : NULL;
}

static int *count_slot(tm_limits *l, const char *key)
{
    if (strcmp(key, "stale_cycles") == 0)
        return &l->stale_cycles;
    if (strcmp(key, "missed_periods_max") == 0)
        return &l->missed_periods_max;
    return NULL;
}

static const char set_keys[] = "{theta,q2,F1,F2}_{min,max}, {master,slave}_voltage_{min,max}, stale_cycles, "
                               "missed_periods_max, tuning_energy_max";

int tm_limits_set(tm_limits *l, const char *kv, tm_override *record, char *why, size_t len)
{
    char key[48];
    const char *eq = strchr(kv, '=');
    if (eq == NULL || eq == kv || (size_t)(eq - kv) >= sizeof key) {
        snprintf(why, len, "--set %s: expected KEY=NUMBER with KEY one of %s", kv, set_keys);
        return -1;
    }
    memcpy(key, kv, (size_t)(eq - kv));
    key[eq - kv] = 0;
    const char *val = eq + 1;
    double *slot = limit_slot(l, key);
    if (slot == NULL)
        slot = energy_slot(l, key);
    int *count = count_slot(l, key);
    if (slot == NULL && count == NULL) {
        snprintf(why, len, "--set %s: expected KEY=NUMBER with KEY one of %s", kv, set_keys);
        return -1;
    }
    snprintf(record->key, sizeof record->key, "%s", key);
    if (count != NULL) {
        long n;
        if (tm_parse_long(val, 1, TM_COUNT_MAX, &n) != 0) {
            snprintf(why, len, "--set %s: %s must be an integer in [1, %d] (cycles)", kv, key, TM_COUNT_MAX);
            return -1;
        }
        record->design = *count;
        record->value = (double)n;
        *count = (int)n;
        return 0;
    }
    double v;
    if (tm_parse_double(val, -INFINITY, INFINITY, &v) != 0) {
        snprintf(why, len, "--set %s: %s must be a finite number", kv, key);
        return -1;
    }
    record->design = *slot;
    record->value = v;
    *slot = v;
    return 0;
}

static int check_range(const char *name, const char *unit, double lo, double hi, double dlo, double dhi, char *why,
                       size_t len)
{
    if (!isfinite(lo) || !isfinite(hi)) {
        snprintf(why, len, "limit %s_min = %g / %s_max = %g: both must be finite", name, lo, name, hi);
        return -1;
    }
    if (!(lo < hi)) {
        snprintf(why, len, "limit %s_min = %.9g %s must be below %s_max = %.9g %s", name, lo, unit, name, hi, unit);
        return -1;
    }
    if (lo < dlo || hi > dhi) {
        snprintf(why, len,
                 "limit %s range [%.9g, %.9g] %s is wider than the design's [%.9g, %.9g]: --set may only "
                 "narrow it (change [runtime] in the design and regenerate to widen it)",
                 name, lo, hi, unit, dlo, dhi);
        return -1;
    }
    return 0;
}

int tm_limits_check(const tm_limits *l, const tm_limits *design, char *why, size_t len)
{
    static const char *const units[TM_N_MEAS] = {"rad", "m", "N", "N"};
    for (int i = 0; i < TM_N_MEAS; i++)
        if (check_range(tm_meas_names[i], units[i], l->meas_min[i], l->meas_max[i], design->meas_min[i],
                        design->meas_max[i], why, len) != 0)
            return -1;
    for (int i = 0; i < TM_N_OUT; i++)
        if (check_range(tm_out_names[i], "V", l->volt_min[i], l->volt_max[i], design->volt_min[i], design->volt_max[i],
                        why, len) != 0)
            return -1;
    if (l->stale_cycles < 1 || l->stale_cycles > TM_COUNT_MAX) {
        snprintf(why, len, "limit stale_cycles = %d: expected an integer in [1, %d]", l->stale_cycles, TM_COUNT_MAX);
        return -1;
    }
    if (!(l->tune_energy_max >= 0.0 && l->tune_energy_max <= design->tune_energy_max)) {
        snprintf(why, len, "limit tuning_energy_max = %g J: expected a number in [0, %g] (the design's; --set may only "
                 "lower it)", l->tune_energy_max, design->tune_energy_max);
        return -1;
    }
    if (l->missed_periods_max < 1 || l->missed_periods_max > TM_COUNT_MAX) {
        snprintf(why, len, "limit missed_periods_max = %d: expected an integer in [1, %d]", l->missed_periods_max,
                 TM_COUNT_MAX);
        return -1;
    }
    return 0;
}

static int find_par(const char *const *names, int n, const char *name)
{
    for (int i = 0; i < n; i++)
        if (names[i] != NULL && strcmp(names[i], name) == 0)
            return i;
    return -1;
}

int tm_limits_check_controller(const tm_limits *l, const double *par, const char *const *names, int n_par,
                               char *why, size_t len)
{
    const int vm = find_par(names, n_par, "v_master_max"), smin = find_par(names, n_par, "v_slave_min"),
              smax = find_par(names, n_par, "v_slave_max");
    struct {
        int out, lo, hi;
        double sign_lo;
    } pairs[2] = {{0, vm, vm, -1.0}, {1, smin, smax, 1.0}};
    for (int k = 0; k < 2; k++) {
        if (pairs[k].lo < 0 || pairs[k].hi < 0)
            continue;
        const int i = pairs[k].out;
        const double lo = pairs[k].sign_lo * par[pairs[k].lo], hi = par[pairs[k].hi];
        if (l->volt_min[i] > lo || l->volt_max[i] < hi) {
            snprintf(why, len,
                     "limit %s range [%.9g, %.9g] V does not contain the controller's saturation [%.9g, %.9g] V "
                     "([options]): the loop would clamp what the controller believes it applied",
                     tm_out_names[i], l->volt_min[i], l->volt_max[i], lo, hi);
            return -1;
        }
    }
    return 0;
}

static int bad(const char *opt, const char *val, const char *expected)
{
    fprintf(stderr, "telemicro_rt: %s %s: expected %s\n", opt, val, expected);
    return -1;
}

enum {
    OPT_RIG = 1000, OPT_LIST_RIGS, OPT_DURATION, OPT_LOG, OPT_SUMMARY, OPT_CLOCK, OPT_NO_RT, OPT_PRIORITY, OPT_CPU,
    OPT_RING, OPT_NO_LOG_DIAG, OPT_TEL_PORT, OPT_TEL_HOST, OPT_TEL_DEC, OPT_TUNE_PORT, OPT_TUNE_KEY, OPT_TUNE_BIND,
    OPT_TUNE_REMOTE, OPT_RIG_OPT, OPT_SET, OPT_EXPECT, OPT_PARENT, OPT_STALL, OPT_OVERWRITE_LOG,
};

static const struct option long_options[] = {
    {"help", no_argument, NULL, 'h'},
    {"rig", required_argument, NULL, OPT_RIG},
    {"list-rigs", no_argument, NULL, OPT_LIST_RIGS},
    {"duration", required_argument, NULL, OPT_DURATION},
    {"log", required_argument, NULL, OPT_LOG},
    {"overwrite-log", no_argument, NULL, OPT_OVERWRITE_LOG},
    {"summary", required_argument, NULL, OPT_SUMMARY},
    {"clock", required_argument, NULL, OPT_CLOCK},
    {"no-rt", no_argument, NULL, OPT_NO_RT},
    {"priority", required_argument, NULL, OPT_PRIORITY},
    {"cpu", required_argument, NULL, OPT_CPU},
    {"ring", required_argument, NULL, OPT_RING},
    {"no-log-diag", no_argument, NULL, OPT_NO_LOG_DIAG},
    {"telemetry-port", required_argument, NULL, OPT_TEL_PORT},
    {"telemetry-host", required_argument, NULL, OPT_TEL_HOST},
    {"telemetry-decimation", required_argument, NULL, OPT_TEL_DEC},
    {"tune-port", required_argument, NULL, OPT_TUNE_PORT},
    {"tune-key-file", required_argument, NULL, OPT_TUNE_KEY},
    {"tune-bind", required_argument, NULL, OPT_TUNE_BIND},
    {"tune-allow-remote", no_argument, NULL, OPT_TUNE_REMOTE},
    {"rig-opt", required_argument, NULL, OPT_RIG_OPT},
    {"set", required_argument, NULL, OPT_SET},
    {"expect-tables", required_argument, NULL, OPT_EXPECT},
    {"parent-pid", required_argument, NULL, OPT_PARENT},
    {"inject-stall", required_argument, NULL, OPT_STALL},
    {NULL, 0, NULL, 0},
};

static void defaults(tm_options *o)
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
    o->stall_cycle = -1;
    o->limits = tm_limits_default;
}

static int port(const char *opt, const char *v, int *out)
{
    long x;
    if (tm_parse_long(v, 1, 65535, &x) != 0)
        return bad(opt, v, "a port number in 1..65535");
    *out = (int)x;
    return 0;
}

static int one(int c, const char *v, tm_options *o, char *const *argv)
{
    long x;
    double d;
    char why[512];
    switch (c) {
    case OPT_RIG: o->rig = v; return 0;
    case OPT_DURATION:
        if (tm_parse_double(v, tm_sample_time, TM_DURATION_MAX, &d) != 0) {
            char what[96];
            snprintf(what, sizeof what, "a finite number of seconds in [%g, %g] (at least one sample time)",
                     tm_sample_time, TM_DURATION_MAX);
            return bad("--duration", v, what);
        }
        o->duration = d;
        return 0;
    case OPT_LOG: o->log_path = v; return 0;
    case OPT_OVERWRITE_LOG: o->overwrite_log = 1; return 0;
    case OPT_SUMMARY: o->summary_path = v; return 0;
    case OPT_CLOCK:
        if (strcmp(v, "free") == 0)
            o->free_run = 1;
        else if (strcmp(v, "realtime") == 0)
            o->free_run = 0;
        else
            return bad("--clock", v, "realtime or free");
        return 0;
    case OPT_NO_RT: o->rt = 0; return 0;
    case OPT_PRIORITY:
        if (tm_parse_long(v, 1, 99, &x) != 0)
            return bad("--priority", v, "1..99");
        o->priority = (int)x;
        return 0;
    case OPT_CPU:
        if (tm_parse_long(v, -1, 4095, &x) != 0)
            return bad("--cpu", v, "a CPU number, or -1 for no pinning");
        o->cpu = (int)x;
        return 0;
    case OPT_RING:
        if (tm_parse_long(v, 16, 1L << 24, &x) != 0)
            return bad("--ring", v, "16..16777216 records");
        o->ring = x;
        return 0;
    case OPT_NO_LOG_DIAG: o->log_diag = 0; return 0;
    case OPT_TEL_PORT: return port("--telemetry-port", v, &o->tel_port);
    case OPT_TEL_HOST: o->tel_host = v; return 0;
    case OPT_TEL_DEC:
        if (tm_parse_long(v, 1, 1000000, &x) != 0)
            return bad("--telemetry-decimation", v, "an integer in 1..1000000 (cycles per datagram)");
        o->tel_decimation = (int)x;
        return 0;
    case OPT_TUNE_PORT: return port("--tune-port", v, &o->tune_port);
    case OPT_TUNE_KEY: o->tune_key = v; return 0;
    case OPT_TUNE_BIND: o->tune_bind = v; return 0;
    case OPT_TUNE_REMOTE: o->tune_allow_remote = 1; return 0;
    case OPT_RIG_OPT:
        if (o->n_rig_opts >= TM_MAX_RIG_OPTS) {
            fprintf(stderr, "telemicro_rt: at most %d --rig-opt\n", TM_MAX_RIG_OPTS);
            return -1;
        }
        o->rig_opts[o->n_rig_opts++] = argv[optind - 1];
        return 0;
    case OPT_SET:
        if (o->n_overrides >= TM_MAX_SETS) {
            fprintf(stderr, "telemicro_rt: at most %d --set\n", TM_MAX_SETS);
            return -1;
        }
        if (tm_limits_set(&o->limits, v, &o->overrides[o->n_overrides], why, sizeof why) != 0) {
            fprintf(stderr, "telemicro_rt: %s\n", why);
            return -1;
        }
        o->n_overrides++;
        return 0;
    case OPT_EXPECT:
        if (strlen(v) != 64 || strspn(v, "0123456789abcdef") != 64)
            return bad("--expect-tables", v, "64 lower-case hex digits (manifest.json tables_sha256)");
        o->expect_tables = v;
        return 0;
    case OPT_PARENT:
        if (tm_parse_long(v, 1, 1L << 30, &x) != 0)
            return bad("--parent-pid", v, "a process id");
        o->parent_pid = x;
        return 0;
    case OPT_STALL: {
        char cyc[32];
        const char *colon = strchr(v, ':');
        long us;
        if (colon == NULL || (size_t)(colon - v) >= sizeof cyc)
            return bad("--inject-stall", v, "CYCLE:MICROSECONDS");
        memcpy(cyc, v, (size_t)(colon - v));
        cyc[colon - v] = 0;
        if (tm_parse_long(cyc, 0, 1000000000000L, &x) != 0 ||
            tm_parse_long(colon + 1, 1, 10000000, &us) != 0)
            return bad("--inject-stall", v, "CYCLE:MICROSECONDS with CYCLE >= 0 and 1..1e7 microseconds");
        o->stall_cycle = x;
        o->stall_us = us;
        return 0;
    }
    default: return -1;
    }
}

int tm_options_parse(int argc, char **argv, tm_options *o)
{
    defaults(o);
    opterr = 0;
    optind = 1;
    int c;
    while ((c = getopt_long(argc, argv, ":h", long_options, NULL)) != -1) {
        if (c == 'h') {
            tm_options_usage(stdout);
            return 1;
        }
        if (c == OPT_LIST_RIGS) {
            for (size_t k = 0; tm_rig_backends[k] != NULL; k++)
                printf("%s\t%s\n", tm_rig_backends[k]->name, tm_rig_backends[k]->description);
            return 1;
        }
        if (c == ':') {
            fprintf(stderr, "telemicro_rt: %s needs a value (see --help)\n", argv[optind - 1]);
            return -1;
        }
        if (c == '?') {
            fprintf(stderr, "telemicro_rt: unknown option '%s' (see --help)\n", argv[optind - 1]);
            return -1;
        }
        if (one(c, optarg, o, argv) != 0)
            return -1;
    }
    if (optind < argc) {
        fprintf(stderr, "telemicro_rt: unexpected argument '%s' (see --help)\n", argv[optind]);
        return -1;
    }
    char why[512];
    if (tm_limits_check(&o->limits, &tm_limits_default, why, sizeof why) != 0) {
        fprintf(stderr, "telemicro_rt: %s\n", why);
        return -1;
    }
    if (o->log_path != NULL && o->summary_path != NULL) {
        size_t n = strlen(o->log_path);
        int same = n > 4 && strlen(o->summary_path) == n + 1 && strcmp(o->log_path + n - 4, ".csv") == 0 &&
                   strncmp(o->log_path, o->summary_path, n - 4) == 0 && strcmp(o->summary_path + n - 4, ".json") == 0;
        if (same) {
            fprintf(stderr, "telemicro_rt: --summary %s is the log's sidecar; give the summary another name\n",
                    o->summary_path);
            return -1;
        }
    }
    return 0;
}
