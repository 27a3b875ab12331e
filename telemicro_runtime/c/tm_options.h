/* The command line of telemicro_rt (getopt_long), every number validated where it is read.
 *
 * A value that is not a number, not finite, outside its range, or a pair of limits that are
 * not consistent is refused with a message naming the option, the value and what is expected
 * (exit status 2); nothing has been opened at that point.
 */
#ifndef TM_OPTIONS_H
#define TM_OPTIONS_H

#include <stddef.h>
#include <stdio.h>

#include "tm_runtime.h"

#define TM_MAX_RIG_OPTS 32
#define TM_MAX_SETS 32
/* --duration is at most this many seconds (11.6 days: 1e10 periods at 10 kHz). */
#define TM_DURATION_MAX 1e6

typedef struct {
    char key[48];
    double design, value; /* the design's [runtime] value and the override */
} tm_override;

typedef struct {
    const char *rig;
    double duration;
    const char *log_path;
    int overwrite_log;            /* --overwrite-log: an existing log (and sidecar) is replaced */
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
    int tune_allow_remote;        /* --tune-allow-remote: a non-loopback --tune-bind is accepted */
    const char *expect_tables;    /* --expect-tables HEX: the manifest's tables_sha256 (launcher) */
    long parent_pid;              /* --parent-pid PID: stop when that process is gone (launcher) */
    long long stall_cycle;        /* --inject-stall CYCLE:US (test of the timing watchdog), -1: off */
    long stall_us;
    int n_rig_opts;
    char *rig_opts[TM_MAX_RIG_OPTS];
    int n_overrides;
    tm_override overrides[TM_MAX_SETS]; /* what --set changed, for the summary */
    tm_limits limits;
} tm_options;

/* Parses argv into o (defaults first).  Returns 0, 1 when the program should exit 0 at once
 * (--help, --list-rigs: printed), or -1 after printing the reason to stderr (exit 2). */
int tm_options_parse(int argc, char **argv, tm_options *o);
void tm_options_usage(FILE *f);

/* Sets one limit from "KEY=NUMBER" (KEY as in [runtime]); -1 with the reason in why. */
int tm_limits_set(tm_limits *l, const char *kv, tm_override *record, char *why, size_t len);
/* Every limit finite, each minimum below its maximum, the counts in range, and inside the
 * design's [runtime] ranges `design` (run-time overrides narrow a range, never widen it).
 * 0, or -1 with the first violation in why. */
int tm_limits_check(const tm_limits *l, const tm_limits *design, char *why, size_t len);
/* The loop's voltage ranges contain the controller's own saturation (its parameters named
 * v_master_max, v_slave_min, v_slave_max, when it has them): otherwise the loop would clamp
 * what the controller believes it applied.  0, or -1 with the reason. */
int tm_limits_check_controller(const tm_limits *l, const double *par, const char *const *names, int n_par,
                               char *why, size_t len);

/* Strict number parsing: the whole string, finite, inside [lo, hi].  0 or -1. */
int tm_parse_double(const char *s, double lo, double hi, double *out);
int tm_parse_long(const char *s, long lo, long hi, long *out);

#endif
