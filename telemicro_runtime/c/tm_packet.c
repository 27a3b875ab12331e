/* Encoding and validation of the rig I/O packet (layout in tm_packet.h, docs/rig_protocol.md).
 * The checksum is zlib's crc32 (link with -lz): no hand-written CRC. */
#include <string.h>

#include <zlib.h>

#include "tm_packet.h"

#define OFF_MAGIC 0
#define OFF_VERSION 4
#define OFF_TYPE 5
#define OFF_FLAGS 6
#define OFF_SEQ 8
#define OFF_TIME 16
#define OFF_ACK 24
#define OFF_VALUE 32
#define OFF_RESERVED 64
#define OFF_CRC 68

static const uint8_t magic[4] = {'T', 'M', 'R', 'P'};

void tm_put_u16(uint8_t *b, uint16_t v)
{
    b[0] = (uint8_t)v;
    b[1] = (uint8_t)(v >> 8);
}

void tm_put_u32(uint8_t *b, uint32_t v)
{
    for (int i = 0; i < 4; i++)
        b[i] = (uint8_t)(v >> (8 * i));
}

void tm_put_u64(uint8_t *b, uint64_t v)
{
    for (int i = 0; i < 8; i++)
        b[i] = (uint8_t)(v >> (8 * i));
}

void tm_put_f64(uint8_t *b, double v)
{
    uint64_t u;
    memcpy(&u, &v, sizeof u);
    tm_put_u64(b, u);
}

uint16_t tm_get_u16(const uint8_t *b)
{
    return (uint16_t)(b[0] | (b[1] << 8));
}

uint32_t tm_get_u32(const uint8_t *b)
{
    uint32_t v = 0;
    for (int i = 3; i >= 0; i--)
        v = (v << 8) | b[i];
    return v;
}

uint64_t tm_get_u64(const uint8_t *b)
{
    uint64_t v = 0;
    for (int i = 7; i >= 0; i--)
        v = (v << 8) | b[i];
    return v;
}

double tm_get_f64(const uint8_t *b)
{
    uint64_t u = tm_get_u64(b);
    double v;
    memcpy(&v, &u, sizeof v);
    return v;
}

uint32_t tm_pkt_crc(const uint8_t buf[TM_PKT_SIZE])
{
    return (uint32_t)crc32(0L, buf, OFF_CRC);
}

void tm_pkt_encode(const tm_pkt *p, uint8_t buf[TM_PKT_SIZE])
{
    tm_pkt_encode_version(p, TM_PKT_VERSION, buf);
}

void tm_pkt_encode_version(const tm_pkt *p, uint8_t version, uint8_t *buf)
{
    memcpy(buf + OFF_MAGIC, magic, 4);
    buf[OFF_VERSION] = version;
    buf[OFF_TYPE] = p->type;
    tm_put_u16(buf + OFF_FLAGS, p->flags);
    tm_put_u64(buf + OFF_SEQ, p->seq);
    tm_put_u64(buf + OFF_TIME, p->time_ns);
    tm_put_u64(buf + OFF_ACK, p->ack);
    for (int i = 0; i < TM_PKT_N_VALUES; i++)
        tm_put_f64(buf + OFF_VALUE + 8 * i, p->value[i]);
    tm_put_u32(buf + OFF_RESERVED, 0);
    tm_put_u32(buf + OFF_CRC, tm_pkt_crc(buf));
}

tm_pkt_reason tm_pkt_check(const uint8_t *buf, size_t len, int expect_type, uint8_t version, size_t size)
{
    if (len < size)
        return TM_PKT_SHORT;
    if (len > size)
        return TM_PKT_LONG;
    if (memcmp(buf + OFF_MAGIC, magic, 4) != 0)
        return TM_PKT_MAGIC;
    if (buf[OFF_VERSION] != version)
        return TM_PKT_BAD_VERSION;
    if (tm_get_u32(buf + OFF_CRC) != tm_pkt_crc(buf))
        return TM_PKT_CHECKSUM;
    int type = buf[OFF_TYPE];
    if ((type != TM_PKT_SENSOR && type != TM_PKT_COMMAND) || (expect_type != 0 && type != expect_type))
        return TM_PKT_TYPE;
    uint16_t flags = tm_get_u16(buf + OFF_FLAGS);
    uint16_t allowed = type == TM_PKT_COMMAND ? TM_PKT_COMMAND_FLAGS : 0;
    if (flags & ~allowed)
        return TM_PKT_FLAGS;
    if (tm_get_u32(buf + OFF_RESERVED) != 0)
        return TM_PKT_RESERVED;
    return TM_PKT_OK;
}

void tm_pkt_fields(const uint8_t *buf, tm_pkt *p)
{
    p->type = buf[OFF_TYPE];
    p->flags = tm_get_u16(buf + OFF_FLAGS);
    p->seq = tm_get_u64(buf + OFF_SEQ);
    p->time_ns = tm_get_u64(buf + OFF_TIME);
    p->ack = tm_get_u64(buf + OFF_ACK);
    for (int i = 0; i < TM_PKT_N_VALUES; i++)
        p->value[i] = tm_get_f64(buf + OFF_VALUE + 8 * i);
}

tm_pkt_reason tm_pkt_decode(const uint8_t *buf, size_t len, int expect_type, tm_pkt *p, tm_pkt_stats *stats)
{
    tm_pkt_reason r = buf == NULL ? TM_PKT_SHORT : tm_pkt_check(buf, len, expect_type, TM_PKT_VERSION, TM_PKT_SIZE);
    if (stats != NULL)
        stats->count[r]++;
    if (r == TM_PKT_OK)
        tm_pkt_fields(buf, p);
    return r;
}

const char *tm_pkt_reason_name(tm_pkt_reason r)
{
    switch (r) {
    case TM_PKT_OK: return "accepted";
    case TM_PKT_SHORT: return "short";
    case TM_PKT_LONG: return "oversized";
    case TM_PKT_MAGIC: return "bad magic";
    case TM_PKT_BAD_VERSION: return "wrong version";
    case TM_PKT_CHECKSUM: return "bad checksum";
    case TM_PKT_TYPE: return "wrong type";
    case TM_PKT_FLAGS: return "undefined flags";
    case TM_PKT_RESERVED: return "reserved not zero";
    case TM_PKT_UNAUTH: return "unauthenticated";
    case TM_PKT_BAD_TAG: return "bad signature";
    default: return "unknown reason";
    }
}
