/* Crash-safe cycle log: a preallocated single-producer/single-consumer ring filled by the
 * real-time loop and drained by a non-real-time thread into NAME.csv, the experiment format
 * that telemicro_id.experiments.load_experiment reads (its sidecar NAME.json is written by the
 * loop at start and again at the end, tm_summary.c).
 *
 * Crash safety: the file is NAME.csv from the first byte (no temporary name to rename), the
 * drain thread wakes every 2 ms and hands every complete row it has to the kernel with
 * write(2) (whole rows only, no stdio buffer), so after SIGKILL the file holds every row up to
 * at most ~2 ms (plus scheduling delay) before the kill, and at most one row cut by the kill
 * (telemicro-id drops a cut last row with a warning).
 *
 * A write error (disk full, file size limit, I/O error) is reported to the loop through
 * tm_log_failed(), which latches the safe state ("log: disk full ..."); the drain thread then
 * keeps emptying the ring without writing, so the loop never blocks on a dead log.  `written`
 * counts the rows that reached the file, complete.
 *
 * The loop never blocks on the log in real-time mode: a full ring drops the record and counts
 * it (log_dropped in the summary).  In free-running mode (--clock free) the producer waits for
 * room instead, since nothing there is timed.
 */
#ifndef TM_LOG_H
#define TM_LOG_H

#include <pthread.h>
#include <stdatomic.h>
#include <stddef.h>

typedef struct {
    double *buf;          /* capacity * width doubles */
    size_t capacity;      /* a power of two */
    size_t width;         /* doubles per record */
    _Atomic size_t head;  /* written by the producer only */
    _Atomic size_t tail;  /* written by the consumer only */
    _Atomic int stop;
    _Atomic int io_error; /* errno of the first failed write, 0 while none */
    unsigned long long dropped;  /* producer side */
    _Atomic unsigned long long written; /* consumer side: complete rows in the file */
    unsigned long long discarded;       /* consumer side: rows not written after an error */
    int fd;
    char *text;           /* row text, whole rows only */
    size_t text_cap, text_len;
    char *path;
    pthread_t thread;
    int started;
} tm_log;

/* Allocates the ring, creates final_path (refused when it exists, unless overwrite) and writes
 * the CSV header.  0, or -1 with the reason in err. */
int tm_log_open(tm_log *log, const char *final_path, int overwrite, size_t capacity, size_t width,
                const char *const *columns, char *err, size_t errlen);
int tm_log_start(tm_log *log);
/* Producer: copy one record; returns 0, or 1 if the ring was full (record dropped). */
int tm_log_push(tm_log *log, const double *record, int wait_if_full);
/* The loop, every cycle: errno of a failed write (0: none).  One atomic load. */
int tm_log_failed(const tm_log *log);
/* Stops the thread after it drained everything and closes the file (fsync first). */
int tm_log_finish(tm_log *log);
void tm_log_free(tm_log *log);

#endif
