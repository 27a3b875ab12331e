/* Lossless cycle log: a preallocated single-producer/single-consumer ring filled by the
 * real-time loop and drained by a non-real-time thread into NAME.csv (+ NAME.json written at
 * the end), the experiment format that telemicro_id.experiments.load_experiment reads.
 *
 * The loop never blocks on the log in real-time mode: a full ring drops the record and counts
 * it (log_dropped in the summary).  In free-running mode (--clock free) the producer waits for
 * room instead, since nothing there is timed.
 */
#ifndef TM_LOG_H
#define TM_LOG_H

#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>

typedef struct {
    double *buf;          /* capacity * width doubles */
    size_t capacity;      /* a power of two */
    size_t width;         /* doubles per record */
    _Atomic size_t head;  /* written by the producer only */
    _Atomic size_t tail;  /* written by the consumer only */
    _Atomic int stop;
    unsigned long long dropped;  /* producer side */
    unsigned long long written;  /* consumer side: rows in the file */
    int io_error;
    FILE *fp;
    char *tmp_path;
    char *final_path;
    pthread_t thread;
    int started;
    char errbuf[256];
} tm_log;

/* Allocates the ring, opens final_path + ".tmp" and writes the CSV header. */
int tm_log_open(tm_log *log, const char *final_path, size_t capacity, size_t width,
                const char *const *columns, char *err, size_t errlen);
int tm_log_start(tm_log *log);
/* Producer: copy one record; returns 0, or 1 if the ring was full (record dropped). */
int tm_log_push(tm_log *log, const double *record, int wait_if_full);
/* Stops the thread after it drained everything, flushes and closes the file (still .tmp). */
int tm_log_finish(tm_log *log);
/* Renames the .tmp file to its final name (after the sidecar has been written). */
int tm_log_commit(tm_log *log);
void tm_log_free(tm_log *log);

#endif
