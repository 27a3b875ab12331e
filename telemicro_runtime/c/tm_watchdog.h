/* The timing watchdog: a thread that latches the safe state while the loop is stalled.
 *
 * The loop feeds it after every cycle with the time by which the next cycle must have
 * completed (its next deadline + missed_periods_max periods).  When that time passes without
 * a new feed -- the loop is stuck in a rig call, descheduled, or overrunning -- the watchdog
 * calls fire() once, from its own thread, so the outputs go to 0 V during the stall and not
 * after it; fire() raises the loop's own flag, which the loop checks before each rig write and
 * at the end of each cycle.  After a stall the loop counts the skipped periods itself too (the
 * watchdog may not have run: one CPU, a stopped process).
 *
 * feed is one atomic store: real-time safe.
 */
#ifndef TM_WATCHDOG_H
#define TM_WATCHDOG_H

#include <stddef.h>

typedef struct tm_watchdog tm_watchdog;

/* Called once, from the watchdog thread, with the time [ns, CLOCK_MONOTONIC] it fired at and
 * the deadline that was not met in time. */
typedef void (*tm_watchdog_fire)(void *ctx, long long now_ns, long long alive_until_ns);

tm_watchdog *tm_watchdog_start(tm_watchdog_fire fire, void *ctx, char *err, size_t errlen);
/* The loop: the next cycle must complete before alive_until_ns (0 disarms). */
void tm_watchdog_feed(tm_watchdog *w, long long alive_until_ns);
/* Raises the watchdog above the loop (SCHED_FIFO priority + 1) when the loop got SCHED_FIFO. */
void tm_watchdog_priority(tm_watchdog *w, int loop_priority);
/* Disarms and joins the thread (NULL is fine). */
void tm_watchdog_stop(tm_watchdog *w);

#endif
