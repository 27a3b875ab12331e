/* Live telemetry (tm_telemetry.h): decimated, non-blocking UDP datagrams to a local viewer. */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L
#endif
#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include <zlib.h>

#include "tm_packet.h"
#include "tm_telemetry.h"

struct tm_telemetry {
    int fd;
    int port;
    int decimation;
    int n;
    int columns[TM_TEL_MAX];
    double sample_time;
    char names[512];
    size_t names_len;
    uint64_t seq;
    unsigned long long sent, dropped, since_schema;
    uint8_t buf[TM_TEL_TEXT_SIZE];
};

const char *const tm_telemetry_default_signals[] = {
    "theta", "position", "F1", "force", "master_voltage", "voltage", "latency_us", "compute_us",
    "state_xf_L1", "state_xf_L2", "state_xf_E1", "state_xf_E2", NULL,
};

int tm_telemetry_pick(const char *const *columns, int n_columns, const char *const *wanted, const char **names_out,
                      int *idx_out)
{
    int n = 0;
    for (int w = 0; wanted[w] != NULL && n < TM_TEL_MAX; w++)
        for (int c = 0; c < n_columns; c++)
            if (strcmp(columns[c], wanted[w]) == 0) {
                names_out[n] = columns[c];
                idx_out[n++] = c;
                break;
            }
    return n;
}

static void header(tm_telemetry *t, uint8_t *b, int type, long long cycle, double time, uint32_t flags)
{
    memcpy(b, "TMTL", 4);
    b[4] = 1;
    b[5] = (uint8_t)type;
    tm_put_u16(b + 6, (uint16_t)t->n);
    tm_put_u64(b + 8, ++t->seq);
    tm_put_u64(b + 16, (uint64_t)cycle);
    tm_put_f64(b + 24, time);
    tm_put_u32(b + 32, flags);
    tm_put_u32(b + 36, 0);
}

static int emit(tm_telemetry *t, size_t size)
{
    tm_put_u32(t->buf + size - 4, (uint32_t)crc32(0L, t->buf, (uInt)(size - 4)));
    if (send(t->fd, t->buf, size, MSG_DONTWAIT) == (ssize_t)size) {
        t->sent++;
        return 1;
    }
    t->dropped++; /* EAGAIN, or ECONNREFUSED while nobody listens */
    return -1;
}

static void text_packet(tm_telemetry *t, int type, long long cycle, double time, const char *text, size_t len)
{
    memset(t->buf, 0, TM_TEL_TEXT_SIZE);
    header(t, t->buf, type, cycle, time, type == TM_TEL_EVENT ? 1u : 0u);
    memcpy(t->buf + 40, text, len < 511 ? len : 511);
    emit(t, TM_TEL_TEXT_SIZE);
}

tm_telemetry *tm_telemetry_open(const tm_telemetry_config *cfg, char *err, size_t errlen)
{
    if (cfg->n < 1 || cfg->n > TM_TEL_MAX || cfg->decimation < 1 || cfg->port < 1 || cfg->port > 65535) {
        snprintf(err, errlen, "telemetry: %d signals every %d cycles to port %d: expected 1..%d signals, a "
                 "decimation >= 1 and a port 1..65535", cfg->n, cfg->decimation, cfg->port, TM_TEL_MAX);
        return NULL;
    }
    const char *host = cfg->host ? cfg->host : "127.0.0.1";
    struct sockaddr_in to = {0};
    to.sin_family = AF_INET;
    to.sin_port = htons((uint16_t)cfg->port);
    if (inet_pton(AF_INET, host, &to.sin_addr) != 1) {
        snprintf(err, errlen, "telemetry: host %s: expected a numeric IPv4 address such as 127.0.0.1", host);
        return NULL;
    }
    if (!cfg->allow_remote && (ntohl(to.sin_addr.s_addr) >> 24) != 127) {
        snprintf(err, errlen, "telemetry: host %s is not a loopback address: telemetry stays on this machine unless "
                 "the design's [runtime] telemetry_allow_remote = true", host);
        return NULL;
    }
    tm_telemetry *t = calloc(1, sizeof *t);
    if (t == NULL) {
        snprintf(err, errlen, "telemetry: out of memory");
        return NULL;
    }
    t->n = cfg->n;
    t->decimation = cfg->decimation;
    t->port = cfg->port;
    t->sample_time = cfg->sample_time;
    for (int i = 0; i < cfg->n; i++) {
        size_t l = strlen(cfg->names[i]);
        if (cfg->columns[i] < 0 || l == 0 || t->names_len + l + 1 > sizeof t->names) {
            snprintf(err, errlen, "telemetry: signal %d (%s): negative column or the names exceed %zu bytes", i,
                     cfg->names[i], sizeof t->names);
            free(t);
            return NULL;
        }
        memcpy(t->names + t->names_len, cfg->names[i], l + 1);
        t->names_len += l + 1;
        t->columns[i] = cfg->columns[i];
    }
    t->fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (t->fd < 0 || connect(t->fd, (struct sockaddr *)&to, sizeof to) != 0) {
        snprintf(err, errlen, "telemetry: cannot address %s:%d: %s", host, cfg->port, strerror(errno));
        if (t->fd >= 0)
            close(t->fd);
        free(t);
        return NULL;
    }
    text_packet(t, TM_TEL_SCHEMA, 0, t->sample_time, t->names, t->names_len);
    return t;
}

int tm_telemetry_cycle(tm_telemetry *t, long long cycle, double time, int safe, const double *record)
{
    if (t == NULL || cycle % t->decimation != 0)
        return 0;
    if (++t->since_schema >= TM_TEL_SCHEMA_EVERY) {
        t->since_schema = 0;
        text_packet(t, TM_TEL_SCHEMA, cycle, t->sample_time, t->names, t->names_len);
    }
    memset(t->buf, 0, TM_TEL_DATA_SIZE);
    header(t, t->buf, TM_TEL_DATA, cycle, time, safe ? 1u : 0u);
    for (int i = 0; i < t->n; i++)
        tm_put_f64(t->buf + 40 + 8 * i, record[t->columns[i]]);
    return emit(t, TM_TEL_DATA_SIZE);
}

void tm_telemetry_event(tm_telemetry *t, long long cycle, double time, const char *text)
{
    if (t != NULL)
        text_packet(t, TM_TEL_EVENT, cycle, time, text, strlen(text));
}

void tm_telemetry_json(FILE *f, const tm_telemetry *t)
{
    if (t == NULL) {
        fputs("null", f);
        return;
    }
    fprintf(f, "{\"port\": %d, \"decimation\": %d, \"signals\": %d, \"sent\": %llu, \"dropped\": %llu}", t->port,
            t->decimation, t->n, t->sent, t->dropped);
}

void tm_telemetry_close(tm_telemetry *t)
{
    if (t == NULL)
        return;
    if (t->fd >= 0)
        close(t->fd);
    free(t);
}

tm_telemetry *tm_telemetry_start(const char *host, int port, int decimation, const char *const *columns, int n_columns,
                                 double sample_time, char *err, size_t errlen)
{
    const char *names[TM_TEL_MAX];
    int idx[TM_TEL_MAX];
    int n = tm_telemetry_pick(columns, n_columns, tm_telemetry_default_signals, names, idx);
    tm_telemetry_config cfg = {host, port, decimation, 0, sample_time, n, names, idx};
    return tm_telemetry_open(&cfg, err, errlen);
}
