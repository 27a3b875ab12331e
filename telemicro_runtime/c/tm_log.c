#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "tm_log.h"

int tm_log_open(tm_log *log, const char *final_path, size_t capacity, size_t width,
                const char *const *columns, char *err, size_t errlen)
{
    memset(log, 0, sizeof *log);
    size_t cap = 1;
    while (cap < capacity)
        cap <<= 1;
    log->capacity = cap;
    log->width = width;
    log->buf = calloc(cap * width, sizeof(double));
    log->final_path = strdup(final_path);
    log->tmp_path = malloc(strlen(final_path) + 5);
    if (log->buf == NULL || log->final_path == NULL || log->tmp_path == NULL) {
        snprintf(err, errlen, "log: cannot allocate a ring of %zu records of %zu values", cap, width);
        return -1;
    }
    /* Touch the ring now so that no page fault happens in the loop (mlockall does the rest). */
    memset(log->buf, 0, cap * width * sizeof(double));
    strcpy(log->tmp_path, final_path);
    strcat(log->tmp_path, ".tmp");
    log->fp = fopen(log->tmp_path, "w");
    if (log->fp == NULL) {
        snprintf(err, errlen, "log: cannot write %s: %s (check that the directory exists and is writable)",
                 log->tmp_path, strerror(errno));
        return -1;
    }
    setvbuf(log->fp, NULL, _IOFBF, 1 << 20);
    for (size_t j = 0; j < width; j++)
        fprintf(log->fp, "%s%s", j ? "," : "", columns[j]);
    fputc('\n', log->fp);
    atomic_init(&log->head, 0);
    atomic_init(&log->tail, 0);
    atomic_init(&log->stop, 0);
    return 0;
}

static void write_row(tm_log *log, const double *r)
{
    for (size_t j = 0; j < log->width; j++) {
        /* %.17g round-trips a double exactly: the log is the experiment, not a picture of it. */
        if (fprintf(log->fp, j ? ",%.17g" : "%.17g", r[j]) < 0)
            log->io_error = errno ? errno : EIO;
    }
    if (fputc('\n', log->fp) == EOF)
        log->io_error = errno ? errno : EIO;
    log->written++;
}

static size_t drain(tm_log *log)
{
    size_t tail = atomic_load_explicit(&log->tail, memory_order_relaxed);
    size_t head = atomic_load_explicit(&log->head, memory_order_acquire);
    size_t n = head - tail;
    for (size_t i = tail; i != head; i++) {
        write_row(log, log->buf + (i & (log->capacity - 1)) * log->width);
        atomic_store_explicit(&log->tail, i + 1, memory_order_release);
    }
    return n;
}

static void *log_thread(void *arg)
{
    tm_log *log = arg;
    const struct timespec nap = {0, 2000000}; /* 2 ms: a 10 kHz loop fills 20 records */
    for (;;) {
        int stop = atomic_load_explicit(&log->stop, memory_order_acquire);
        size_t n = drain(log);
        if (stop && n == 0)
            break;
        if (n == 0)
            nanosleep(&nap, NULL);
    }
    return NULL;
}

int tm_log_start(tm_log *log)
{
    /* The drain thread is an ordinary SCHED_OTHER thread, created before the loop thread
     * raises its own priority, so it never competes with the loop for the CPU it runs on. */
    if (pthread_create(&log->thread, NULL, log_thread, log) != 0)
        return -1;
    log->started = 1;
    return 0;
}

int tm_log_push(tm_log *log, const double *record, int wait_if_full)
{
    size_t head = atomic_load_explicit(&log->head, memory_order_relaxed);
    for (;;) {
        size_t tail = atomic_load_explicit(&log->tail, memory_order_acquire);
        if (head - tail < log->capacity)
            break;
        if (!wait_if_full) {
            log->dropped++;
            return 1;
        }
        const struct timespec nap = {0, 100000};
        nanosleep(&nap, NULL);
    }
    memcpy(log->buf + (head & (log->capacity - 1)) * log->width, record, log->width * sizeof(double));
    atomic_store_explicit(&log->head, head + 1, memory_order_release);
    return 0;
}

int tm_log_finish(tm_log *log)
{
    if (log->started) {
        atomic_store_explicit(&log->stop, 1, memory_order_release);
        pthread_join(log->thread, NULL);
        log->started = 0;
    } else if (log->fp != NULL) {
        drain(log);
    }
    if (log->fp != NULL) {
        if (fflush(log->fp) != 0 || fclose(log->fp) != 0)
            log->io_error = errno ? errno : EIO;
        log->fp = NULL;
    }
    return log->io_error ? -1 : 0;
}

int tm_log_commit(tm_log *log)
{
    if (log->io_error)
        return -1;
    return rename(log->tmp_path, log->final_path);
}

void tm_log_free(tm_log *log)
{
    free(log->buf);
    free(log->tmp_path);
    free(log->final_path);
    log->buf = NULL;
    log->tmp_path = NULL;
    log->final_path = NULL;
}
