/* One run of the loop: everything start-up opens, the loop uses and finish reports
 * (tm_main.c), and what the summary (tm_summary.c) prints. */
#ifndef TM_RUN_H
#define TM_RUN_H

#include <pthread.h>
#include <stdatomic.h>

#include "telemicro_controller.h"
#include "tm_hist.h"
#include "tm_log.h"
#include "tm_options.h"
#include "tm_rig.h"
#include "tm_rt.h"
#include "tm_runtime.h"
#include "tm_safety.h"
#include "tm_telemetry.h"
#include "tm_tuning.h"
#include "tm_watchdog.h"

/* Log record layout: the fixed columns COL_TIME .. COL_STATE of tm_contract.h, then the design's
 * extra command entries cmd_*, the controller state state_*, with online tuning the tunable
 * parameters par_*, and the diagnostics diag_* (last: --no-log-diag drops them). */
#define N_CMD_EXTRA (TM_N_CMD_OUT - TM_N_CMD)
#define COL_STATE0 (COL_STATE + N_CMD_EXTRA)
#define COL_PAR0 (COL_STATE0 + TM_N_STATE)
#define LOG_WIDTH_MAX (COL_PAR0 + TM_N_PAR + TM_N_DIAG)

extern const char *const tm_fixed_columns[COL_STATE];

typedef struct {
    int latched;
    char reason[256];
    long long cycle;
    double time;      /* controller time of the faulting cycle [s] */
    double wall_time; /* since the loop started [s] */
} tm_safe_state;

typedef struct {
    tm_options o;
    const tm_rig_ops *ops;
    tm_rig rig;
    int rig_open;     /* ops->open was called: ops->close is due */
    tm_safety saf;
    tm_controller ctl;
    int ctl_open;
    tm_log log;
    int log_open;
    tm_telemetry *tel;
    tm_tuning *tun;
    tm_rt rt;
    tm_hist lat, comp;
    int hist_open;
    pthread_mutex_t io; /* serialises rig write with the timing watchdog's safe() */
    tm_watchdog *wd;    /* realtime clock only */
    _Atomic long long done_cycles; /* cycles completed (the watchdog names the next one) */
    _Atomic int wd_fired;          /* set by the watchdog, under io, after it zeroed the outputs */
    char wd_reason[256];           /* written by the watchdog before it sets wd_fired */
    long long wd_time;             /* when it fired [ns, CLOCK_MONOTONIC] */

    /* the controller's running vectors */
    double state[TM_ALLOC(TM_N_STATE)], state_next[TM_ALLOC(TM_N_STATE)], diag[TM_ALLOC(TM_N_DIAG)];
    double par[TM_ALLOC(TM_N_PAR)];
    double record[LOG_WIDTH_MAX];
    const char *cols[LOG_WIDTH_MAX];
    char names[TM_ALLOC(LOG_WIDTH_MAX - COL_STATE)][96];
    int width;                    /* columns of this run's record */
    int n_tuned;                  /* par_* columns (tunable parameters, with --tune-port) */
    int tuned[TM_ALLOC(TM_N_PAR)];
    int col_diag;                 /* first diag_* column */
#if TM_HAVE_STORAGE
    tm_storage storage;           /* the controller's stored energy, for tuning's admit check */
    int storage_open;
#endif

    /* timing */
    long long period, n_periods, t_start;

    char tables_sha256[65]; /* recomputed at start-up (tm_seal.h) */
    double seal_us;         /* what that check took */

    /* results */
    long long cycles, periods, missed;
    tm_safe_state safe;
    int stop_signal;
    const char *stop_reason;
    double wall_s;
    unsigned long long log_dropped, log_rows;
    int log_ok;
} tm_run;

/* The run summary (cyclictest-like JSON, docs/runtime.md); final = 0 while the loop runs (the
 * sidecar written at start: stop_reason "running"). */
void tm_summary_json(FILE *f, const tm_run *x, int final);
/* The experiment sidecar NAME.json of the log NAME.csv (kind, sample_time, units, the summary
 * under "run"); written with a temporary file and a rename.  0 or -1 (errno set). */
int tm_sidecar_write(const char *csv_path, const tm_run *x, int final);
/* 1 (with the reason in err) when the sidecar NAME.json of csv_path exists already. */
int tm_sidecar_exists(const char *csv_path, char *err, size_t errlen);

#endif
