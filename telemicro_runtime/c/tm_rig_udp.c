/* The `udp` rig: sensor samples come from, and commands go to, a remote I/O unit (or the
 * `telemicro-runtime rig-sim` process) as the fixed-size packets of tm_packet.h
 * (docs/rig_protocol.md).
 *
 * One command packet per write; every command packet is answered by one sensor packet that
 * carries, in `ack`, the sequence number of the command it answers.  read() waits at most
 * wait_us for the answer to the last command, draining (at most 64) datagrams without
 * blocking the loop for longer.  Every fault below is latched by the loop (read returns -1
 * with the reason):
 *
 *   malformed    any rejected datagram (short, oversized, bad magic, wrong version, bad
 *                checksum, wrong type, undefined flags, reserved bits): the cycle it arrives.
 *   duplicate    a sequence number seen already: the cycle it arrives.
 *   reordered    an older sequence number arriving after a newer one: the cycle it arrives
 *                (a gap waits one read for the missing packet before it counts as lost).
 *   lost         a gap in the sequence numbers not filled by the next read: one cycle after
 *                the gap is seen.
 *   late         a sample answering a command more than late=L commands old (default 1).
 *   silence      no fresh sensor packet for silence=N consecutive reads (default 3); the reads
 *                before that return the last sample again (same seq), so the loop's
 *                staleness check sees it too.
 *   stuck        all four values bit-identical over stuck=S consecutive fresh packets
 *                (default 2000 = 0.2 s at 10 kHz; 0 disables).
 *   unreachable  ICMP port unreachable (the rig process is gone): the cycle it is reported.
 * NaN and out-of-range samples pass through: the loop's safety chain (tm_safety.c) rejects
 * them in the same cycle.
 *
 * Options (--rig-opt KEY=VALUE): host=127.0.0.1 port=47000 (the rig's address; the socket is
 * connect()ed to it, so the kernel drops datagrams from anyone else), bind=127.0.0.1 (local
 * address), silence=3, late=1, stuck=2000, wait_us=50 (answer budget per read; use a large
 * value with --clock free for lock-step runs), connect_ms=2000 (how long open waits for the
 * rig's first answer), stats=FILE (JSON counters written at close), auth=auto|on|off and
 * key_file=FILE: per-packet HMAC-SHA256 with a session key (version 2 packets, tm_packet.h),
 * on by default (auto) for a rig that is not on this machine (host outside 127.0.0.0/8): a
 * connect() does not stop a forged source address on a network, a crc does not stop a forger.
 *
 * Threads: safe() may run on the timing watchdog's thread while the loop is inside read()
 * (never with write(): the loop serialises those); the command sequence number is atomic and
 * sending has its own HMAC context.
 */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L
#endif
#include <arpa/inet.h>
#include <errno.h>
#include <stdatomic.h>
#include <math.h>
#include <netinet/in.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include <openssl/crypto.h>

#include "tm_packet.h"
#include "tm_rig.h"

_Static_assert(TM_N_MEAS == TM_PKT_N_VALUES, "a sensor packet carries the four measurements");
_Static_assert(TM_N_OUT <= TM_PKT_N_VALUES, "a command packet carries the output voltages");

#define UDP_MAX_DRAIN 64

typedef struct {
    int fd;
    char host[64];
    int port;
    char bind_addr[64];
    int silence_max;
    int late_max;
    int stuck_max;
    long long wait_ns;
    long connect_ms;
    char stats_path[256];
    int auth_mode;           /* -1 auto, 0 off, 1 on */
    int auth;                /* packets are authenticated (version 2) */
    char key_file[256];
    tm_pkt_auth *tx, *rx;    /* HMAC contexts for sending (loop or watchdog) and receiving (loop) */
    uint64_t nonce;          /* this run's N_l */
    _Atomic uint64_t cmd_seq;  /* seq of the last command sent (the hello is 1) */
    _Atomic uint64_t ack_seq;  /* seq of the last sensor packet used (the ack of the next command) */
    uint64_t cmd_count;      /* commands sent by write (cycle counter for time_ns) */
    int have_sample;
    tm_pkt last;             /* last accepted sensor packet */
    uint64_t max_seq;        /* largest sensor seq seen */
    int gap;                 /* a gap [gap_lo, gap_hi] waits for its packets */
    uint64_t gap_lo, gap_hi;
    int gap_age;
    int silent;
    int stuck_run;
    tm_pkt_stats stats;
    unsigned long long duplicates, reordered, lost, late, lagging, silent_reads, stuck, reads, fresh;
    char fault[160];
} udp_rig;

static long long mono_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static int opt_int(const char *v, long long lo, long long hi, long long *out)
{
    char *end;
    errno = 0;
    long long x = strtoll(v, &end, 10);
    if (errno != 0 || end == v || *end != 0 || x < lo || x > hi)
        return -1;
    *out = x;
    return 0;
}

static int parse_opts(udp_rig *u, int n_opts, char *const *opts, char *err, size_t errlen)
{
    for (int i = 0; i < n_opts; i++) {
        const char *o = opts[i];
        const char *eq = strchr(o, '=');
        if (eq == NULL) {
            snprintf(err, errlen, "udp rig: option '%s' is not KEY=VALUE", o);
            return -1;
        }
        size_t kl = (size_t)(eq - o);
        const char *v = eq + 1;
        long long x;
#define KEY(name) (kl == strlen(name) && strncmp(o, name, kl) == 0)
#define INT(name, lo, hi, dst)                                                                         \
    if (KEY(name)) {                                                                                   \
        if (opt_int(v, lo, hi, &x) != 0) {                                                             \
            snprintf(err, errlen, "udp rig: %s: expected an integer in [%lld, %lld]", o, (long long)(lo), \
                     (long long)(hi));                                                                 \
            return -1;                                                                                 \
        }                                                                                              \
        dst = x;                                                                                       \
        continue;                                                                                      \
    }
        INT("port", 1, 65535, u->port)
        INT("silence", 1, 1000000, u->silence_max)
        INT("late", 0, 1000000, u->late_max)
        INT("stuck", 0, 1000000000, u->stuck_max)
        INT("connect_ms", 1, 600000, u->connect_ms)
        if (KEY("wait_us")) {
            if (opt_int(v, 0, 10000000, &x) != 0) {
                snprintf(err, errlen, "udp rig: %s: expected an integer in [0, 10000000] microseconds", o);
                return -1;
            }
            u->wait_ns = x * 1000;
            continue;
        }
        if (KEY("host") || KEY("bind")) {
            struct in_addr a;
            if (strlen(v) >= sizeof u->host || inet_pton(AF_INET, v, &a) != 1) {
                snprintf(err, errlen, "udp rig: %s: expected a numeric IPv4 address such as 127.0.0.1", o);
                return -1;
            }
            snprintf(KEY("host") ? u->host : u->bind_addr, sizeof u->host, "%s", v);
            continue;
        }
        if (KEY("auth")) {
            if (strcmp(v, "auto") == 0)
                u->auth_mode = -1;
            else if (strcmp(v, "on") == 0)
                u->auth_mode = 1;
            else if (strcmp(v, "off") == 0)
                u->auth_mode = 0;
            else {
                snprintf(err, errlen, "udp rig: %s: expected auth=auto, on or off", o);
                return -1;
            }
            continue;
        }
        if (KEY("key_file")) {
            if (strlen(v) >= sizeof u->key_file || v[0] == 0) {
                snprintf(err, errlen, "udp rig: %s: expected a file name shorter than %zu characters", o,
                         sizeof u->key_file);
                return -1;
            }
            snprintf(u->key_file, sizeof u->key_file, "%s", v);
            continue;
        }
        if (KEY("stats")) {
            if (strlen(v) >= sizeof u->stats_path || v[0] == 0) {
                snprintf(err, errlen, "udp rig: %s: expected a file name shorter than %zu characters", o,
                         sizeof u->stats_path);
                return -1;
            }
            snprintf(u->stats_path, sizeof u->stats_path, "%s", v);
            continue;
        }
#undef INT
#undef KEY
        snprintf(err, errlen,
                 "udp rig: unknown option '%s': the udp rig takes host, port, bind, silence, late, stuck, "
                 "wait_us, connect_ms, stats, auth, key_file",
                 o);
        return -1;
    }
    return 0;
}

static int send_command(udp_rig *u, uint16_t flags, const double *volts, char *err, size_t errlen)
{
    tm_pkt p;
    memset(&p, 0, sizeof p);
    p.type = TM_PKT_COMMAND;
    p.flags = flags;
    p.seq = atomic_fetch_add(&u->cmd_seq, 1) + 1;
    p.ack = atomic_load(&u->ack_seq);
    p.time_ns = u->cmd_count;
    for (int i = 0; i < TM_N_OUT; i++)
        p.value[i] = volts != NULL ? volts[i] : 0.0;
    uint8_t buf[TM_PKT_AUTH_SIZE];
    size_t size = TM_PKT_SIZE;
    if (u->auth) {
        const int hello = (flags & TM_PKT_F_HELLO) != 0;
        tm_pkt_encode_auth(u->tx, hello ? TM_PKT_KEY_SHARED : TM_PKT_KEY_SESSION, &p, hello ? u->nonce : 0, buf);
        size = TM_PKT_AUTH_SIZE;
    } else {
        tm_pkt_encode(&p, buf);
    }
    ssize_t n = send(u->fd, buf, size, 0);
    if (n != (ssize_t)size) {
        if (err != NULL)
            snprintf(err, errlen, "udp: sending the command to %s:%d failed: %s", u->host, u->port,
                     n < 0 ? strerror(errno) : "short send");
        return -1;
    }
    return 0;
}

static int udp_fault(udp_rig *u, char *err, size_t errlen, const char *fmt, ...)
    __attribute__((format(printf, 4, 5)));
static int udp_fault(udp_rig *u, char *err, size_t errlen, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(err, errlen, fmt, ap);
    va_end(ap);
    snprintf(u->fault, sizeof u->fault, "%s", err);
    return -1;
}

/* One datagram: 1 = a fresh sample in *best, 0 = nothing new, -1 = fault (reason in err). */
static int take(udp_rig *u, const uint8_t *buf, size_t len, tm_pkt *best, int *have_best, char *err,
                size_t errlen)
{
    tm_pkt p;
    uint64_t nonce = 0;
    tm_pkt_reason r = u->auth ? tm_pkt_decode_auth(u->rx, TM_PKT_KEY_SESSION, buf, len, TM_PKT_SENSOR, &p, &nonce,
                                                   &u->stats)
                              : tm_pkt_decode(buf, len, TM_PKT_SENSOR, &p, &u->stats);
    if (r != TM_PKT_OK)
        return udp_fault(u, err, errlen, "udp: malformed sensor packet (%s, %zu bytes) from %s:%d",
                         tm_pkt_reason_name(r), len, u->host, u->port);
    if (u->have_sample || *have_best) {
        uint64_t s = p.seq;
        if (s <= u->max_seq) {
            if (u->gap && s >= u->gap_lo && s <= u->gap_hi) {
                u->reordered++;
                return udp_fault(u, err, errlen, "udp: reordered sensor packet: seq %llu arrived after seq %llu",
                                 (unsigned long long)s, (unsigned long long)u->max_seq);
            }
            u->duplicates++;
            return udp_fault(u, err, errlen, "udp: duplicated sensor packet: seq %llu was received already",
                             (unsigned long long)s);
        }
        if (s > u->max_seq + 1) {
            if (u->gap) {
                u->lost += u->gap_hi - u->gap_lo + 1;
                return udp_fault(u, err, errlen, "udp: lost %llu sensor packet(s): seq %llu..%llu never arrived",
                                 (unsigned long long)(u->gap_hi - u->gap_lo + 1), (unsigned long long)u->gap_lo,
                                 (unsigned long long)u->gap_hi);
            }
            u->gap = 1;
            u->gap_lo = u->max_seq + 1;
            u->gap_hi = s - 1;
            u->gap_age = 0;
        }
        u->max_seq = s;
    } else {
        u->max_seq = p.seq;
    }
    const uint64_t cmd_seq = atomic_load(&u->cmd_seq);
    if (p.ack > cmd_seq)
        return udp_fault(u, err, errlen, "udp: sensor packet seq %llu answers command %llu, which was never sent",
                         (unsigned long long)p.seq, (unsigned long long)p.ack);
    uint64_t lag = cmd_seq - p.ack;
    if (lag > (uint64_t)u->late_max) {
        u->late++;
        return udp_fault(u, err, errlen,
                         "udp: late sensor packet: seq %llu answers command %llu, %llu commands behind (limit late=%d)",
                         (unsigned long long)p.seq, (unsigned long long)p.ack, (unsigned long long)lag,
                         u->late_max);
    }
    *best = p;
    *have_best = 1;
    return 1;
}

/* Authentication on for auth=on, and for auth=auto when the rig is not on this machine. */
static int auth_setup(udp_rig *u, char *err, size_t errlen)
{
    struct in_addr a;
    inet_pton(AF_INET, u->host, &a);
    const int loopback = (ntohl(a.s_addr) >> 24) == 127;
    u->auth = u->auth_mode == 1 || (u->auth_mode == -1 && !loopback);
    if (!u->auth)
        return 0;
    if (u->key_file[0] == 0) {
        snprintf(err, errlen,
                 "udp rig: the rig at %s %s: its packets must be authenticated; set key_file=FILE (the design's "
                 "[runtime] udp_key_file, the key the rig holds too)%s",
                 u->host, loopback ? "asks for auth=on" : "is not on this machine",
                 loopback ? "" : ", or auth=off to accept unauthenticated samples from the network");
        return -1;
    }
    uint8_t key[TM_KEY_MAX];
    char why[400];
    int kl = tm_key_read(u->key_file, key, sizeof key, why, sizeof why);
    if (kl < 0) {
        snprintf(err, errlen, "udp rig: %s", why);
        return -1;
    }
    u->tx = tm_pkt_auth_new(key, (size_t)kl, err, errlen);
    u->rx = tm_pkt_auth_new(key, (size_t)kl, err, errlen);
    OPENSSL_cleanse(key, sizeof key);
    if (u->tx == NULL || u->rx == NULL)
        return -1;
    if ((u->nonce = tm_pkt_auth_nonce()) == 0) {
        snprintf(err, errlen, "udp rig: no random nonce from OpenSSL");
        return -1;
    }
    return 0;
}

static int udp_open(tm_rig *rig, int n_opts, char *const *opts, char *err, size_t errlen)
{
    udp_rig *u = calloc(1, sizeof *u);
    if (u == NULL) {
        snprintf(err, errlen, "udp rig: out of memory");
        return -1;
    }
    rig->impl = u;
    u->fd = -1;
    snprintf(u->host, sizeof u->host, "127.0.0.1");
    snprintf(u->bind_addr, sizeof u->bind_addr, "127.0.0.1");
    u->port = 47000;
    u->silence_max = 3;
    u->late_max = 1;
    u->stuck_max = 2000;
    u->wait_ns = 50000;
    u->connect_ms = 2000;
    u->auth_mode = -1;
    if (parse_opts(u, n_opts, opts, err, errlen) != 0)
        return -1;
    if (auth_setup(u, err, errlen) != 0)
        return -1;
    u->fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (u->fd < 0) {
        snprintf(err, errlen, "udp rig: socket: %s", strerror(errno));
        return -1;
    }
    struct sockaddr_in local = {0}, peer = {0};
    local.sin_family = AF_INET;
    local.sin_port = 0;
    inet_pton(AF_INET, u->bind_addr, &local.sin_addr);
    if (bind(u->fd, (struct sockaddr *)&local, sizeof local) != 0) {
        snprintf(err, errlen, "udp rig: cannot bind to %s: %s (set bind=ADDRESS)", u->bind_addr, strerror(errno));
        return -1;
    }
    peer.sin_family = AF_INET;
    peer.sin_port = htons((uint16_t)u->port);
    inet_pton(AF_INET, u->host, &peer.sin_addr);
    if (connect(u->fd, (struct sockaddr *)&peer, sizeof peer) != 0) {
        snprintf(err, errlen, "udp rig: cannot connect to %s:%d: %s", u->host, u->port, strerror(errno));
        return -1;
    }
    /* Hello: the rig answers with its current sample, without stepping. */
    if (send_command(u, TM_PKT_F_HELLO | TM_PKT_F_SAFE, NULL, err, errlen) != 0)
        return -1;
    const long long until = mono_ns() + (long long)u->connect_ms * 1000000LL;
    for (;;) {
        uint8_t buf[TM_PKT_AUTH_SIZE + 64];
        ssize_t n = recv(u->fd, buf, sizeof buf, MSG_DONTWAIT | MSG_TRUNC);
        if (n >= 0) {
            tm_pkt best;
            int have = 0;
            size_t len = (size_t)n;
            uint64_t rig_nonce = u->auth ? tm_pkt_peek_nonce(buf, len) : 0;
            if (u->auth && rig_nonce != 0 && (tm_pkt_auth_session(u->tx, u->nonce, rig_nonce) != 0 ||
                                              tm_pkt_auth_session(u->rx, u->nonce, rig_nonce) != 0)) {
                snprintf(err, errlen, "udp rig: cannot derive the session key (libcrypto)");
                return -1;
            }
            if (take(u, buf, len, &best, &have, err, errlen) < 0)
                return -1;
            u->last = best;
            atomic_store(&u->ack_seq, best.seq);
            u->have_sample = 1;
            u->fresh++;
            return 0;
        }
        if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR && errno != ECONNREFUSED) {
            snprintf(err, errlen, "udp rig: receiving from %s:%d failed: %s", u->host, u->port, strerror(errno));
            return -1;
        }
        long long left = until - mono_ns();
        if (left <= 0) {
            snprintf(err, errlen,
                     "udp rig: no answer from the rig at %s:%d within %ld ms: start it first "
                     "(telemicro-runtime rig-sim DIR --port %d) or set host=/port=",
                     u->host, u->port, u->connect_ms, u->port);
            return -1;
        }
        if (errno == ECONNREFUSED) { /* nobody listens yet: say hello again shortly */
            struct timespec ts = {0, 2000000};
            nanosleep(&ts, NULL);
            if (send_command(u, TM_PKT_F_HELLO | TM_PKT_F_SAFE, NULL, err, errlen) != 0 && errno != ECONNREFUSED)
                return -1;
            continue;
        }
        fd_set fds;
        FD_ZERO(&fds);
        FD_SET(u->fd, &fds);
        struct timespec ts = {(time_t)(left / 1000000000LL), (long)(left % 1000000000LL)};
        pselect(u->fd + 1, &fds, NULL, NULL, &ts, NULL);
    }
}

static int udp_read(tm_rig *rig, tm_sample *out, char *err, size_t errlen)
{
    udp_rig *u = rig->impl;
    u->reads++;
    if (u->gap)
        u->gap_age++;
    tm_pkt best;
    int have_best = 0, answered = 0;
    const long long until = mono_ns() + u->wait_ns;
    for (int drained = 0; drained < UDP_MAX_DRAIN;) {
        uint8_t buf[TM_PKT_AUTH_SIZE + 64];
        ssize_t n = recv(u->fd, buf, sizeof buf, MSG_DONTWAIT | MSG_TRUNC);
        if (n >= 0) {
            drained++;
            if (take(u, buf, (size_t)n, &best, &have_best, err, errlen) < 0)
                return -1;
            if (best.ack == atomic_load(&u->cmd_seq))
                answered = 1;
            continue;
        }
        if (errno == EINTR)
            continue;
        if (errno == ECONNREFUSED)
            return udp_fault(u, err, errlen, "udp: rig at %s:%d unreachable (connection refused): is it running?",
                             u->host, u->port);
        if (errno != EAGAIN && errno != EWOULDBLOCK)
            return udp_fault(u, err, errlen, "udp: receiving from %s:%d failed: %s", u->host, u->port,
                             strerror(errno));
        if (answered)
            break;
        long long left = until - mono_ns();
        if (left <= 0)
            break;
        fd_set fds;
        FD_ZERO(&fds);
        FD_SET(u->fd, &fds);
        struct timespec ts = {(time_t)(left / 1000000000LL), (long)(left % 1000000000LL)};
        pselect(u->fd + 1, &fds, NULL, NULL, &ts, NULL);
    }
    if (u->gap) {
        if (u->gap_age >= 1) {
            u->lost += u->gap_hi - u->gap_lo + 1;
            return udp_fault(u, err, errlen, "udp: lost %llu sensor packet(s): seq %llu..%llu never arrived",
                             (unsigned long long)(u->gap_hi - u->gap_lo + 1), (unsigned long long)u->gap_lo,
                             (unsigned long long)u->gap_hi);
        }
    }
    if (!have_best) {
        u->silent_reads++;
        if (++u->silent >= u->silence_max)
            return udp_fault(u, err, errlen, "udp: silence: no sensor packet for %d periods (last seq %llu)",
                             u->silent, (unsigned long long)u->last.seq);
    } else {
        u->silent = 0;
        u->fresh++;
        if (best.ack != atomic_load(&u->cmd_seq))
            u->lagging++;
        if (memcmp(best.value, u->last.value, sizeof best.value) == 0) {
            if (u->stuck_max > 0 && ++u->stuck_run >= u->stuck_max) {
                u->stuck++;
                return udp_fault(u, err, errlen, "udp: sensors stuck: all values unchanged for %d packets (seq %llu)",
                                 u->stuck_run, (unsigned long long)best.seq);
            }
        } else {
            u->stuck_run = 0;
        }
        u->last = best;
        atomic_store(&u->ack_seq, best.seq);
    }
    for (int i = 0; i < TM_N_MEAS; i++)
        out->meas[i] = u->last.value[i];
    out->seq = u->last.seq;
    return 0;
}

static int udp_write(tm_rig *rig, const double volts[TM_N_OUT], char *err, size_t errlen)
{
    udp_rig *u = rig->impl;
    u->cmd_count++;
    if (send_command(u, 0, volts, err, errlen) != 0) {
        snprintf(u->fault, sizeof u->fault, "%s", err);
        return -1;
    }
    memcpy(rig->last_out, volts, sizeof(double) * TM_N_OUT);
    return 0;
}

static void udp_safe(tm_rig *rig)
{
    udp_rig *u = rig->impl;
    for (int i = 0; i < TM_N_OUT; i++)
        rig->last_out[i] = 0.0;
    if (u != NULL && u->fd >= 0)
        send_command(u, TM_PKT_F_SAFE, NULL, NULL, 0); /* best effort: the remote unit's watchdog backs it up */
}

static void write_stats(const udp_rig *u)
{
    FILE *f = fopen(u->stats_path, "w");
    if (f == NULL) {
        fprintf(stderr, "udp rig: cannot write stats=%s: %s\n", u->stats_path, strerror(errno));
        return;
    }
    fprintf(f, "{\"reads\": %llu, \"fresh\": %llu, \"commands\": %llu, \"silent_reads\": %llu, "
               "\"lagging\": %llu, \"duplicates\": %llu, \"reordered\": %llu, \"lost\": %llu, \"late\": %llu, "
               "\"stuck\": %llu, \"packets\": {",
            u->reads, u->fresh, (unsigned long long)atomic_load(&u->cmd_seq), u->silent_reads, u->lagging, u->duplicates,
            u->reordered, u->lost, u->late, u->stuck);
    for (int r = 0; r < TM_PKT_N_REASONS; r++)
        fprintf(f, "%s\"%s\": %llu", r ? ", " : "", tm_pkt_reason_name((tm_pkt_reason)r), u->stats.count[r]);
    fprintf(f, "}, \"authenticated\": %s, \"fault\": ", u->auth ? "true" : "false");
    if (u->fault[0]) {
        fputc('"', f);
        for (const char *c = u->fault; *c; c++)
            if (*c == '"' || *c == '\\')
                fprintf(f, "\\%c", *c);
            else if ((unsigned char)*c >= 0x20)
                fputc(*c, f);
        fputc('"', f);
    } else {
        fputs("null", f);
    }
    fputs("}\n", f);
    fclose(f);
}

static void udp_close(tm_rig *rig)
{
    udp_rig *u = rig->impl;
    if (u != NULL) {
        if (u->fd >= 0) {
            send_command(u, TM_PKT_F_SAFE | TM_PKT_F_BYE, NULL, NULL, 0);
            close(u->fd);
        }
        if (u->stats_path[0])
            write_stats(u);
        tm_pkt_auth_free(u->tx);
        tm_pkt_auth_free(u->rx);
        free(u);
    }
    rig->impl = NULL;
}

const tm_rig_ops tm_rig_udp_ops = {
    "udp",
    "remote I/O unit or telemicro-runtime rig-sim over UDP (docs/rig_protocol.md)",
    udp_open,
    udp_read,
    udp_write,
    udp_safe,
    udp_close,
};
