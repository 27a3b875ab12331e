/* Live telemetry: chosen signals of the cycle record, every `decimation`-th cycle, as UDP
 * datagrams to a local port where `telemicro-runtime watch` plots them (docs/rig_protocol.md,
 * "Telemetry").
 *
 * The hook runs in the loop: it allocates nothing and, on a sending cycle, makes one
 * non-blocking send() (a full socket buffer drops the datagram and counts it; the loop never
 * waits for the viewer, and nobody listening costs nothing but the send).  The destination is
 * loopback unless the configuration allows a remote address explicitly.
 *
 * Datagrams (little-endian, crc32 of everything before the crc as in tm_packet.h):
 *   data    (type 1, TM_TEL_DATA_SIZE = 172 bytes)
 *       0 4 "TMTL"  4 1 version 1  5 1 type  6 2 n signals (<= 16)
 *       8 8 seq (+1 per datagram)  16 8 cycle  24 8 time [s] (f64, cycle * Ts)
 *      32 4 flags (bit 0: safe state latched)  36 4 reserved 0
 *      40 128 value[16] f64 (the first n used)  168 4 crc32
 *   schema  (type 2, TM_TEL_TEXT_SIZE = 556 bytes): header as above (n = signal count,
 *       time = sample time [s]), then 512 bytes of NUL-separated signal names, crc32.
 *       Sent first, then every 100 data datagrams, so a viewer may start at any time.
 *   event   (type 3, same size): the safe-state reason as text, sent when it latches.
 */
#ifndef TM_TELEMETRY_H
#define TM_TELEMETRY_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#define TM_TEL_MAX 16
#define TM_TEL_DATA_SIZE 172
#define TM_TEL_TEXT_SIZE 556
#define TM_TEL_SCHEMA_EVERY 100

enum { TM_TEL_DATA = 1, TM_TEL_SCHEMA = 2, TM_TEL_EVENT = 3 };

typedef struct {
    const char *host;          /* default "127.0.0.1" */
    int port;                  /* the viewer's port */
    int decimation;            /* send every decimation-th cycle (>= 1) */
    int allow_remote;          /* 0: host must be a loopback address */
    double sample_time;        /* recorded in the schema */
    int n;                     /* signals (<= TM_TEL_MAX) */
    const char *const *names;  /* n names */
    const int *columns;        /* n indices into the record given to tm_telemetry_cycle */
} tm_telemetry_config;

typedef struct tm_telemetry tm_telemetry;

/* The default signal set of `telemicro-runtime watch`: measurements, applied voltages, timing
 * and the four flywheel speeds of the paper's controller (log column names). */
extern const char *const tm_telemetry_default_signals[];
/* Picks the wanted names (NULL-terminated) that exist among the n_columns record columns:
 * fills names_out/idx_out (at most TM_TEL_MAX) and returns how many. */
int tm_telemetry_pick(const char *const *columns, int n_columns, const char *const *wanted, const char **names_out,
                      int *idx_out);

/* The loop's one-call start-up: the default signals found among the record's columns, every
 * decimation-th cycle, to host:port (host NULL: 127.0.0.1; loopback only).  NULL with err. */
tm_telemetry *tm_telemetry_start(const char *host, int port, int decimation, const char *const *columns, int n_columns,
                                 double sample_time, char *err, size_t errlen);

tm_telemetry *tm_telemetry_open(const tm_telemetry_config *cfg, char *err, size_t errlen);
/* Every cycle: on every decimation-th cycle sends record[columns[i]]; returns 1 when a
 * datagram went out, 0 when it was not a sending cycle, -1 when it was dropped. */
int tm_telemetry_cycle(tm_telemetry *t, long long cycle, double time, int safe, const double *record);
/* When the safe state latches: one event datagram with the reason (not decimated). */
void tm_telemetry_event(tm_telemetry *t, long long cycle, double time, const char *text);
/* {"port", "decimation", "sent", "dropped"} */
void tm_telemetry_json(FILE *f, const tm_telemetry *t);
void tm_telemetry_close(tm_telemetry *t);

#endif
