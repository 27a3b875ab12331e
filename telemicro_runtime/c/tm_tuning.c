/* Safe online tuning (tm_tuning.h): packet codec, receiver checks, and the receiver thread.
 * HMAC-SHA256 and the constant-time comparison are OpenSSL's (link with -lcrypto). */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L
#endif
#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include <openssl/crypto.h>
#include <openssl/evp.h>
#include <openssl/hmac.h>
#include <openssl/rand.h>

#include "tm_packet.h" /* little-endian helpers */
#include "tm_tuning.h"

static const uint8_t magic[4] = TM_TUNE_MAGIC_BYTES;
static const char *const reason_names[TM_TUNE_N_REASONS] = TM_TUNE_REASON_NAMES;

const char *tm_tune_reason_name(tm_tune_reason r)
{
    return (unsigned)r < TM_TUNE_N_REASONS ? reason_names[r] : "unknown reason";
}

static void mac(const uint8_t *key, size_t keylen, const uint8_t *buf, uint8_t out[32])
{
    unsigned int len = 32;
    HMAC(EVP_sha256(), key, (int)keylen, buf, TM_TUNE_MAC_OFF, out, &len);
}

void tm_tune_encode(const tm_tune_msg *m, const uint8_t *key, size_t keylen, uint8_t buf[TM_TUNE_SIZE])
{
    memset(buf, 0, TM_TUNE_SIZE);
    memcpy(buf, magic, 4);
    buf[4] = TM_TUNE_VERSION;
    buf[5] = m->type;
    tm_put_u16(buf + 6, m->n);
    tm_put_u64(buf + 8, m->seq);
    tm_put_u64(buf + 16, m->cycle);
    tm_put_u64(buf + 24, m->session);
    memcpy(buf + TM_TUNE_SHA_OFF, m->design_sha256, 32);
    if (m->type == TM_TUNE_REPLY) {
        size_t n = strnlen(m->text, sizeof m->text - 1);
        memcpy(buf + TM_TUNE_ENTRIES_OFF, m->text, n);
    } else if (m->type == TM_TUNE_UPDATE) {
        for (int i = 0; i < m->n && i < TM_TUNE_MAX; i++) {
            tm_put_u32(buf + TM_TUNE_ENTRIES_OFF + TM_TUNE_ENTRY_SIZE * i, m->index[i]);
            tm_put_f64(buf + TM_TUNE_ENTRIES_OFF + TM_TUNE_ENTRY_SIZE * i + 8, m->value[i]);
        }
    }
    if (m->type != TM_TUNE_SESSION)
        mac(key, keylen, buf, buf + TM_TUNE_MAC_OFF);
}

tm_tune_reason tm_tune_decode(const uint8_t *buf, size_t len, const uint8_t *key, size_t keylen, tm_tune_msg *m)
{
    if (buf == NULL || len < TM_TUNE_SIZE)
        return TM_TUNE_SHORT;
    if (len > TM_TUNE_SIZE)
        return TM_TUNE_LONG;
    if (memcmp(buf, magic, 4) != 0)
        return TM_TUNE_MAGIC;
    if (buf[4] != TM_TUNE_VERSION)
        return TM_TUNE_BAD_VERSION;
    int type = buf[5];
    if (type != TM_TUNE_UPDATE && type != TM_TUNE_REPLY && type != TM_TUNE_SESSION)
        return TM_TUNE_TYPE;
    uint16_t n = tm_get_u16(buf + 6);
    if (type == TM_TUNE_UPDATE && (n < 1 || n > TM_TUNE_MAX))
        return TM_TUNE_BAD_N;
    if (type == TM_TUNE_SESSION) {
        for (int i = 6; i < TM_TUNE_SIZE; i++) /* a session request is all zeros after the type */
            if (buf[i] != 0)
                return TM_TUNE_RESERVED;
    } else if (type == TM_TUNE_UPDATE) {
        for (int i = 0; i < TM_TUNE_MAX; i++) {
            if (tm_get_u32(buf + TM_TUNE_ENTRIES_OFF + TM_TUNE_ENTRY_SIZE * i + 4) != 0)
                return TM_TUNE_RESERVED;
            if (i >= n && (tm_get_u32(buf + TM_TUNE_ENTRIES_OFF + TM_TUNE_ENTRY_SIZE * i) != 0 || tm_get_u64(buf + TM_TUNE_ENTRIES_OFF + TM_TUNE_ENTRY_SIZE * i + 8) != 0))
                return TM_TUNE_RESERVED;
        }
    }
    if (type != TM_TUNE_SESSION) {
        uint8_t want[32];
        mac(key, keylen, buf, want);
        if (CRYPTO_memcmp(want, buf + TM_TUNE_MAC_OFF, 32) != 0)
            return TM_TUNE_MAC;
    }
    memset(m, 0, sizeof *m);
    m->type = (uint8_t)type;
    m->n = n;
    m->seq = tm_get_u64(buf + 8);
    m->cycle = tm_get_u64(buf + 16);
    m->session = tm_get_u64(buf + 24);
    memcpy(m->design_sha256, buf + TM_TUNE_SHA_OFF, 32);
    if (type == TM_TUNE_UPDATE) {
        for (int i = 0; i < n; i++) {
            m->index[i] = tm_get_u32(buf + TM_TUNE_ENTRIES_OFF + TM_TUNE_ENTRY_SIZE * i);
            m->value[i] = tm_get_f64(buf + TM_TUNE_ENTRIES_OFF + TM_TUNE_ENTRY_SIZE * i + 8);
        }
    } else if (type == TM_TUNE_REPLY) {
        memcpy(m->text, buf + TM_TUNE_ENTRIES_OFF, sizeof m->text - 1);
        m->text[sizeof m->text - 1] = 0;
    }
    return TM_TUNE_OK;
}

tm_tune_reason tm_tune_validate(const tm_tune_msg *m, uint64_t session, uint64_t last_seq, int n_par,
                                const double *current, const double *box_min, const double *box_max, double *next,
                                char *why, size_t whylen)
{
    if (m->type != TM_TUNE_UPDATE) {
        snprintf(why, whylen, "not an update (type %u)", (unsigned)m->type);
        return TM_TUNE_TYPE;
    }
    if (m->session != session) {
        snprintf(why, whylen, "session %016llx is not this run's (%016llx): ask for the session first",
                 (unsigned long long)m->session, (unsigned long long)session);
        return TM_TUNE_SESSION_ID;
    }
    if (m->seq <= last_seq) {
        snprintf(why, whylen, "seq %llu is not above the last accepted %llu (replay)", (unsigned long long)m->seq,
                 (unsigned long long)last_seq);
        return TM_TUNE_REPLAY;
    }
    memcpy(next, current, sizeof(double) * (size_t)n_par);
    for (int i = 0; i < m->n; i++) {
        uint32_t k = m->index[i];
        if (k >= (uint32_t)n_par) {
            snprintf(why, whylen, "entry %d: index %u outside the %d parameters", i, k, n_par);
            return TM_TUNE_INDEX;
        }
        for (int j = 0; j < i; j++)
            if (m->index[j] == k) {
                snprintf(why, whylen, "entry %d: index %u given twice", i, k);
                return TM_TUNE_INDEX;
            }
        double v = m->value[i];
        if (!isfinite(v)) {
            snprintf(why, whylen, "entry %d: par[%u] = %g is not finite", i, k, v);
            return TM_TUNE_NONFINITE;
        }
        if ((box_min != NULL && v < box_min[k]) || (box_max != NULL && v > box_max[k])) {
            snprintf(why, whylen, "entry %d: par[%u] = %.17g outside [%.17g, %.17g]", i, k, v,
                     box_min ? box_min[k] : -INFINITY, box_max ? box_max[k] : INFINITY);
            return TM_TUNE_BOX;
        }
        next[k] = v;
    }
    why[0] = 0;
    return TM_TUNE_OK;
}

/* ---- the receiver ---- */

typedef struct {
    long long cycle;
    uint64_t seq;
    int index;
    double old, value, energy;
} tm_tune_change;

struct tm_tuning {
    int fd;
    int port;
    uint8_t key[256];
    size_t keylen;
    int n_par;
    double *shadow;   /* the parameters the loop runs (as far as the thread knows) */
    double *pending;  /* handed to the loop */
    double *box_min, *box_max;
    uint64_t session;
    uint64_t last_seq;
    int apply_timeout_ms;
    uint8_t design[32];
    int have_design;
    const char *const *names;
    int (*admit)(void *, const double *, const double *, double *, char *, size_t);
    void *admit_ctx;
    double pending_energy;         /* written by the loop before it reports taken (2) */
    char refused[200];             /* written by the loop before it reports refused (4) */
    tm_tune_change *changes;       /* TM_TUNE_RECORD_MAX */
    unsigned long long n_changes;
    _Atomic int slot;              /* 0 empty, 1 pending (thread -> loop), 3 being claimed, 2 taken, 4 refused */
    _Atomic long long taken_cycle;
    _Atomic int stop;
    pthread_t thread;
    int started;
    unsigned long long applied;
    long long last_applied_cycle;
    unsigned long long count[TM_TUNE_N_REASONS];
};

static void stop_thread(tm_tuning *t);

static void reply(tm_tuning *t, const struct sockaddr_in *to, uint64_t seq, tm_tune_reason status, long long cycle,
                  const char *text)
{
    tm_tune_msg r;
    memset(&r, 0, sizeof r);
    r.type = TM_TUNE_REPLY;
    r.n = (uint16_t)status;
    r.seq = seq;
    r.cycle = cycle > 0 ? (uint64_t)cycle : 0;
    r.session = t->session;
    memcpy(r.design_sha256, t->design, 32);
    snprintf(r.text, sizeof r.text, "%s", text);
    uint8_t buf[TM_TUNE_SIZE];
    tm_tune_encode(&r, t->key, t->keylen, buf);
    sendto(t->fd, buf, sizeof buf, 0, (const struct sockaddr *)to, sizeof *to);
}

static const char *par_name(const tm_tuning *t, int i, char *buf, size_t len)
{
    if (t->names != NULL && t->names[i] != NULL && t->names[i][0])
        return t->names[i];
    snprintf(buf, len, "par[%d]", i);
    return buf;
}

/* The refusal of a value outside its box, with the parameter's name and what the box means. */
static void name_box(const tm_tuning *t, const tm_tune_msg *m, char *why, size_t len)
{
    for (int i = 0; i < m->n; i++) {
        uint32_t k = m->index[i];
        double v = m->value[i];
        if ((t->box_min != NULL && v < t->box_min[k]) || (t->box_max != NULL && v > t->box_max[k])) {
            char nb[24];
            const char *name = par_name(t, (int)k, nb, sizeof nb);
            if (t->box_min[k] == t->box_max[k])
                snprintf(why, len, "%s = %.9g: %s is not tunable online (fixed at %.9g by the design)", name, v, name,
                         t->box_min[k]);
            else
                snprintf(why, len, "%s = %.9g is outside its admissible box [%.9g, %.9g] (the gate's, at generation)",
                         name, v, t->box_min[k], t->box_max[k]);
            return;
        }
    }
}

static void handle(tm_tuning *t, const uint8_t *buf, size_t len, const struct sockaddr_in *from)
{
    tm_tune_msg m;
    tm_tune_reason r = tm_tune_decode(buf, len, t->key, t->keylen, &m);
    if (r != TM_TUNE_OK) {
        t->count[r]++; /* unauthenticated: counted, never answered */
        return;
    }
    if (m.type == TM_TUNE_SESSION) {
        t->count[TM_TUNE_OK]++;
        reply(t, from, 0, TM_TUNE_OK, 0, "session");
        return;
    }
    if (m.type != TM_TUNE_UPDATE) {
        t->count[TM_TUNE_TYPE]++;
        return;
    }
    char why[200];
    if (t->have_design && memcmp(m.design_sha256, t->design, 32) != 0) {
        r = TM_TUNE_DESIGN;
        snprintf(why, sizeof why, "the update was computed from design %02x%02x%02x%02x..., this loop runs "
                 "%02x%02x%02x%02x...: tune with the design the loop was generated from", m.design_sha256[0],
                 m.design_sha256[1], m.design_sha256[2], m.design_sha256[3], t->design[0], t->design[1], t->design[2],
                 t->design[3]);
    } else {
        r = tm_tune_validate(&m, t->session, t->last_seq, t->n_par, t->shadow, t->box_min, t->box_max, t->pending, why,
                             sizeof why);
        if (r == TM_TUNE_BOX)
            name_box(t, &m, why, sizeof why);
    }
    if (r != TM_TUNE_OK) {
        t->count[r]++;
        char text[512]; /* why (200) + the longest reason name, with room */
        snprintf(text, sizeof text, "rejected (%s): %s; the running gains are unchanged", tm_tune_reason_name(r), why);
        reply(t, from, m.seq, r, 0, text);
        return;
    }
    t->last_seq = m.seq; /* a seq is used once, applied or not */
    atomic_store_explicit(&t->slot, 1, memory_order_release);
    struct timespec step = {0, 200000};
    for (int waited = 0; waited < t->apply_timeout_ms * 5; waited++) {
        int sl = atomic_load_explicit(&t->slot, memory_order_acquire);
        if (sl == 2 || sl == 4)
            break;
        nanosleep(&step, NULL);
    }
    int expect = 1;
    if (atomic_compare_exchange_strong(&t->slot, &expect, 0)) { /* the loop never claimed it */
        t->count[TM_TUNE_BUSY]++;
        reply(t, from, m.seq, TM_TUNE_BUSY, 0, "rejected (loop busy): the loop did not reach a cycle boundary in time; "
                                               "the running gains are unchanged");
        return;
    }
    int sl;
    while ((sl = atomic_load_explicit(&t->slot, memory_order_acquire)) != 2 && sl != 4) /* claimed (3): ns */
        nanosleep(&step, NULL);
    long long cyc = atomic_load(&t->taken_cycle);
    if (sl == 4) { /* the loop refused it at its current state */
        t->count[TM_TUNE_ENERGY]++;
        char text[320];
        snprintf(text, sizeof text, "rejected (adds energy): at cycle %lld %s; the running gains are unchanged", cyc,
                 t->refused);
        atomic_store(&t->slot, 0);
        reply(t, from, m.seq, TM_TUNE_ENERGY, cyc, text);
        return;
    }
    unsigned changed = 0;
    for (int i = 0; i < t->n_par; i++) {
        if (t->pending[i] == t->shadow[i])
            continue;
        changed++;
        if (t->n_changes < TM_TUNE_RECORD_MAX)
            t->changes[t->n_changes] = (tm_tune_change){cyc, m.seq, i, t->shadow[i], t->pending[i], t->pending_energy};
        t->n_changes++;
    }
    memcpy(t->shadow, t->pending, sizeof(double) * (size_t)t->n_par);
    t->applied++;
    t->last_applied_cycle = cyc;
    t->count[TM_TUNE_OK]++;
    char text[160];
    snprintf(text, sizeof text, "applied %u entries (%u changed) at cycle %lld", (unsigned)m.n, changed, cyc);
    atomic_store(&t->slot, 0);
    reply(t, from, m.seq, TM_TUNE_OK, cyc, text);
}

static void *receiver(void *arg)
{
    tm_tuning *t = arg;
    while (!atomic_load(&t->stop)) {
        fd_set fds;
        FD_ZERO(&fds);
        FD_SET(t->fd, &fds);
        struct timeval tv = {0, 50000};
        if (select(t->fd + 1, &fds, NULL, NULL, &tv) <= 0)
            continue;
        uint8_t buf[TM_TUNE_SIZE + 64];
        struct sockaddr_in from;
        socklen_t fl = sizeof from;
        ssize_t n = recvfrom(t->fd, buf, sizeof buf, MSG_TRUNC, (struct sockaddr *)&from, &fl);
        if (n >= 0)
            handle(t, buf, (size_t)n, &from);
    }
    return NULL;
}

int tm_tuning_poll(tm_tuning *t, double *par, long long cycle)
{
    if (t == NULL || atomic_load_explicit(&t->slot, memory_order_relaxed) != 1)
        return 0;
    int pending = 1; /* claim it (3), so that the receiver's timeout cannot withdraw it mid-copy */
    if (!atomic_compare_exchange_strong_explicit(&t->slot, &pending, 3, memory_order_acquire, memory_order_relaxed))
        return 0;
    atomic_store(&t->taken_cycle, cycle);
    double energy = 0.0;
    if (t->admit != NULL && t->admit(t->admit_ctx, par, t->pending, &energy, t->refused, sizeof t->refused) != 0) {
        atomic_store_explicit(&t->slot, 4, memory_order_release);
        return 0;
    }
    t->pending_energy = energy;
    memcpy(par, t->pending, sizeof(double) * (size_t)t->n_par);
    atomic_store_explicit(&t->slot, 2, memory_order_release);
    return 1;
}

tm_tuning *tm_tuning_open(const tm_tuning_config *cfg, char *err, size_t errlen)
{
    if (cfg->keylen < TM_TUNE_MIN_KEY || cfg->keylen > 256) {
        snprintf(err, errlen, "tuning: the key has %zu bytes: use %d to 256 random bytes (e.g. `openssl rand -hex 32`)",
                 cfg->keylen, TM_TUNE_MIN_KEY);
        return NULL;
    }
    if (cfg->n_par < 1) {
        snprintf(err, errlen, "tuning: the controller has no parameters to tune");
        return NULL;
    }
    tm_tuning *t = calloc(1, sizeof *t);
    if (t == NULL) {
        snprintf(err, errlen, "tuning: out of memory");
        return NULL;
    }
    t->fd = -1;
    size_t bytes = sizeof(double) * (size_t)cfg->n_par;
    t->shadow = malloc(bytes);
    t->pending = malloc(bytes);
    if (cfg->box_min)
        t->box_min = malloc(bytes);
    if (cfg->box_max)
        t->box_max = malloc(bytes);
    if (!t->shadow || !t->pending || (cfg->box_min && !t->box_min) || (cfg->box_max && !t->box_max)) {
        snprintf(err, errlen, "tuning: out of memory");
        tm_tuning_close(t);
        return NULL;
    }
    memcpy(t->shadow, cfg->par0, bytes);
    if (cfg->box_min)
        memcpy(t->box_min, cfg->box_min, bytes);
    if (cfg->box_max)
        memcpy(t->box_max, cfg->box_max, bytes);
    memcpy(t->key, cfg->key, cfg->keylen);
    t->keylen = cfg->keylen;
    t->n_par = cfg->n_par;
    t->apply_timeout_ms = cfg->apply_timeout_ms > 0 ? cfg->apply_timeout_ms : 200;
    if (cfg->design_sha256 != NULL) {
        memcpy(t->design, cfg->design_sha256, 32);
        t->have_design = 1;
    }
    t->names = cfg->names;
    t->admit = cfg->admit;
    t->admit_ctx = cfg->admit_ctx;
    t->changes = calloc(TM_TUNE_RECORD_MAX, sizeof *t->changes);
    if (t->changes == NULL) {
        snprintf(err, errlen, "tuning: out of memory");
        tm_tuning_close(t);
        return NULL;
    }
    if (RAND_bytes((unsigned char *)&t->session, sizeof t->session) != 1 || t->session == 0) {
        snprintf(err, errlen, "tuning: no random session id from OpenSSL");
        tm_tuning_close(t);
        return NULL;
    }
    const char *addr = cfg->bind_addr ? cfg->bind_addr : "127.0.0.1";
    struct sockaddr_in local = {0};
    local.sin_family = AF_INET;
    local.sin_port = htons((uint16_t)cfg->port);
    t->fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (t->fd < 0 || inet_pton(AF_INET, addr, &local.sin_addr) != 1 ||
        bind(t->fd, (struct sockaddr *)&local, sizeof local) != 0) {
        snprintf(err, errlen, "tuning: cannot listen on %s:%d: %s", addr, cfg->port,
                 errno ? strerror(errno) : "not a numeric IPv4 address");
        tm_tuning_close(t);
        return NULL;
    }
    socklen_t sl = sizeof local;
    getsockname(t->fd, (struct sockaddr *)&local, &sl);
    t->port = ntohs(local.sin_port);
    t->last_applied_cycle = -1;
    if (pthread_create(&t->thread, NULL, receiver, t) != 0) {
        snprintf(err, errlen, "tuning: cannot start the receiver thread");
        tm_tuning_close(t);
        return NULL;
    }
    t->started = 1;
    return t;
}

int tm_tuning_port(const tm_tuning *t)
{
    return t->port;
}

uint64_t tm_tuning_session(const tm_tuning *t)
{
    return t->session;
}

static void stop_thread(tm_tuning *t)
{
    if (t->started) {
        atomic_store(&t->stop, 1);
        pthread_join(t->thread, NULL);
        t->started = 0;
    }
}

void tm_tuning_json(FILE *f, tm_tuning *t)
{
    if (t == NULL) {
        fputs("null", f);
        return;
    }
    stop_thread(t); /* the counters are final from here on */
    fprintf(f, "{\"port\": %d, \"session\": \"%016llx\", \"applied\": %llu, \"last_applied_cycle\": %lld, \"rejected\": {",
            t->port, (unsigned long long)t->session, t->applied, t->last_applied_cycle);
    for (int r = 1; r < TM_TUNE_N_REASONS; r++)
        fprintf(f, "%s\"%s\": %llu", r > 1 ? ", " : "", tm_tune_reason_name((tm_tune_reason)r), t->count[r]);
    fprintf(f, "}, \"changes_total\": %llu, \"changes\": [", t->n_changes);
    for (unsigned long long i = 0; i < t->n_changes && i < TM_TUNE_RECORD_MAX; i++) {
        const tm_tune_change *c = &t->changes[i];
        char nb[24];
        fprintf(f, "%s{\"cycle\": %lld, \"seq\": %llu, \"name\": \"%s\", \"old\": %.17g, \"new\": %.17g, "
                   "\"energy_J\": %.17g}",
                i ? ", " : "", c->cycle, (unsigned long long)c->seq, par_name(t, c->index, nb, sizeof nb), c->old,
                c->value, isfinite(c->energy) ? c->energy : 0.0);
    }
    fputs("]}", f);
}

void tm_tuning_close(tm_tuning *t)
{
    if (t == NULL)
        return;
    stop_thread(t);
    if (t->fd >= 0)
        close(t->fd);
    OPENSSL_cleanse(t->key, sizeof t->key);
    free(t->shadow);
    free(t->pending);
    free(t->box_min);
    free(t->box_max);
    free(t->changes);
    free(t);
}

int tm_tuning_read_key(const char *path, uint8_t *key, size_t cap, char *err, size_t errlen)
{
    char why[400];
    int n = tm_key_read(path, key, cap, why, sizeof why);
    if (n < 0)
        snprintf(err, errlen, "tuning: %s", why);
    return n;
}

tm_tuning *tm_tuning_start(const tm_tuning_config *base, int allow_remote, const char *key_file, char *err,
                           size_t errlen)
{
    struct in_addr a;
    const char *bind_addr = base->bind_addr;
    if (bind_addr != NULL && inet_pton(AF_INET, bind_addr, &a) == 1 && (ntohl(a.s_addr) >> 24) != 127 &&
        !allow_remote) {
        snprintf(err, errlen, "tuning: --tune-bind %s is not a loopback address: gain updates would be accepted from "
                 "the network; pass --tune-allow-remote ([runtime] tuning_allow_remote = true) if that is meant",
                 bind_addr);
        return NULL;
    }
    if (key_file == NULL) {
        snprintf(err, errlen, "--tune-port needs --tune-key-file FILE (the design's [runtime] tuning_key_file)");
        return NULL;
    }
    uint8_t key[256];
    int kl = tm_tuning_read_key(key_file, key, sizeof key, err, errlen);
    if (kl < 0)
        return NULL;
    tm_tuning_config cfg = *base;
    cfg.key = key;
    cfg.keylen = (size_t)kl;
    tm_tuning *t = tm_tuning_open(&cfg, err, errlen);
    OPENSSL_cleanse(key, sizeof key);
    return t;
}
