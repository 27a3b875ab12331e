"""The rig packet (telemicro_runtime/c/tm_packet.[ch], docs/rig_protocol.md): the C encoder
writes the documented layout byte for byte (checked against an independent Python encoder
built from the document: struct + zlib.crc32), and the C decoder names the first defect of
each malformed datagram."""
from __future__ import annotations

import math
import shutil
import struct
import subprocess
import zlib
from pathlib import Path

import pytest

C = Path(__file__).resolve().parents[1] / "telemicro_runtime" / "c"
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "tm_packet.h"
/* stdin: lines "E type flags seq time ack v0 v1 v2 v3" (encode -> hex) or "D expect HEX" (decode
 * -> reason and fields) */
int main(void)
{
    char line[4096];
    while (fgets(line, sizeof line, stdin)) {
        if (line[0] == 'E') {
            tm_pkt p;
            unsigned type, flags;
            unsigned long long seq, t, ack;
            if (sscanf(line + 2, "%u %u %llu %llu %llu %lf %lf %lf %lf", &type, &flags, &seq, &t, &ack, &p.value[0],
                       &p.value[1], &p.value[2], &p.value[3]) != 9)
                return 2;
            p.type = (uint8_t)type; p.flags = (uint16_t)flags; p.seq = seq; p.time_ns = t; p.ack = ack;
            uint8_t b[TM_PKT_SIZE];
            tm_pkt_encode(&p, b);
            for (int i = 0; i < TM_PKT_SIZE; i++)
                printf("%02x", b[i]);
            printf("\n");
        } else if (line[0] == 'D') {
            int expect;
            char hex[4000];
            hex[0] = 0;
            if (sscanf(line + 2, "%d %3999s", &expect, hex) < 1)
                return 2;
            if (strcmp(hex, "-") == 0)
                hex[0] = 0;
            uint8_t b[2000];
            size_t n = strlen(hex) / 2;
            for (size_t i = 0; i < n; i++) {
                unsigned v;
                sscanf(hex + 2 * i, "%2x", &v);
                b[i] = (uint8_t)v;
            }
            tm_pkt p;
            memset(&p, 0, sizeof p);
            tm_pkt_reason r = tm_pkt_decode(b, n, expect, &p, NULL);
            printf("%s|%u|%u|%llu|%llu|%llu|%.17g|%.17g\n", tm_pkt_reason_name(r), p.type, p.flags,
                   (unsigned long long)p.seq, (unsigned long long)p.time_ns, (unsigned long long)p.ack, p.value[0],
                   p.value[3]);
        }
    }
    return 0;
}
"""


@pytest.fixture(scope="module")
def codec(tmp_path_factory):
    d = tmp_path_factory.mktemp("pkt")
    (d / "drv.c").write_text(DRIVER)
    exe = d / "drv"
    proc = subprocess.run(["gcc", "-std=c11", "-O2", "-Wall", "-Wextra", "-Werror", f"-I{C}", str(d / "drv.c"),
                           str(C / "tm_packet.c"), "-o", str(exe), "-lz"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr

    def call(lines: list[str]) -> list[str]:
        out = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True, check=True)
        return out.stdout.splitlines()
    return call


def py_encode(type_, flags, seq, time_ns, ack, values, version=1, reserved=0, magic=b"TMRP") -> bytes:
    """docs/rig_protocol.md, written independently of the C."""
    body = magic + struct.pack("<BBHQQQ4dI", version, type_, flags, seq, time_ns, ack, *values, reserved)
    assert len(body) == 68
    return body + struct.pack("<I", zlib.crc32(body))


def test_c_encoder_writes_the_documented_layout(codec):
    cases = [(1, 0, 1, 0, 0, (0.0, 0.0, 0.0, 0.0)),
             (1, 0, 123456789012, 15 * 10**9, 7, (0.3490658503988659, 8.5e-05, -1.25, 3.0e4)),
             (2, 5, 2**64 - 1, 2**63, 2**40, (-24.0, 150.0, 0.0, 0.0))]
    got = codec([f"E {t} {f} {s} {ts} {a} " + " ".join(repr(v) for v in vals) for t, f, s, ts, a, vals in cases])
    for (t, f, s, ts, a, vals), hexed in zip(cases, got):
        assert bytes.fromhex(hexed) == py_encode(t, f, s, ts, a, vals)
    assert len(bytes.fromhex(got[0])) == 72


def test_decoder_accepts_a_python_packet_and_reads_its_fields(codec):
    pkt = py_encode(1, 0, 42, 10**9, 41, (0.5, 1e-6, 2.0, math.pi))
    assert codec([f"D 1 {pkt.hex()}"]) == ["accepted|1|0|42|1000000000|41|0.5|3.1415926535897931"]


def resign(b: bytes) -> bytes:
    return b[:68] + struct.pack("<I", zlib.crc32(b[:68]))


@pytest.mark.parametrize("make, expect, reason", [
    (lambda p: b"", 0, "short"),
    (lambda p: p[:71], 0, "short"),
    (lambda p: p + b"\0", 0, "oversized"),
    (lambda p: resign(b"TMRQ" + p[4:]), 0, "bad magic"),
    (lambda p: resign(p[:4] + b"\x02" + p[5:]), 0, "wrong version"),
    (lambda p: p[:40] + bytes([p[40] ^ 1]) + p[41:], 0, "bad checksum"),
    (lambda p: p[:68] + bytes([p[68] ^ 0x80]) + p[69:], 0, "bad checksum"),
    (lambda p: resign(p[:5] + b"\x07" + p[6:]), 0, "wrong type"),
    (lambda p: p, 2, "wrong type"),              # a sensor packet where a command is expected
    (lambda p: resign(p[:6] + b"\x01\x00" + p[8:]), 0, "undefined flags"),   # sensors have no flags
    (lambda p: resign(p[:64] + b"\x01\0\0\0" + p[68:]), 0, "reserved not zero"),
])
def test_decoder_names_the_first_defect(codec, make, expect, reason):
    bad = make(py_encode(1, 0, 9, 0, 8, (1.0, 2.0, 3.0, 4.0)))
    got = codec([f"D {expect} {bad.hex() or '-'}"])[0]
    assert got.split("|")[0] == reason
    assert got.split("|")[1:] == ["0", "0", "0", "0", "0", "0", "0"]  # nothing decoded


def test_checks_run_in_the_documented_order(codec):
    """Length before magic before version before checksum: a short datagram with a bad magic is
    'short', a wrong version with a bad crc is 'wrong version'."""
    p = py_encode(1, 0, 1, 0, 0, (0, 0, 0, 0))
    short_bad_magic = b"XXXX" + p[4:40]
    version_and_crc_bad = p[:4] + bytes([9]) + p[5:]
    magic_and_crc_bad = b"TMRX" + p[4:]
    assert codec(["D 0 " + short_bad_magic.hex()])[0].startswith("short|")
    assert codec(["D 0 " + version_and_crc_bad.hex()])[0].startswith("wrong version|")
    assert codec(["D 0 " + magic_and_crc_bad.hex()])[0].startswith("bad magic|")
