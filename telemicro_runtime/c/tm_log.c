/* The crash-safe cycle log (tm_log.h). */
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "tm_log.h"

/* Longest text of one value: %.17g of a double is at most 24 characters, plus the comma. */
#define VALUE_MAX 26
#define TEXT_ROWS 256 /* rows of text per write(2) at most */

/* write(2) of the whole buffer; on failure the errno, with *done the bytes that made it. */
static int write_all(int fd, const char *p, size_t n, size_t *done)
{
    *done = 0;
    while (*done < n) {
        ssize_t w = write(fd, p + *done, n - *done);
        if (w < 0) {
            if (errno == EINTR)
                continue;
            return errno ? errno : EIO;
        }
        if (w == 0)
            return EIO;
        *done += (size_t)w;
    }
    return 0;
}

static size_t count_rows(const char *p, size_t n)
{
    size_t rows = 0;
    for (const char *q = p; (q = memchr(q, '\n', (size_t)(p + n - q))) != NULL; q++)
        rows++;
    return rows;
}

/* Takes back the bytes of the row a failed write cut (those after the last end of line that made
 * it): the file then ends on its last complete row, the rows counted.  A row cut inside its last
 * value would otherwise read as a whole row with a shorter, wrong number (%.17g cut is still a
 * number).  Shrinking a file succeeds on a full disk and past a file size limit; if it does not,
 * the cut row stays, and readers drop a row short of fields. */
static void drop_cut_row(tm_log *log, size_t done)
{
    size_t keep = done;
    while (keep > 0 && log->text[keep - 1] != '\n')
        keep--;
    off_t end = lseek(log->fd, 0, SEEK_CUR);
    if (keep == done || end < (off_t)(done - keep))
        return;
    if (ftruncate(log->fd, end - (off_t)(done - keep)) != 0)
        return;
}

/* Hands the buffered rows to the kernel; a failure is recorded once and the rows that made it
 * are counted (a row cut by the failure is not, and is taken back from the file). */
static void flush_text(tm_log *log)
{
    if (log->text_len == 0)
        return;
    size_t done = 0;
    int e = write_all(log->fd, log->text, log->text_len, &done);
    atomic_fetch_add(&log->written, count_rows(log->text, done));
    if (e != 0) {
        int none = 0;
        atomic_compare_exchange_strong(&log->io_error, &none, e);
        log->discarded += count_rows(log->text + done, log->text_len - done);
        drop_cut_row(log, done);
    }
    log->text_len = 0;
}

int tm_log_open(tm_log *log, const char *final_path, int overwrite, size_t capacity, size_t width,
                const char *const *columns, char *err, size_t errlen)
{
    memset(log, 0, sizeof *log);
    log->fd = -1;
    size_t cap = 1;
    while (cap < capacity)
        cap <<= 1;
    log->capacity = cap;
    log->width = width;
    log->buf = calloc(cap * width, sizeof(double));
    log->path = strdup(final_path);
    log->text_cap = TEXT_ROWS * width * VALUE_MAX + 64;
    log->text = malloc(log->text_cap);
    if (log->buf == NULL || log->path == NULL || log->text == NULL) {
        snprintf(err, errlen, "log: cannot allocate a ring of %zu records of %zu values", cap, width);
        return -1;
    }
    /* Touch the ring now so that no page fault happens in the loop (mlockall does the rest). */
    memset(log->buf, 0, cap * width * sizeof(double));
    log->fd = open(final_path, O_WRONLY | O_CREAT | O_CLOEXEC | (overwrite ? O_TRUNC : O_EXCL), 0644);
    if (log->fd < 0) {
        if (errno == EEXIST)
            snprintf(err, errlen, "log: %s exists; a log is never replaced: give another --log, remove it, or pass "
                                  "--overwrite-log", final_path);
        else
            snprintf(err, errlen, "log: cannot write %s: %s (check that the directory exists and is writable)",
                     final_path, strerror(errno));
        return -1;
    }
    size_t n = 0;
    for (size_t j = 0; j < width; j++) {
        size_t k = strlen(columns[j]);
        if (n + k + 2 > log->text_cap) {
            snprintf(err, errlen, "log: the header of %s is too long", final_path);
            return -1;
        }
        if (j)
            log->text[n++] = ',';
        memcpy(log->text + n, columns[j], k);
        n += k;
    }
    log->text[n++] = '\n';
    size_t done;
    int e = write_all(log->fd, log->text, n, &done);
    if (e != 0) {
        snprintf(err, errlen, "log: cannot write %s: %s", final_path, e == ENOSPC ? "disk full" : strerror(e));
        return -1;
    }
    atomic_init(&log->head, 0);
    atomic_init(&log->tail, 0);
    atomic_init(&log->stop, 0);
    atomic_init(&log->io_error, 0);
    atomic_init(&log->written, 0);
    return 0;
}

static void format_row(tm_log *log, const double *r)
{
    char *p = log->text + log->text_len;
    for (size_t j = 0; j < log->width; j++)
        /* %.17g round-trips a double exactly: the log is the experiment, not a picture of it. */
        p += snprintf(p, VALUE_MAX, j ? ",%.17g" : "%.17g", r[j]);
    *p++ = '\n';
    log->text_len = (size_t)(p - log->text);
}

static size_t drain(tm_log *log)
{
    size_t tail = atomic_load_explicit(&log->tail, memory_order_relaxed);
    size_t head = atomic_load_explicit(&log->head, memory_order_acquire);
    const size_t row_max = log->width * VALUE_MAX + 1;
    const int dead = atomic_load(&log->io_error) != 0;
    for (size_t i = tail; i != head; i++) {
        if (dead)
            log->discarded++; /* the file failed: keep the ring moving, the loop latches the safe state */
        else {
            if (log->text_len + row_max > log->text_cap)
                flush_text(log);
            format_row(log, log->buf + (i & (log->capacity - 1)) * log->width);
        }
        atomic_store_explicit(&log->tail, i + 1, memory_order_release);
    }
    flush_text(log); /* every complete row goes to the kernel at the end of each drain */
    return head - tail;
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

int tm_log_failed(const tm_log *log)
{
    return atomic_load_explicit(&((tm_log *)log)->io_error, memory_order_relaxed);
}

int tm_log_finish(tm_log *log)
{
    if (log->started) {
        atomic_store_explicit(&log->stop, 1, memory_order_release);
        pthread_join(log->thread, NULL);
        log->started = 0;
    } else if (log->fd >= 0) {
        drain(log);
    }
    if (log->fd >= 0) {
        if (fsync(log->fd) != 0 && errno != EINVAL && errno != EROFS) {
            int none = 0;
            atomic_compare_exchange_strong(&log->io_error, &none, errno);
        }
        if (close(log->fd) != 0) {
            int none = 0;
            atomic_compare_exchange_strong(&log->io_error, &none, errno ? errno : EIO);
        }
        log->fd = -1;
    }
    return atomic_load(&log->io_error) ? -1 : 0;
}

void tm_log_free(tm_log *log)
{
    if (log->fd >= 0)
        close(log->fd);
    log->fd = -1;
    free(log->buf);
    free(log->text);
    free(log->path);
    log->buf = NULL;
    log->text = NULL;
    log->path = NULL;
}
