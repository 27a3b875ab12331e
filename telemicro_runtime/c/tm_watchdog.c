/* The timing watchdog (tm_watchdog.h). */
#include <pthread.h>
#include <sched.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "tm_watchdog.h"

#define NSEC 1000000000LL

struct tm_watchdog {
    pthread_t thread;
    pthread_mutex_t mu; /* with cv: lets stop wake the thread at once */
    pthread_cond_t cv;
    _Atomic long long alive_until; /* 0: disarmed */
    _Atomic int stop;
    tm_watchdog_fire fire;
    void *ctx;
};

static long long now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * NSEC + ts.tv_nsec;
}

/* Sleeps until t or until stop is set (w->mu held). */
static void sleep_until(tm_watchdog *w, long long t)
{
    struct timespec ts = {(time_t)(t / NSEC), (long)(t % NSEC)};
    if (!atomic_load(&w->stop))
        pthread_cond_timedwait(&w->cv, &w->mu, &ts);
}

static void *watch(void *arg)
{
    tm_watchdog *w = arg;
    pthread_mutex_lock(&w->mu);
    while (!atomic_load(&w->stop)) {
        long long until = atomic_load(&w->alive_until);
        long long now = now_ns();
        if (until == 0) { /* disarmed: look again in 1 ms */
            sleep_until(w, now + 1000000);
            continue;
        }
        if (now < until) {
            sleep_until(w, until);
            continue;
        }
        if (atomic_load(&w->alive_until) != until) /* fed meanwhile */
            continue;
        pthread_mutex_unlock(&w->mu);
        w->fire(w->ctx, now, until);
        return NULL;
    }
    pthread_mutex_unlock(&w->mu);
    return NULL;
}

tm_watchdog *tm_watchdog_start(tm_watchdog_fire fire, void *ctx, char *err, size_t errlen)
{
    tm_watchdog *w = calloc(1, sizeof *w);
    if (w == NULL) {
        snprintf(err, errlen, "watchdog: out of memory");
        return NULL;
    }
    w->fire = fire;
    w->ctx = ctx;
    pthread_condattr_t ca;
    pthread_condattr_init(&ca);
    pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
    pthread_cond_init(&w->cv, &ca);
    pthread_condattr_destroy(&ca);
    pthread_mutex_init(&w->mu, NULL);
    if (pthread_create(&w->thread, NULL, watch, w) != 0) {
        snprintf(err, errlen, "watchdog: cannot start its thread");
        free(w);
        return NULL;
    }
    return w;
}

void tm_watchdog_feed(tm_watchdog *w, long long alive_until_ns)
{
    if (w != NULL)
        atomic_store_explicit(&w->alive_until, alive_until_ns, memory_order_release);
}

void tm_watchdog_priority(tm_watchdog *w, int loop_priority)
{
    if (w == NULL)
        return;
    struct sched_param sp = {.sched_priority = loop_priority < 99 ? loop_priority + 1 : 99};
    pthread_setschedparam(w->thread, SCHED_FIFO, &sp); /* best effort: refused without the right */
}

void tm_watchdog_stop(tm_watchdog *w)
{
    if (w == NULL)
        return;
    atomic_store(&w->alive_until, 0);
    pthread_mutex_lock(&w->mu);
    atomic_store(&w->stop, 1);
    pthread_cond_signal(&w->cv);
    pthread_mutex_unlock(&w->mu);
    pthread_join(w->thread, NULL);
    pthread_cond_destroy(&w->cv);
    pthread_mutex_destroy(&w->mu);
    free(w);
}
