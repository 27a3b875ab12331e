"""Hostile input: a seeded random generator drives every packet parser with more than 1e6
datagrams under AddressSanitizer and UndefinedBehaviorSanitizer (gcc), mutating valid packets as
well as sending random bytes.

Parsers: the rig packet (tm_pkt_decode, both types), the tuning packet (tm_tune_decode +
tm_tune_validate), and the udp rig's stateful receive path (tm_rig_udp.c's read over a real
loopback socket, re-opened after every latched fault).  The driver counts outcomes; the test
asserts that nothing crashed or was reported, and that nothing forged was accepted.
"""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from telemicro_runtime.contract_c import write_contract_header

C = Path(__file__).resolve().parents[1] / "telemicro_runtime" / "c"

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

DESIGN_STUB = """/* test stub of the generated design header: the rig code needs no design numbers */
#ifndef TM_DESIGN_H
#define TM_DESIGN_H
#endif
"""

DRIVER = r"""
#include <arpa/inet.h>
#include <math.h>
#include <netinet/in.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "tm_packet.h"
#include "tm_rig.h"
#include "tm_tuning.h"

const char *const tm_meas_names[TM_N_MEAS] = TM_MEAS_NAMES;
extern const tm_rig_ops tm_rig_udp_ops;

static unsigned long long rng = 0x9E3779B97F4A7C15ull;
static uint64_t next(void) /* xorshift64*, seeded: the run is reproducible */
{
    rng ^= rng >> 12;
    rng ^= rng << 25;
    rng ^= rng >> 27;
    return rng * 2685821657736338717ull;
}
static double rnd_double(void)
{
    switch (next() % 6) {
    case 0: return NAN;
    case 1: return INFINITY;
    case 2: { uint64_t u = next(); double d; memcpy(&d, &u, 8); return d; }
    default: return ((double)(next() % 2000001) - 1e6) * 1e-3;
    }
}
static void random_pkt(tm_pkt *p)
{
    memset(p, 0, sizeof *p);
    p->type = next() % 2 ? TM_PKT_SENSOR : TM_PKT_COMMAND;
    p->flags = p->type == TM_PKT_COMMAND ? (uint16_t)(next() % 8) : 0;
    p->seq = next() % 4 ? next() % 1000 : next();
    p->time_ns = next();
    p->ack = next() % 1000;
    for (int i = 0; i < 4; i++)
        p->value[i] = rnd_double();
}
static int same(const tm_pkt *a, const tm_pkt *b)
{
    return a->type == b->type && a->flags == b->flags && a->seq == b->seq && a->time_ns == b->time_ns &&
           a->ack == b->ack && memcmp(a->value, b->value, sizeof a->value) == 0;
}

static uint64_t seq = 0;
static void *answer_hello(void *arg)
{
    int me = *(int *)arg;
    uint8_t in[256], out[TM_PKT_SIZE];
    struct sockaddr_in peer;
    socklen_t pl = sizeof peer;
    if (recvfrom(me, in, sizeof in, 0, (struct sockaddr *)&peer, &pl) > 0) {
        tm_pkt hello = {TM_PKT_SENSOR, 0, ++seq, 0, 1, {0, 0, 0, 0}};
        tm_pkt_encode(&hello, out);
        sendto(me, out, TM_PKT_SIZE, 0, (struct sockaddr *)&peer, pl);
    }
    return NULL;
}

int main(int argc, char **argv)
{
    if (argc != 4) {
        fprintf(stderr, "usage: fuzz N_RIG N_TUNE N_UDP\n");
        return 2;
    }
    long n_rig = atol(argv[1]), n_tune = atol(argv[2]), n_udp = atol(argv[3]);
    uint8_t buf[2048];
    tm_pkt_stats st = {{0}};
    unsigned long long roundtrip_bad = 0, flip_accepted = 0, fixed_accepted = 0;
    /* ---- rig packets: 1/4 valid round trip, 1/4 1..3 bit flips, 1/4 header mutation with the
     * crc recomputed, 1/4 random bytes of random length ---- */
    for (long i = 0; i < n_rig; i++) {
        tm_pkt p, q;
        random_pkt(&p);
        tm_pkt_encode(&p, buf);
        size_t len = TM_PKT_SIZE;
        int mode = (int)(i % 4);
        if (mode == 1) {
            int flips = 1 + (int)(next() % 3);
            uint8_t orig[TM_PKT_SIZE];
            memcpy(orig, buf, sizeof orig);
            for (int k = 0; k < flips; k++)
                buf[next() % TM_PKT_SIZE] ^= (uint8_t)(1u << (next() % 8));
            int changed = memcmp(orig, buf, sizeof orig) != 0;
            if (tm_pkt_decode(buf, len, 0, &q, &st) == TM_PKT_OK && changed)
                flip_accepted++; /* crc32 detects every 1..3 bit error in 72 bytes */
            continue;
        } else if (mode == 2) {
            buf[next() % 8] = (uint8_t)next(); /* magic, version, type, flags */
            if (next() % 2)
                buf[64 + next() % 4] = (uint8_t)(next() | 1);
            tm_put_u32(buf + 68, tm_pkt_crc(buf));
            if (tm_pkt_decode(buf, len, 0, &q, &st) == TM_PKT_OK) {
                fixed_accepted++; /* acceptable only if still a well-formed packet */
                if (memcmp(buf, "TMRP", 4) || buf[4] != 1 || (buf[5] != 1 && buf[5] != 2) || tm_get_u32(buf + 64))
                    roundtrip_bad++;
            }
            continue;
        } else if (mode == 3) {
            len = next() % 200;
            for (size_t k = 0; k < len; k++)
                buf[k] = (uint8_t)next();
            if (next() % 2 && len >= 4)
                memcpy(buf, "TMRP", 4);
            tm_pkt_decode(buf, len, (int)(next() % 3), &q, &st);
            continue;
        }
        if (tm_pkt_decode(buf, len, 0, &q, &st) != TM_PKT_OK || !same(&p, &q))
            roundtrip_bad++;
    }
    /* ---- tuning packets ---- */
    const uint8_t key[32] = "0123456789abcdef0123456789abcdef";
    unsigned long long tune_count[TM_TUNE_N_REASONS] = {0}, forged_accepted = 0, valid_rejected = 0, val_count[TM_TUNE_N_REASONS] = {0};
    double cur[8] = {1, 2, 3, 4, 5, 6, 7, 8}, nxt[8], lo[8], hi[8];
    for (int k = 0; k < 8; k++) {
        lo[k] = -100;
        hi[k] = 100;
    }
    uint64_t last_seq = 0;
    for (long i = 0; i < n_tune; i++) {
        tm_tune_msg m, d;
        memset(&m, 0, sizeof m);
        m.type = (uint8_t)(next() % 4 ? TM_TUNE_UPDATE : 1 + next() % 3);
        m.n = (uint16_t)(1 + next() % 40);
        m.seq = next() % 3 ? last_seq + 1 + next() % 3 : next() % 1000;
        m.session = next() % 4 ? 77 : next();
        for (int k = 0; k < TM_TUNE_MAX; k++) {
            m.index[k] = (uint32_t)(next() % 10);
            m.value[k] = rnd_double();
        }
        snprintf(m.text, sizeof m.text, "fuzz %ld", i);
        if (m.type == TM_TUNE_UPDATE && m.n > TM_TUNE_MAX)
            m.n = TM_TUNE_MAX;
        tm_tune_encode(&m, key, sizeof key, buf);
        size_t len = TM_TUNE_SIZE;
        int mode = (int)(i % 4), mutated = 0;
        if (mode == 1) { /* bytes changed after signing: a forgery */
            uint8_t orig[TM_TUNE_SIZE];
            memcpy(orig, buf, sizeof orig);
            int k = 1 + (int)(next() % 4);
            while (k--)
                buf[next() % TM_TUNE_SIZE] ^= (uint8_t)(1u << (next() % 8));
            mutated = memcmp(orig, buf, sizeof orig) != 0;
        } else if (mode == 2) {
            len = next() % 2 ? next() % TM_TUNE_SIZE : TM_TUNE_SIZE + 1 + next() % 300;
            for (size_t k = TM_TUNE_SIZE; k < len; k++)
                buf[k] = (uint8_t)next();
        } else if (mode == 3) {
            for (size_t k = 0; k < TM_TUNE_SIZE; k++)
                buf[k] = (uint8_t)next();
            if (next() % 2)
                memcpy(buf, "TMTU\x01\x01", 6);
        }
        tm_tune_reason r = tm_tune_decode(buf, len, key, sizeof key, &d);
        tune_count[r]++;
        if (r == TM_TUNE_OK && mutated && m.type != TM_TUNE_SESSION)
            forged_accepted++;
        if (r == TM_TUNE_OK && mode == 3)
            forged_accepted++;
        if (mode == 0 && r != TM_TUNE_OK && m.type != TM_TUNE_SESSION)
            valid_rejected++;
        if (r == TM_TUNE_OK && d.type == TM_TUNE_UPDATE) {
            char why[200];
            tm_tune_reason v = tm_tune_validate(&d, 77, last_seq, 8, cur, lo, hi, nxt, why, sizeof why);
            val_count[v]++;
            if (v == TM_TUNE_OK) {
                last_seq = d.seq;
                memcpy(cur, nxt, sizeof cur);
            }
        }
    }
    /* ---- the udp rig's receive path over loopback ---- */
    int me = socket(AF_INET, SOCK_DGRAM, 0);
    struct sockaddr_in a = {0};
    a.sin_family = AF_INET;
    inet_pton(AF_INET, "127.0.0.1", &a.sin_addr);
    bind(me, (struct sockaddr *)&a, sizeof a);
    socklen_t al = sizeof a;
    getsockname(me, (struct sockaddr *)&a, &al);
    char portopt[32];
    snprintf(portopt, sizeof portopt, "port=%d", ntohs(a.sin_port));
    char *opts[] = {portopt, "wait_us=0", "connect_ms=2000", "stuck=5"};
    unsigned long long udp_sent = 0, udp_faults = 0, udp_reads = 0, udp_opens = 0;
    while ((long)udp_sent < n_udp) {
        tm_rig rig = {&tm_rig_udp_ops, NULL, 1e-4, {0, 0}};
        /* open() sends a hello and blocks until it is answered: a thread answers it */
        pthread_t th;
        pthread_create(&th, NULL, answer_hello, &me);
        char err[256];
        int ok = rig.ops->open(&rig, 4, opts, err, sizeof err) == 0;
        pthread_join(th, NULL);
        udp_opens++;
        if (!ok) {
            fprintf(stderr, "open failed: %s\n", err);
            return 1;
        }
        uint8_t in[256];
        struct sockaddr_in rigaddr;
        socklen_t rl = sizeof rigaddr;
        /* learn the rig's address from its SAFE command after open */
        rig.ops->safe(&rig);
        ssize_t n = recvfrom(me, in, sizeof in, 0, (struct sockaddr *)&rigaddr, &rl);
        (void)n;
        for (;;) {
            int burst = 1 + (int)(next() % 4);
            for (int b = 0; b < burst; b++) {
                tm_pkt p;
                random_pkt(&p);
                p.type = TM_PKT_SENSOR;
                p.flags = 0;
                p.seq = next() % 8 ? seq + 1 : seq + next() % 5 - 2;
                if (p.seq == seq + 1)
                    seq++;
                p.ack = next() % 16;
                for (int k = 0; k < 4 && next() % 2; k++)
                    p.value[k] = 0.5; /* runs of equal values for the stuck check */
                tm_pkt_encode(&p, buf);
                size_t len = TM_PKT_SIZE;
                if (next() % 10 == 0)
                    buf[next() % TM_PKT_SIZE] ^= 0x10;
                if (next() % 20 == 0)
                    len = next() % 150;
                sendto(me, buf, len, 0, (struct sockaddr *)&rigaddr, rl);
                udp_sent++;
            }
            tm_sample s;
            udp_reads++;
            int r = rig.ops->read(&rig, &s, err, sizeof err);
            if (r == 0) {
                double v[2] = {0.1, 0.2};
                rig.ops->write(&rig, v, err, sizeof err);
            }
            /* drain what the rig sent us */
            while (recv(me, in, sizeof in, MSG_DONTWAIT) > 0)
                ;
            if (r != 0) {
                udp_faults++;
                break;
            }
            if ((long)udp_sent >= n_udp)
                break;
        }
        rig.ops->safe(&rig);
        rig.ops->close(&rig);
        while (recv(me, in, sizeof in, MSG_DONTWAIT) > 0)
            ;
    }
    printf("{\"rig\": %ld, \"tune\": %ld, \"udp_sent\": %llu, \"roundtrip_bad\": %llu, \"flip_accepted\": %llu, "
           "\"fixed_accepted\": %llu, \"forged_accepted\": %llu, \"valid_rejected\": %llu, \"udp_faults\": %llu, "
           "\"udp_reads\": %llu, \"udp_opens\": %llu, \"rig_reasons\": {",
           n_rig, n_tune, udp_sent, roundtrip_bad, flip_accepted, fixed_accepted, forged_accepted, valid_rejected,
           udp_faults, udp_reads, udp_opens);
    for (int r = 0; r < TM_PKT_N_REASONS; r++)
        printf("%s\"%s\": %llu", r ? ", " : "", tm_pkt_reason_name((tm_pkt_reason)r), st.count[r]);
    printf("}, \"tune_reasons\": {");
    for (int r = 0; r < TM_TUNE_N_REASONS; r++)
        printf("%s\"%s\": %llu", r ? ", " : "", tm_tune_reason_name((tm_tune_reason)r), tune_count[r]);
    printf("}, \"validate_reasons\": {");
    for (int r = 0; r < TM_TUNE_N_REASONS; r++)
        printf("%s\"%s\": %llu", r ? ", " : "", tm_tune_reason_name((tm_tune_reason)r), val_count[r]);
    printf("}}\n");
    return 0;
}
"""


@pytest.fixture(scope="module")
def fuzzer(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    (d / "tm_design.h").write_text(DESIGN_STUB)
    write_contract_header(d)
    (d / "fuzz.c").write_text(DRIVER)
    exe = d / "fuzz"
    cmd = ["gcc", "-std=c11", "-D_GNU_SOURCE", "-O1", "-g", "-fsanitize=address,undefined",
           "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-Wall", "-Wextra", "-Werror",
           f"-I{d}", f"-I{C}", str(d / "fuzz.c"), str(C / "tm_packet.c"), str(C / "tm_packet_auth.c"),
           str(C / "tm_tuning.c"), str(C / "tm_rig_udp.c"), "-o", str(exe), "-lz", "-lcrypto", "-lm", "-lpthread"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return exe


def test_parsers_survive_a_million_hostile_packets_under_asan_ubsan(fuzzer):
    env = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=1", "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1",
           "PATH": "/usr/bin:/bin"}
    n_rig, n_tune, n_udp = 700_000, 280_000, 40_000
    proc = subprocess.run([str(fuzzer), str(n_rig), str(n_tune), str(n_udp)], capture_output=True, text=True,
                          timeout=120, env=env)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr[-3000:]
    r = json.loads(proc.stdout)
    assert r["rig"] + r["tune"] + r["udp_sent"] >= 1_000_000
    # every datagram got exactly one verdict
    assert sum(r["rig_reasons"].values()) == n_rig
    assert sum(r["tune_reasons"].values()) == n_tune
    # a valid packet decodes to what was encoded, bit for bit (NaN payloads included)
    assert r["roundtrip_bad"] == 0 and r["rig_reasons"]["accepted"] >= n_rig // 4
    # crc32 catches every 1..3 bit error; nothing forged passes the HMAC
    assert r["flip_accepted"] == 0 and r["forged_accepted"] == 0 and r["valid_rejected"] == 0
    # the mutations reached every rejection branch
    for reason in ("short", "oversized", "bad magic", "wrong version", "bad checksum", "wrong type",
                   "undefined flags", "reserved not zero"):
        assert r["rig_reasons"][reason] > 0, reason
    for reason in ("short", "oversized", "bad magic", "wrong type", "bad entry count", "bad signature"):
        assert r["tune_reasons"][reason] > 0, reason
    for reason in ("accepted", "wrong session", "replayed", "bad index", "not finite", "outside box"):
        assert r["validate_reasons"][reason] > 0, reason
    # the udp rig latched on its hostile peer again and again, and was reopened each time
    assert r["udp_faults"] > 1000 and r["udp_opens"] == r["udp_faults"] + (0 if r["udp_faults"] == r["udp_opens"] else 1)
