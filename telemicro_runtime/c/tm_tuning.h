/* Safe online tuning, C side: authenticated gain updates applied at a cycle boundary.
 *
 * Who guarantees what (docs/rig_protocol.md, "Online tuning"):
 *   - `telemicro_runtime.tuning` (Python) builds the candidate design with the new gains, runs
 *     every check of `telemicro-design check` on it, and only then signs the update with the
 *     design's shared key.  The signature is the gate's certificate: this C side cannot run
 *     the passivity checks, so "passes every check" holds exactly as far as the key is kept
 *     to the gate (a key holder can sign anything).
 *   - This module refuses everything that is not such a certificate: wrong size, magic,
 *     version, type or reserved bits, a bad HMAC-SHA256 (OpenSSL, constant-time compare),
 *     another run's session id, another design than the running one (its design_sha256), a
 *     sequence number not above the last accepted one (replay), an index outside the parameter
 *     vector or given twice, a value that is not finite or outside the admissible box the gate
 *     computed at generation (tm_tune_box_min/max: the entries that are not tunable have equal
 *     bounds), and -- in the loop, at the cycle it would apply -- a change that adds energy to
 *     the controller at its current state (the admit hook: flywheels, springs).  Each refusal is
 *     counted and, for an authenticated request, answered with the reason; the running gains
 *     stay untouched.  Every applied change is recorded (cycle, name, old, new, energy).
 *
 * Threads: a non-real-time thread owns the socket and the crypto; it hands a validated full
 * parameter vector to the loop through a one-slot mailbox.  The loop's hook tm_tuning_poll()
 * makes no system call and allocates nothing: an atomic load, and at most one memcpy of the
 * vector when an update is pending, so the swap happens between two controller steps.
 *
 * Packet (TM_TUNE_SIZE = 864 bytes, little-endian):
 *    0   4 magic "TMTU"      4 1 version (1)      5 1 type (1 update, 2 reply, 3 session request)
 *    6   2 n entries (update) / status (reply)
 *    8   8 seq               16 8 cycle (reply: cycle the update was applied at, else 0)
 *   24   8 session id (the loop's random id of this run; 0 in a session request)
 *   32  32 sha256 of the candidate design file (recorded, not checked)
 *   64 768 entries: 48 x {u32 index, u32 reserved = 0, f64 value}; reply: a NUL-terminated text
 *  832  32 HMAC-SHA256(key, bytes 0..831)  (a session request carries zeros here)
 * 48 entries hold the whole parameter vector of the paper's controller (43), so an update can
 * carry every value and does not depend on which earlier update was applied.
 */
#ifndef TM_TUNING_H
#define TM_TUNING_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

/* TM_TUNE_SIZE, _VERSION, _MAX, _MAC_OFF, _MIN_KEY, the packet types TM_TUNE_UPDATE/_REPLY/_SESSION
 * and the verdicts tm_tune_reason (TM_TUNE_OK .. TM_TUNE_ENERGY: MAC = HMAC does not verify,
 * SESSION_ID = another run's session, REPLAY = seq not above the last accepted, INDEX = outside the
 * parameter vector or repeated, BOX = outside the per-parameter box, BUSY = the loop did not take
 * the update, DESIGN = computed from another design than the running one, ENERGY = it would add
 * energy to the controller at its current state) come from the generated tm_contract.h
 * (telemicro_contract.packets). */
#include "tm_contract.h"

#define TM_TUNE_RECORD_MAX 1024 /* changes recorded per run (the summary); more are counted */

typedef struct {
    uint8_t type;
    uint16_t n;        /* entries (update) or status (reply) */
    uint64_t seq;
    uint64_t cycle;
    uint64_t session;
    uint8_t design_sha256[32];
    uint32_t index[TM_TUNE_MAX];
    double value[TM_TUNE_MAX];
    char text[TM_TUNE_MAX * 16]; /* reply text */
} tm_tune_msg;

const char *tm_tune_reason_name(tm_tune_reason r);
/* Encodes and signs (a session request is not signed). */
void tm_tune_encode(const tm_tune_msg *m, const uint8_t *key, size_t keylen, uint8_t buf[TM_TUNE_SIZE]);
/* Format and signature only (TM_TUNE_OK .. TM_TUNE_MAC); the session, replay, index and value
 * checks need the receiver's state (tm_tune_validate). */
tm_tune_reason tm_tune_decode(const uint8_t *buf, size_t len, const uint8_t *key, size_t keylen, tm_tune_msg *m);
/* The receiver's checks of a decoded update against its state; on TM_TUNE_OK `next` holds the
 * full new parameter vector (current with the entries applied).  box_min/max may be NULL. */
tm_tune_reason tm_tune_validate(const tm_tune_msg *m, uint64_t session, uint64_t last_seq, int n_par,
                                const double *current, const double *box_min, const double *box_max, double *next,
                                char *why, size_t whylen);

typedef struct {
    const char *bind_addr;  /* default "127.0.0.1" */
    int port;               /* 0: any free port (tm_tuning_port tells which) */
    const uint8_t *key;
    size_t keylen;          /* >= TM_TUNE_MIN_KEY */
    int n_par;
    const double *par0;     /* the running parameters at start */
    const double *box_min;  /* optional, n_par each */
    const double *box_max;
    int apply_timeout_ms;   /* how long the thread waits for the loop to take an update (default 200) */
    const uint8_t *design_sha256;   /* 32 bytes: updates must carry it (NULL: not checked) */
    const char *const *names;       /* n_par names, for the record (NULL: par[i]) */
    /* Called by the loop (tm_tuning_poll) with the running and the new vector: 0 admits it
     * (*energy: what it adds [J]), -1 refuses with the reason in why. */
    int (*admit)(void *ctx, const double *par, const double *next, double *energy, char *why, size_t whylen);
    void *admit_ctx;
} tm_tuning_config;

typedef struct tm_tuning tm_tuning;

/* Start-up (allocates, binds, starts the thread).  NULL with the reason in err. */
tm_tuning *tm_tuning_open(const tm_tuning_config *cfg, char *err, size_t errlen);
/* The loop's hook, once per cycle before the controller step: 1 when par was replaced by a
 * validated update (recorded as applied at `cycle`), 0 otherwise.  Real-time safe. */
int tm_tuning_poll(tm_tuning *t, double *par, long long cycle);
int tm_tuning_port(const tm_tuning *t);
uint64_t tm_tuning_session(const tm_tuning *t);
/* {"port", "session", "applied", "last_applied_cycle", "rejected": {reason: count},
 * "changes": [{"cycle", "seq", "name", "old", "new", "energy_J"}]}; stops the receiver first
 * (call it after the loop, before tm_tuning_close). */
void tm_tuning_json(FILE *f, tm_tuning *t);
void tm_tuning_close(tm_tuning *t);
/* The loop's one-call start-up: cfg without its key, which is read from the hex key file
 * (refused when others may read it); binds cfg->bind_addr (NULL: loopback; another address only
 * with allow_remote).  NULL with the reason in err (a missing key file names the design key to
 * set). */
tm_tuning *tm_tuning_start(const tm_tuning_config *cfg, int allow_remote, const char *key_file, char *err,
                           size_t errlen);
/* Reads a hex key file (whitespace ignored) into key; returns its length or -1 with err. */
int tm_tuning_read_key(const char *path, uint8_t *key, size_t cap, char *err, size_t errlen);

#endif
