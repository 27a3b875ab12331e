/* Real-time set-up, as cyclictest does it, with a record of what was actually granted (in a
 * container, as root or not, any of these may be refused; the run goes on and says so). */
#ifndef TM_RT_H
#define TM_RT_H

#include <stdio.h>

typedef struct {
    int requested;           /* 0 with --no-rt */
    int priority_requested;
    int cpu_requested;       /* -1: none */
    char sched_policy[16];   /* granted: SCHED_FIFO, SCHED_OTHER, ... */
    int sched_priority;
    char sched_error[96];
    int memory_locked;
    char mlock_error[96];
    int cpu;                 /* granted affinity (single CPU) or -1 */
    char affinity_error[96];
    int dma_latency_fd;
    int dma_latency_us;      /* value the kernel holds while the fd is open, -1 if refused */
    char dma_error[96];
    int kernel_realtime;     /* PREEMPT_RT kernel */
    char kernel[192];
    char preempt[24];
} tm_rt;

void tm_rt_kernel_info(tm_rt *rt);
/* Call from the loop thread, after every allocation and after the logger thread started. */
void tm_rt_setup(tm_rt *rt, int priority, int cpu);
void tm_rt_release(tm_rt *rt);
void tm_rt_json(FILE *f, const tm_rt *rt);

#endif
