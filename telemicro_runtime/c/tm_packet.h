/* The rig I/O packet of the `udp` backend (docs/rig_protocol.md): one fixed-size, versioned,
 * checksummed datagram layout for both directions.
 *
 *   offset size  field      meaning
 *        0    4  magic      "TMRP" (bytes 0x54 0x4D 0x52 0x50)
 *        4    1  version    TM_PKT_VERSION (1)
 *        5    1  type       1 sensor (rig -> loop), 2 command (loop -> rig)
 *        6    2  flags      command: bit 0 SAFE (0 V, do not step), bit 1 HELLO, bit 2 BYE;
 *                           sensor: none (every other bit must be 0)
 *        8    8  seq        sender's sequence number, +1 per packet of this type
 *       16    8  time_ns    sender's time stamp [ns] (rig: plant time; loop: cycle * Ts)
 *       24    8  ack        sensor: seq of the command this sample answers; command: seq of
 *                           the last sensor packet the loop used
 *       32   32  value[4]   IEEE-754 binary64: sensor theta [rad], q2 [m], F1 [N], F2 [N];
 *                           command master [V], slave [V], 0, 0
 *       64    4  reserved   0
 *       68    4  crc32      zlib crc32 (IEEE 802.3 polynomial) of bytes 0..67
 *   = 72 bytes, every integer and double little-endian.
 *
 * Decoding never trusts the datagram: it checks the length first, then magic, version, the
 * checksum, the type, the flags and the reserved word, and returns the first reason that
 * fails (tm_pkt_reason_name names it).  It allocates nothing and reads no byte past len.
 *
 * Authenticated link (version 2, TM_PKT_AUTH_SIZE = 112 bytes, tm_packet_auth.c): bytes 0..71
 * as above with version 2, then
 *       72    8  nonce      HELLO command: the loop's random nonce N_l; the sensor packet that
 *                           answers it: the rig's random nonce N_r; every other packet: 0
 *       80   32  tag        HMAC-SHA256 of bytes 0..79: with the shared key K for the HELLO
 *                           command, with the session key Ks = HMAC-SHA256(K, "TMRP session" ||
 *                           N_l || N_r) (nonces u64 LE) for everything else
 * A fresh Ks per run binds every packet to this session: a packet of another run, a forged
 * one with a valid crc, or a plain version 1 packet is refused ("bad signature",
 * "unauthenticated"); sequence numbers still order packets inside the session.
 */
#ifndef TM_PACKET_H
#define TM_PACKET_H

#include <stddef.h>
#include <stdint.h>

#define TM_PKT_SIZE 72
#define TM_PKT_VERSION 1
#define TM_PKT_N_VALUES 4

enum { TM_PKT_SENSOR = 1, TM_PKT_COMMAND = 2 };
enum { TM_PKT_F_SAFE = 1u, TM_PKT_F_HELLO = 2u, TM_PKT_F_BYE = 4u };
#define TM_PKT_COMMAND_FLAGS (TM_PKT_F_SAFE | TM_PKT_F_HELLO | TM_PKT_F_BYE)

/* Why a datagram was rejected (TM_PKT_OK = accepted). */
typedef enum {
    TM_PKT_OK = 0,
    TM_PKT_SHORT,      /* fewer than TM_PKT_SIZE bytes */
    TM_PKT_LONG,       /* more than TM_PKT_SIZE bytes (oversized) */
    TM_PKT_MAGIC,      /* not "TMRP" */
    TM_PKT_BAD_VERSION,/* version other than TM_PKT_VERSION */
    TM_PKT_CHECKSUM,   /* crc32 mismatch */
    TM_PKT_TYPE,       /* unknown type, or not the type the receiver expects */
    TM_PKT_FLAGS,      /* undefined flag bits set */
    TM_PKT_RESERVED,   /* reserved word not 0 */
    TM_PKT_UNAUTH,     /* a version 1 (plain) packet on an authenticated link */
    TM_PKT_BAD_TAG,    /* HMAC tag does not verify (forged, corrupted, or another session) */
    TM_PKT_N_REASONS
} tm_pkt_reason;

typedef struct {
    uint8_t type;
    uint16_t flags;
    uint64_t seq;
    uint64_t time_ns;
    uint64_t ack;
    double value[TM_PKT_N_VALUES];
} tm_pkt;

/* Reject counters, one per reason (index TM_PKT_OK counts accepted datagrams). */
typedef struct {
    unsigned long long count[TM_PKT_N_REASONS];
} tm_pkt_stats;

/* Writes exactly TM_PKT_SIZE bytes (version TM_PKT_VERSION, crc filled in). */
void tm_pkt_encode(const tm_pkt *p, uint8_t buf[TM_PKT_SIZE]);
/* Validates and decodes len bytes.  expect_type 0 accepts either type.  On TM_PKT_OK *p is
 * filled; otherwise *p is untouched.  stats may be NULL; else the returned reason is counted. */
tm_pkt_reason tm_pkt_decode(const uint8_t *buf, size_t len, int expect_type, tm_pkt *p, tm_pkt_stats *stats);
/* "short", "oversized", "bad magic", "wrong version", "bad checksum", ... */
const char *tm_pkt_reason_name(tm_pkt_reason r);
/* crc32 of bytes 0..67 (what the packet must carry at offset 68). */
uint32_t tm_pkt_crc(const uint8_t buf[TM_PKT_SIZE]);
/* The parts of encode / decode both versions share (tm_packet_auth.c). */
void tm_pkt_encode_version(const tm_pkt *p, uint8_t version, uint8_t *buf);
tm_pkt_reason tm_pkt_check(const uint8_t *buf, size_t len, int expect_type, uint8_t version, size_t size);
void tm_pkt_fields(const uint8_t *buf, tm_pkt *p);

/* ---- authenticated link (tm_packet_auth.c, libcrypto) ---- */
#define TM_PKT_AUTH_VERSION 2
#define TM_PKT_AUTH_SIZE 112
#define TM_PKT_NONCE_OFF 72
#define TM_PKT_TAG_OFF 80
#define TM_KEY_MIN 16
#define TM_KEY_MAX 256

typedef struct tm_pkt_auth tm_pkt_auth;
enum { TM_PKT_KEY_SHARED = 0, TM_PKT_KEY_SESSION = 1 };

/* The link's keys (allocated here, at open); NULL with the reason in err. */
tm_pkt_auth *tm_pkt_auth_new(const uint8_t *key, size_t keylen, char *err, size_t errlen);
void tm_pkt_auth_free(tm_pkt_auth *a);
/* A random 64-bit nonce (OpenSSL's RAND_bytes); 0 only when it fails. */
uint64_t tm_pkt_auth_nonce(void);
/* Derives the session key Ks from both nonces; 0 or -1. */
int tm_pkt_auth_session(tm_pkt_auth *a, uint64_t nonce_loop, uint64_t nonce_rig);
/* Writes TM_PKT_AUTH_SIZE bytes, tagged with the shared or the session key. */
void tm_pkt_encode_auth(tm_pkt_auth *a, int which, const tm_pkt *p, uint64_t nonce, uint8_t *buf);
/* As tm_pkt_decode for version 2, then the tag (constant-time compare); *nonce gets the nonce. */
tm_pkt_reason tm_pkt_decode_auth(tm_pkt_auth *a, int which, const uint8_t *buf, size_t len, int expect_type,
                                 tm_pkt *p, uint64_t *nonce, tm_pkt_stats *stats);
/* The nonce field of a datagram that passed the structural checks of version 2 (0 otherwise). */
uint64_t tm_pkt_peek_nonce(const uint8_t *buf, size_t len);

/* A key file: hex digits (whitespace ignored), TM_KEY_MIN..cap bytes, not readable or writable
 * by group or others (chmod 600).  Returns the key's length, or -1 with the file and the fix. */
int tm_key_read(const char *path, uint8_t *key, size_t cap, char *err, size_t errlen);

/* Little-endian helpers shared with the tuning and telemetry packets. */
void tm_put_u16(uint8_t *b, uint16_t v);
void tm_put_u32(uint8_t *b, uint32_t v);
void tm_put_u64(uint8_t *b, uint64_t v);
void tm_put_f64(uint8_t *b, double v);
uint16_t tm_get_u16(const uint8_t *b);
uint32_t tm_get_u32(const uint8_t *b);
uint64_t tm_get_u64(const uint8_t *b);
double tm_get_f64(const uint8_t *b);

#endif
