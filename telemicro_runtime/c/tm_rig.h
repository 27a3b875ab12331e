/* Rig interface: every backend (sim now; udp, comedi later) implements these five calls.
 *
 * The loop only ever sees a tm_rig: it never knows which backend is behind it, so a new
 * backend is one more source file and one more line in tm_rig_registry.c.
 *
 *   open  - configure the hardware (or the simulation); options are the --rig-opt KEY=VALUE
 *           strings given on the command line.  Returns 0, or -1 with a message in err.
 *   read  - one batch of all sensors for this cycle (non-blocking).  Returns 0, or -1 with
 *           a message in err (a read failure latches the safe state).
 *   write - apply the (already saturated) output voltages.  Returns 0 or -1 as read.
 *   safe  - drive every output to 0 V.  Must be callable in any state, more than once, and from
 *           the timing watchdog's thread while the loop's thread is inside read (never
 *           concurrently with write: the loop holds a lock around write that the watchdog takes).
 *   close - release everything; called once, after safe.
 */
#ifndef TM_RIG_H
#define TM_RIG_H

#include <stddef.h>

#include "tm_runtime.h"

typedef struct tm_rig tm_rig;

typedef struct {
    const char *name;
    const char *description;
    int (*open)(tm_rig *rig, int n_opts, char *const *opts, char *err, size_t errlen);
    int (*read)(tm_rig *rig, tm_sample *out, char *err, size_t errlen);
    int (*write)(tm_rig *rig, const double volts[TM_N_OUT], char *err, size_t errlen);
    void (*safe)(tm_rig *rig);
    void (*close)(tm_rig *rig);
} tm_rig_ops;

struct tm_rig {
    const tm_rig_ops *ops;
    void *impl;                    /* backend state, allocated in open */
    double sample_time;            /* the loop's period [s] */
    double last_out[TM_N_OUT];     /* what was last written (0 after safe) */
};

/* NULL-terminated table of the compiled-in backends. */
extern const tm_rig_ops *const tm_rig_backends[];
const tm_rig_ops *tm_rig_find(const char *name);

#endif
