/* The run summary and the log's sidecar (tm_run.h).  Every number goes through tm_json_num,
 * so the output stays valid JSON whatever a value is (JSON has no NaN). */
#include <stdlib.h>
#include <string.h>

#include "tm_json.h"
#include "tm_run.h"

static void hist_json(FILE *f, const tm_hist *h, int with_p999)
{
    if (h->count == 0) {
        fputs("null", f);
        return;
    }
    fputs("{\"p50\": ", f);
    tm_json_num(f, tm_hist_quantile(h, 0.5));
    fputs(", \"p99\": ", f);
    tm_json_num(f, tm_hist_quantile(h, 0.99));
    if (with_p999) {
        fputs(", \"p999\": ", f);
        tm_json_num(f, tm_hist_quantile(h, 0.999));
    }
    fputs(", \"max\": ", f);
    tm_json_num(f, h->max_us);
    fputs(", \"min\": ", f);
    tm_json_num(f, h->min_us);
    fputs(", \"mean\": ", f);
    tm_json_num(f, h->sum_us / (double)h->count);
    fprintf(f, ", \"overflow\": %llu, \"bin_us\": ", h->overflow);
    tm_json_num(f, h->bin_us);
    fputc('}', f);
}

static void key_num(FILE *f, const char *key, double v, const char *sep)
{
    fprintf(f, "\"%s\": ", key);
    tm_json_num(f, v);
    fputs(sep, f);
}

static void limits_json(FILE *f, const tm_limits *l)
{
    char k[64];
    fputc('{', f);
    for (int i = 0; i < TM_N_MEAS; i++) {
        snprintf(k, sizeof k, "%s_min", tm_meas_names[i]);
        key_num(f, k, l->meas_min[i], ", ");
        snprintf(k, sizeof k, "%s_max", tm_meas_names[i]);
        key_num(f, k, l->meas_max[i], ", ");
    }
    for (int i = 0; i < TM_N_OUT; i++) {
        snprintf(k, sizeof k, "%s_min", tm_out_names[i]);
        key_num(f, k, l->volt_min[i], ", ");
        snprintf(k, sizeof k, "%s_max", tm_out_names[i]);
        key_num(f, k, l->volt_max[i], ", ");
    }
    fprintf(f, "\"stale_cycles\": %d, \"missed_periods_max\": %d, ", l->stale_cycles, l->missed_periods_max);
    key_num(f, "tuning_energy_max", l->tune_energy_max, "}");
}

void tm_summary_json(FILE *f, const tm_run *x, int final)
{
    const tm_options *o = &x->o;
    fputs("{\n  \"tool\": \"telemicro_rt\",\n  \"design\": ", f);
    tm_json_str(f, tm_design_name);
    fputs(",\n  \"design_sha256\": ", f);
    tm_json_str(f, tm_design_sha256);
    fputs(",\n  \"tables_sha256\": ", f);
    tm_json_str(f, x->tables_sha256);
    fputs(",\n  ", f);
    key_num(f, "seal_us", x->seal_us, "");
    fprintf(f, ",\n  \"forced\": %s,\n  \"gate_failed\": ", tm_forced ? "true" : "false");
    tm_json_str(f, tm_gate_failed);
    fputs(",\n  \"rig\": ", f);
    tm_json_str(f, o->rig);
    fprintf(f, ",\n  \"clock\": \"%s\",\n  ", o->free_run ? "free" : "realtime");
    key_num(f, "sample_time", tm_sample_time, ",\n  ");
    key_num(f, "duration", o->duration, ",\n  ");
    fprintf(f, "\"cycles\": %lld,\n  \"periods\": %lld,\n  \"missed_deadlines\": %lld,\n", x->cycles, x->periods,
            x->missed);
    fputs("  \"latency_us\": ", f);
    hist_json(f, &x->lat, 1);
    fputs(",\n  \"compute_us\": ", f);
    hist_json(f, &x->comp, 0);
    fprintf(f, ",\n  \"log_dropped\": %llu,\n  \"log_rows\": %llu,\n  \"log\": ", x->log_dropped, x->log_rows);
    if (o->log_path)
        tm_json_str(f, o->log_path);
    else
        fputs("null", f);
    fprintf(f, ",\n  \"log_ok\": %s,\n  \"realtime\": ", x->log_ok ? "true" : "false");
    tm_rt_json(f, &x->rt);
    fputs(",\n  \"safe_state\": ", f);
    if (x->safe.latched) {
        fputs("{\"reason\": ", f);
        tm_json_str(f, x->safe.reason);
        fprintf(f, ", \"cycle\": %lld, ", x->safe.cycle);
        key_num(f, "time", x->safe.time, ", ");
        key_num(f, "wall_time", x->safe.wall_time, "}");
    } else {
        fputs("null", f);
    }
    fputs(",\n  \"stop_reason\": ", f);
    tm_json_str(f, x->stop_reason);
    fprintf(f, ",\n  \"saturated_cycles\": %llu,\n  \"saturated\": {\"master_voltage\": %llu, \"slave_voltage\": %llu},\n",
            x->saf.saturated_cycles, x->saf.saturated[0], x->saf.saturated[1]);
    fputs("  \"outputs_at_exit\": [", f);
    tm_json_num(f, x->rig.last_out[0]);
    fputs(", ", f);
    tm_json_num(f, x->rig.last_out[1]);
    fputs("],\n  \"limits\": ", f);
    limits_json(f, &x->saf.limits);
    fputs(",\n  \"limits_set\": [", f);
    for (int i = 0; i < o->n_overrides; i++) {
        fprintf(f, "%s{\"key\": \"%s\", ", i ? ", " : "", o->overrides[i].key);
        key_num(f, "design", o->overrides[i].design, ", ");
        key_num(f, "value", o->overrides[i].value, "}");
    }
    fputs("],\n  \"telemetry\": ", f);
    tm_telemetry_json(f, x->tel);
    fputs(",\n  \"tuning\": ", f);
    if (final || x->tun == NULL)
        tm_tuning_json(f, x->tun); /* stops its receiver: the counters are final */
    else
        fprintf(f, "{\"port\": %d, \"running\": true}", tm_tuning_port(x->tun));
    fputs(",\n  ", f);
    key_num(f, "wall_seconds", x->wall_s, "\n}\n");
}

/* NAME.json for NAME.csv (or FILE.json for any other FILE); malloc'd, NULL when out of memory. */
static char *sidecar_path(const char *csv_path)
{
    size_t n = strlen(csv_path);
    char *json = malloc(n + 16);
    if (json == NULL)
        return NULL;
    strcpy(json, csv_path);
    if (n > 4 && strcmp(json + n - 4, ".csv") == 0)
        json[n - 4] = 0;
    strcat(json, ".json");
    return json;
}

int tm_sidecar_exists(const char *csv_path, char *err, size_t errlen)
{
    char *json = sidecar_path(csv_path);
    FILE *f = json != NULL ? fopen(json, "r") : NULL;
    if (f != NULL) {
        fclose(f);
        snprintf(err, errlen, "log: %s exists; a log is never replaced: give another --log, remove it, or pass "
                              "--overwrite-log", json);
    }
    free(json);
    return f != NULL;
}

int tm_sidecar_write(const char *csv_path, const tm_run *x, int final)
{
    size_t n = strlen(csv_path);
    char *json = sidecar_path(csv_path), *tmp = malloc(n + 24);
    if (json == NULL || tmp == NULL) {
        free(json);
        free(tmp);
        return -1;
    }
    strcpy(tmp, json);
    strcat(tmp, ".tmp");
    FILE *f = fopen(tmp, "w");
    int ok = f != NULL;
    if (ok) {
        fputs("{\n  \"kind\": \"" TM_LOG_KIND "\",\n  ", f);
        key_num(f, "sample_time", tm_sample_time, ",\n");
        fputs("  \"source\": \"" TM_LOG_SOURCE "\",\n  \"notes\": \"closed-loop run: voltage and position are the "
              "slave's; theta, F1, master_voltage the master's; T1, T2, state_*, diag_* the controller's\",\n",
              f);
        fputs("  \"units\": " TM_LOG_UNITS_JSON ",\n", f);
        fputs("  \"run\": ", f);
        tm_summary_json(f, x, final);
        fputs("}\n", f);
        ok = fflush(f) == 0;
        ok = (fclose(f) == 0) && ok;
        ok = ok && rename(tmp, json) == 0;
    }
    free(json);
    free(tmp);
    return ok ? 0 : -1;
}
