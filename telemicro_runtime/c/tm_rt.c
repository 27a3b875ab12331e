#include <errno.h>
#include <fcntl.h>
#include <pthread.h>
#include <sched.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/utsname.h>
#include <unistd.h>

#include "tm_json.h"
#include "tm_rt.h"

void tm_rt_kernel_info(tm_rt *rt)
{
    struct utsname u;
    rt->dma_latency_fd = -1;
    rt->dma_latency_us = -1;
    rt->cpu = -1;
    snprintf(rt->sched_policy, sizeof rt->sched_policy, "SCHED_OTHER");
    if (uname(&u) == 0)
        snprintf(rt->kernel, sizeof rt->kernel, "%s %s", u.release, u.version);
    snprintf(rt->preempt, sizeof rt->preempt, "%s",
             strstr(rt->kernel, "PREEMPT_RT")        ? "PREEMPT_RT"
             : strstr(rt->kernel, "PREEMPT_DYNAMIC") ? "PREEMPT_DYNAMIC"
             : strstr(rt->kernel, "PREEMPT")         ? "PREEMPT"
                                                     : "none");
    rt->kernel_realtime = strcmp(rt->preempt, "PREEMPT_RT") == 0;
    FILE *f = fopen("/sys/kernel/realtime", "r");
    if (f != NULL) {
        int v = 0;
        if (fscanf(f, "%d", &v) == 1 && v == 1)
            rt->kernel_realtime = 1;
        fclose(f);
    }
}

static void prefault_stack(void)
{
    volatile unsigned char stack[64 * 1024];
    for (size_t i = 0; i < sizeof stack; i += 4096)
        stack[i] = 0;
}

void tm_rt_setup(tm_rt *rt, int priority, int cpu)
{
    rt->requested = 1;
    rt->priority_requested = priority;
    rt->cpu_requested = cpu;

    if (cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpu, &set);
        int e = pthread_setaffinity_np(pthread_self(), sizeof set, &set);
        if (e == 0)
            rt->cpu = cpu;
        else
            snprintf(rt->affinity_error, sizeof rt->affinity_error, "%s", strerror(e));
    }

    struct sched_param sp = {.sched_priority = priority};
    int e = pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp);
    if (e != 0)
        snprintf(rt->sched_error, sizeof rt->sched_error, "%s", strerror(e));
    int policy = SCHED_OTHER;
    if (pthread_getschedparam(pthread_self(), &policy, &sp) == 0) {
        snprintf(rt->sched_policy, sizeof rt->sched_policy, "%s",
                 policy == SCHED_FIFO ? "SCHED_FIFO" : policy == SCHED_RR ? "SCHED_RR" : "SCHED_OTHER");
        rt->sched_priority = sp.sched_priority;
    }

    if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0)
        rt->memory_locked = 1;
    else
        snprintf(rt->mlock_error, sizeof rt->mlock_error, "%s", strerror(errno));
    prefault_stack();

    /* Keep the CPUs out of deep C-states while the loop runs (as cyclictest does). */
    rt->dma_latency_fd = open("/dev/cpu_dma_latency", O_RDWR);
    if (rt->dma_latency_fd >= 0) {
        int32_t zero = 0;
        if (write(rt->dma_latency_fd, &zero, sizeof zero) == (ssize_t)sizeof zero) {
            int32_t now = -1;
            if (lseek(rt->dma_latency_fd, 0, SEEK_SET) == 0 && read(rt->dma_latency_fd, &now, sizeof now) == sizeof now)
                rt->dma_latency_us = now;
            else
                rt->dma_latency_us = 0;
        } else {
            snprintf(rt->dma_error, sizeof rt->dma_error, "write: %s", strerror(errno));
        }
    } else {
        snprintf(rt->dma_error, sizeof rt->dma_error, "open: %s", strerror(errno));
    }
}

void tm_rt_release(tm_rt *rt)
{
    if (rt->dma_latency_fd >= 0)
        close(rt->dma_latency_fd);
    rt->dma_latency_fd = -1;
    if (rt->memory_locked)
        munlockall();
}

static void err_or_null(FILE *f, const char *key, const char *e)
{
    fprintf(f, ", \"%s\": ", key);
    if (e[0])
        tm_json_str(f, e);
    else
        fputs("null", f);
}

void tm_rt_json(FILE *f, const tm_rt *rt)
{
    fprintf(f, "{\"requested\": %s, \"sched_policy\": \"%s\", \"sched_priority\": %d",
            rt->requested ? "true" : "false", rt->sched_policy, rt->sched_priority);
    err_or_null(f, "sched_error", rt->sched_error);
    fprintf(f, ", \"memory_locked\": %s", rt->memory_locked ? "true" : "false");
    err_or_null(f, "mlock_error", rt->mlock_error);
    if (rt->cpu >= 0)
        fprintf(f, ", \"cpu_affinity\": %d", rt->cpu);
    else
        fputs(", \"cpu_affinity\": null", f);
    err_or_null(f, "affinity_error", rt->affinity_error);
    if (rt->dma_latency_us >= 0)
        fprintf(f, ", \"cpu_dma_latency_us\": %d", rt->dma_latency_us);
    else
        fputs(", \"cpu_dma_latency_us\": null", f);
    err_or_null(f, "cpu_dma_latency_error", rt->dma_error);
    fprintf(f, ", \"kernel_realtime\": %s, \"preempt\": \"%s\", \"kernel\": ",
            rt->kernel_realtime ? "true" : "false", rt->preempt);
    tm_json_str(f, rt->kernel);
    fputc('}', f);
}
